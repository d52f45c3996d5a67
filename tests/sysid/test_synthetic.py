import numpy as np
import pytest

from sysid.errors import DataError
from sysid.synthetic import FW_ROLL, HOVER_ROLL, AttitudePlant


def test_small_signal_steady_state_is_the_linear_gain():
    plant = AttitudePlant(tau=0.3, b=12.0, ws=2.0, k_damp=0.1, sat=0.4, kp=0.0)
    angle, cmd = plant.fly(np.full(1500, 0.001))
    assert angle[-1] == pytest.approx(12.0 * 0.001 / 4.0, rel=1e-3)  # b u / ws^2
    np.testing.assert_array_equal(cmd, 0.001)  # kp = 0: the command is the injected signal


def test_loop_is_closed_and_starts_at_rest():
    angle, cmd = FW_ROLL.fly(np.full(1000, 0.05))
    assert angle[0] == 0.0 and cmd[0] == 0.05
    np.testing.assert_allclose(cmd, 0.05 - FW_ROLL.kp * angle)
    h_angle, _ = HOVER_ROLL.fly(np.full(1000, 0.05))
    assert abs(h_angle[-1]) < 0.1  # the P loop holds the hover double integrator


def test_validation():
    with pytest.raises(DataError, match="tau"):
        AttitudePlant(tau=0.0, b=1.0, ws=0.0, k_damp=0.0, sat=1.0, kp=1.0)
    with pytest.raises(DataError, match="kp"):
        AttitudePlant(tau=1.0, b=1.0, ws=0.0, k_damp=0.0, sat=1.0, kp=-1.0)
