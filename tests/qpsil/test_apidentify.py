"""The free run that chooses ArduPilot's plant models (qpsil.apidentify.free_run_r2):
the attitude a model takes is the one it integrates, as in the loop."""

import numpy as np

from qpsil import apidentify
from sysid.arx import ArxModel
from sysid.narx import RegressorLayout
from tuner import aploops
from tuner.apcopter import NarxPlant

DT = 1.0 / 300.0


def test_the_free_run_integrates_the_attitude_the_model_takes():
    # cruise roll rate from the aileron and the wing's stiffness on the bank
    lay = RegressorLayout(("p",), ("aileron", "roll"), 1, 1, DT)
    model = ArxModel(lay, np.array([[[-0.97]]]), np.array([[[0.02], [-0.5 * DT]]]), np.zeros(1))
    n = 1500
    ail = np.where((np.arange(n) > 150) & (np.arange(n) < 450), 0.1, 0.0)
    plant, roll, p = NarxPlant(model, 1), np.zeros(n), np.zeros(n)
    att = prev = 0.0
    for k in range(n):
        y = plant.predict()
        att += 0.5 * DT * (y[0, 0] + prev)
        prev = y[0, 0]
        p[k], roll[k] = y[0, 0], att
        plant.push(y, np.array([[ail[k], att]]))
    test = apidentify.TestData("fw", "roll", "doublet", "stick", np.arange(n) * DT, {"p": p, "roll": roll, "aileron": ail},
                    np.zeros(n), np.zeros(n), None, 18.0, {}, "synthetic")
    assert apidentify.free_run_r2(aploops.spec("fw", "roll"), model, test) > 0.999999
    # a flown roll the model's own rate does not integrate to (a bias, as a trim error leaves) is not what it runs on
    shifted = apidentify.TestData(**{**test.__dict__, "signals": {**test.signals, "roll": roll + 0.05}})
    assert apidentify.free_run_r2(aploops.spec("fw", "roll"), model, shifted) > 0.999999
