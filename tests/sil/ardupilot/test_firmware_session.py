"""``qpsil run --autopilot ardupilot``: real ArduPlane SITL flies the JSBSim
quadplane with the shipped parameters, judged from the MCAP log (ArduPilot's
own telemetry and the JSON link's truth). Needs $QPSIL_ARDUPILOT."""

import json
import math

import numpy as np
import pytest

from qpsil.cli import main
from sil.ardupilot.session import check_scenario
from sil.log.reader import LogReader
from sil.scenario import load_scenario, parse_scenario
from tests.sil.ardupilot.rig import binary

pytestmark = pytest.mark.sil


def fly(tmp_path, scenario):
    binary()
    out = tmp_path / "session"
    assert main(["run", scenario, "--autopilot", "ardupilot", "--no-gcs", "--quiet", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["ok"] and summary["autopilot"] == "ardupilot"
    return out, summary, LogReader(out / "session.mcap")


def series(reader, topic, *fields):
    rows = [(r.log_time_ns / 1e9, *(r.data[f] for f in fields)) for r in reader.messages(topic)
            if r.data.get("_sysid", 1) == 1]
    return np.array(rows, dtype=float)


def test_hover_holds_10_m_level_for_30_s(tmp_path):
    out, summary, reader = fly(tmp_path, "hover")
    hover = next(s for s in summary["steps"] if s["step"].startswith("hover"))
    t0, t1 = hover["start_s"], hover["start_s"] + 30.0
    assert hover["end_s"] >= t1
    pos = series(reader, "mavlink/LOCAL_POSITION_NED", "z")
    att = series(reader, "mavlink/ATTITUDE", "roll", "pitch")
    truth = np.array([(r.data["timestamp"], -r.data["position"][2]) for r in reader.messages("ardupilot/state")])
    w = (pos[:, 0] >= t0) & (pos[:, 0] <= t1)
    assert w.sum() > 500 and np.all(np.abs(-pos[w, 1] - 10.0) <= 1.0)  # ArduPilot's EKF
    wt = (truth[:, 0] >= t0) & (truth[:, 0] <= t1)
    assert wt.sum() > 15000 and np.all(np.abs(truth[wt, 1] - 10.0) <= 1.0)  # the JSBSim truth
    wa = (att[:, 0] >= t0) & (att[:, 0] <= t1)
    assert np.all(np.degrees(np.abs(att[wa, 1:])) <= 3.0)
    assert main(["log", "info", str(out / "session.mcap")]) == 0
    # the lockstep ran faster than real time
    assert summary["real_time_factor"] > 1.0
    flight = summary["processes"]["flight"]["stats"]["counters"]
    assert flight["gaps"] == flight["out_of_order"] == flight["foreign"] == 0 and flight["guarded"] > 0


def test_transition_reaches_cruise_and_comes_back(tmp_path):
    out, summary, reader = fly(tmp_path, "transition")
    steps = {s["step"]: s for s in summary["steps"]}
    assert any(e["text"] == "Transition done" for e in summary["events"])
    cruise = next(s for name, s in steps.items() if name.startswith("cruise"))
    hud = series(reader, "mavlink/VFR_HUD", "airspeed", "groundspeed", "alt")  # t, airspeed, groundspeed, alt
    w = (hud[:, 0] >= cruise["start_s"]) & (hud[:, 0] <= cruise["end_s"])
    assert w.sum() > 100 and np.all(hud[w, 1] >= 14.0)  # AIRSPEED_MIN: flying on the wing
    back = steps["back-transition"]  # ended below 1 m/s ground speed in a VTOL mode
    after = hud[hud[:, 0] >= back["end_s"]]
    assert after[0, 2] < 1.0 and np.min(after[:, 3]) < 1.0  # hovering again, then down (and disarmed)
    assert [s["step"] for s in summary["steps"]][-1] == "land"
    assert math.isfinite(summary["real_time_factor"]) and summary["real_time_factor"] > 1.0


@pytest.mark.parametrize("text, match", [
    ('[[step]]\naction = "test"\naxis = "yaw"\nsignal = "step"\namplitude = 0.2\n', "on roll or pitch"),
    ('[[step]]\naction = "transition"\n[[step]]\naction = "climb"\nheight_m = 40.0\n', "climb in forward flight"),
    ('[[step]]\naction = "transition"\n[[step]]\naction = "test"\naxis = "roll"\nsignal = "sweep"\n'
     'injection = "setpoint"\namplitude = 0.1\n', "setpoint sweep is flown only in hover"),
    ('[[step]]\naction = "test"\naxis = "roll"\nsignal = "step"\ninjection = "output"\namplitude = 0.1\n',
     "a setpoint step"),
])
def test_scenarios_ardupilot_cannot_fly_are_refused_before_anything_starts(text, match):
    with pytest.raises(Exception, match=match):
        check_scenario(parse_scenario(text))
    with pytest.raises(Exception, match="starts on the ground"):
        check_scenario(parse_scenario('[initial]\nkind = "hover"\nheight_m = 10.0\n[[step]]\naction = "land"\n'))


@pytest.mark.parametrize("name", ["step-roll", "step-pitch", "sweep-quad", "sweep-transition", "sweep-fw"])
def test_the_shipped_test_scenarios_are_flyable_by_ardupilot(name):
    check_scenario(load_scenario(name))  # held transitions, FBWA steps, SystemID and physics-side sweeps
