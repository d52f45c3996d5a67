import numpy as np
import pytest

from sysid.arx import fit_arx
from sysid.errors import DataError, SysidError
from sysid.metrics import persistence_r2, score
from sysid.narx import RegressorLayout
from sysid.rbf import RbfStructure
from sysid.signals import Doublet, Sweep
from sysid.synthetic import FW_PITCH, FW_ROLL, HOVER_ROLL, TRANSITION_ROLL
from sysid.training import (
    CtSettings,
    check_covariance,
    kmeans,
    refine_simulation,
    simulate_sensitivity,
    simulation_windows,
    train_rbf,
)

from .conftest import DT, closed_loop_r2

ROLL = RegressorLayout(("roll",), ("roll_cmd",), ny=2, nu=1, dt=DT)
JOINT = RegressorLayout(("roll", "pitch"), ("roll_cmd", "pitch_cmd"), ny=2, nu=1, dt=DT)


def narx_system(u: np.ndarray) -> np.ndarray:
    """A known nonlinear NARX system: linear dynamics, saturating input."""
    y = np.zeros(len(u))
    for t in range(2, len(u)):
        y[t] = 0.6 * y[t - 1] - 0.15 * y[t - 2] + 0.8 * np.tanh(1.5 * u[t - 1])
    return y


def narx_data(n: int, seed: int):
    u = np.repeat(np.random.default_rng(seed).uniform(-1.5, 1.5, n // 5), 5)
    return narx_system(u)[:, None], u[:, None]


@pytest.fixture(scope="module")
def joint_data():
    t = np.arange(3000) * DT
    ry, ru = FW_ROLL.fly(Sweep(0.2, duration_s=30.0).values(t))
    py, pu = FW_PITCH.fly(Sweep(0.2, duration_s=30.0).values(t))
    z = np.zeros_like(t)
    train = [(np.column_stack([ry, z]), np.column_stack([ru, z])),
             (np.column_stack([z, py]), np.column_stack([z, pu]))]
    tv = np.arange(800) * DT
    rv = FW_ROLL.fly(Doublet(0.14).values(tv))
    pv = FW_PITCH.fly(Doublet(-0.14).values(tv))
    return train, (np.column_stack([rv[0], pv[0]]), np.column_stack([rv[1], pv[1]]))


def test_ct_recovers_a_known_nonlinear_system():
    # A strongly nonlinear system wants the output layer fitted jointly:
    # the default "staged" fit gives the linear term first claim, the right
    # prior for nearly linear attitude dynamics, not for a saturation this
    # hard (staged it still simulates to R2 0.96 here).
    y, u = narx_data(3000, seed=5)
    yv, uv = narx_data(1000, seed=6)
    layout = RegressorLayout(("y",), ("u",), ny=2, nu=1, dt=1.0)
    res = train_rbf((y, u), RbfStructure(layout), rng=3, settings=CtSettings(output_fit="joint"))
    s = score(res.model, (yv, uv))
    assert s.one_step.r2[0] > 0.99
    assert s.free_run.r2[0] > 0.99
    # the figure means something: persistence and the linear model are well below
    assert s.persistence.r2[0] < 0.9
    arx = score(fit_arx((y, u), layout), (yv, uv))
    assert arx.free_run.r2[0] < s.free_run.r2[0] - 0.02
    staged = score(train_rbf((y, u), RbfStructure(layout), rng=3).model, (yv, uv))
    assert arx.free_run.r2[0] < staged.free_run.r2[0] < s.free_run.r2[0]


def test_paper_form_and_plain_ct_also_recover_it():
    # the paper's network (raw lags, absolute output, no linear term) trained
    # by plain CT/RPE from zero weights in time order
    y, u = narx_data(3000, seed=5)
    yv, uv = narx_data(1000, seed=6)
    layout = RegressorLayout(("y",), ("u",), ny=2, nu=1, dt=1.0)
    res = train_rbf((y, u), RbfStructure.paper(layout), rng=3, settings=CtSettings.paper(epochs=4))
    assert res.history.stages == ("init", "epoch 1", "epoch 2", "epoch 3", "epoch 4")
    assert res.history.mse[0] == pytest.approx(1.0, rel=1e-6)  # zero weights: predicts the mean
    assert res.history.mse[-1] < 0.01
    assert score(res.model, (yv, uv)).one_step.r2[0] > 0.99


def test_fixed_wing_roll_simulates(fw_roll):
    res = train_rbf(fw_roll["train"], RbfStructure(ROLL), rng=0)
    for (y, u), sig in zip(fw_roll["val"], fw_roll["val_signals"]):
        s = score(res.model, (y, u))
        assert s.one_step.r2[0] > 0.999
        assert s.free_run.r2[0] > 0.9          # fixed wing: stable on its own
        assert closed_loop_r2(res.model, y[:, 0], sig, fw_roll["kp"]) > 0.99


def test_staged_output_fit_keeps_the_arx_dynamics(fw_roll):
    # staged: the linear term is the least-squares ARX model of the same
    # regressors; the Gaussians only add to it
    from sysid.rbf import RbfNarx

    res = train_rbf(fw_roll["train"], RbfStructure(ROLL), rng=0)
    m = res.model
    linear_only = RbfNarx(m.structure, m.norm, m.centres, m.widths, np.zeros_like(m.weights), None, m.linear)
    arx = fit_arx(fw_roll["train"], ROLL)
    phi, _ = ROLL.build(*fw_roll["val"][0])
    np.testing.assert_allclose(linear_only.predict(phi), arx.predict(phi), rtol=0, atol=1e-9)
    assert not np.allclose(m.predict(phi), arx.predict(phi), rtol=0, atol=1e-9)


def test_hover_roll_simulates_in_closed_loop(hover_roll):
    res = train_rbf(hover_roll["train"], RbfStructure(ROLL), rng=0)
    for (y, u), sig in zip(hover_roll["val"], hover_roll["val_signals"]):
        assert closed_loop_r2(res.model, y[:, 0], sig, hover_roll["kp"]) > 0.99


def test_joint_roll_pitch_model(joint_data):
    train, val = joint_data
    res = train_rbf(train, RbfStructure(JOINT), rng=0)
    assert res.model.output_names == ("roll", "pitch")
    s = score(res.model, val)
    assert min(s.one_step.r2) > 0.999
    assert min(s.free_run.r2) > 0.85
    # this synthetic plant saturates hard: the joint output fit does better
    joint = train_rbf(train, RbfStructure(JOINT), rng=0, settings=CtSettings(output_fit="joint"))
    assert min(score(joint.model, val).free_run.r2) > 0.95


def test_unified_model_scheduled_on_airspeed():
    # the paper's unified model: one model for quad, transition and fw, with
    # airspeed as a scheduling input. Local linear models blended over
    # airspeed fly each mode as well as a model of that mode alone.
    t = np.arange(3000) * DT
    tv = np.arange(600) * DT
    modes = [(HOVER_ROLL, 0.05, 0.0), (TRANSITION_ROLL, 0.10, 10.0), (FW_ROLL, 0.20, 18.0)]
    train, val = [], []
    for plant, amp, v in modes:
        y, u = plant.fly(Sweep(amp, duration_s=30.0).values(t))
        train.append((y[:, None], np.column_stack([u, np.full_like(u, v)])))
        sig = Doublet(0.7 * amp).values(tv)
        val.append((plant.fly(sig)[0], sig, plant.kp, v))
    layout = RegressorLayout(("roll",), ("roll_cmd", "airspeed"), ny=2, nu=1, dt=DT)
    scheduled = train_rbf(train, RbfStructure.scheduled(layout), rng=0).model
    plain = train_rbf(train, RbfStructure(layout), rng=0).model
    for y, sig, kp, v in val:
        assert closed_loop_r2(scheduled, y, sig, kp, (v,)) > 0.99
    worst_plain = min(closed_loop_r2(plain, y, sig, kp, (v,)) for y, sig, kp, v in val)
    assert worst_plain < 0.95  # one global linear part cannot follow the mode


@pytest.mark.parametrize("structure", [RbfStructure(ROLL), RbfStructure.paper(ROLL),
                                       RbfStructure(ROLL, local=True)], ids=["default", "paper", "local"])
def test_covariance_eigenvalues_stay_within_bounds(fw_roll, structure):
    y, u = fw_roll["train"]
    seen = {"n": 0, "lo": np.inf, "hi": -np.inf, "trace": []}

    def check(k, P):
        ev = np.linalg.eigvalsh(0.5 * (P + P.T))
        seen["n"] += 1
        seen["lo"] = min(seen["lo"], ev[0])
        seen["hi"] = max(seen["hi"], ev[-1])
        seen["trace"].append(np.trace(P))
        assert ev[0] >= 0.1 - 1e-9 and ev[-1] <= 10.0 + 1e-9, f"update {k}: eigenvalues {ev[0]}..{ev[-1]}"

    res = train_rbf((y[:1500], u[:1500]), structure, rng=1, settings=CtSettings(epochs=2), callback=check)
    assert seen["n"] == res.n_updates == 2 * 1498
    n = structure.n_params
    np.testing.assert_allclose(seen["trace"], 9.9 + 0.1 * n, rtol=1e-9)  # constant trace
    # not trivially met: the informed directions are squeezed to alpha_min,
    # the rest share the constant trace
    assert seen["lo"] < 0.25 and seen["hi"] > 2 * seen["lo"]


def test_covariance_bounds_joint_model(joint_data):
    train, _ = joint_data
    short = [(y[:600], u[:600]) for y, u in train]
    worst = [np.inf, -np.inf]

    def check(k, P):
        ev = np.linalg.eigvalsh(0.5 * (P + P.T))
        worst[0] = min(worst[0], ev[0])
        worst[1] = max(worst[1], ev[-1])

    train_rbf(short, RbfStructure(JOINT), rng=1, settings=CtSettings(epochs=1, alpha_min=0.5, alpha_max=4.0),
              callback=check)
    assert 0.5 - 1e-9 <= worst[0] and worst[1] <= 4.0 + 1e-9


def test_joint_paper_literal_covariance_stays_symmetric_over_many_passes(joint_data):
    """The joint update P -= K V^T is symmetric only in exact arithmetic: left
    alone, its antisymmetric part grew tenfold every ~900 updates and P's
    eigenvalues reached [-74, 75] by pass 20 on this model. Every update now
    leaves P symmetric, and its eigenvalues in [alpha_min, alpha_max]."""
    train, _ = joint_data
    short = [(y[:500], u[:500]) for y, u in train]
    seen = {"asym": 0.0, "lo": np.inf, "hi": -np.inf}

    def check(k, P):
        if k % 97 == 0:
            seen["asym"] = max(seen["asym"], float(np.abs(P - P.T).max()))
            ev = np.linalg.eigvalsh(P)
            seen["lo"], seen["hi"] = min(seen["lo"], ev[0]), max(seen["hi"], ev[-1])

    lay = RegressorLayout(("roll", "pitch"), ("roll_cmd", "pitch_cmd"), ny=2, nu=1, dt=DT)
    train_rbf(short, RbfStructure.paper(lay), rng=0, settings=CtSettings.paper(epochs=20), callback=check)
    assert seen["asym"] == 0.0
    assert 0.1 - 1e-9 <= seen["lo"] and seen["hi"] <= 10.0 + 1e-9


def test_a_broken_covariance_fails_loudly():
    P = np.eye(4)
    check_covariance(P, 0.1)
    bad = P.copy()
    bad[0, 1] = 1e-3
    with pytest.raises(SysidError, match="not symmetric"):
        check_covariance(bad, 0.1)
    with pytest.raises(SysidError, match="positive definiteness.*update 7"):
        check_covariance(np.diag([1.0, 1.0, 1.0, -0.5]), 0.1, 7)
    with pytest.raises(SysidError, match="not finite"):
        check_covariance(np.full((2, 2), np.nan), 0.1)


def test_paper_settings_are_one_online_pass_in_time_order():
    s = CtSettings.paper()
    assert (s.epochs, s.order, s.init_output, s.refit_output) == (1, "time", "zeros", False)


def test_same_seed_same_model_other_seed_other_model(fw_roll):
    y, u = fw_roll["train"]
    data = (y[:2000], u[:2000])
    a = train_rbf(data, RbfStructure(ROLL), rng=np.random.default_rng(7))
    b = train_rbf(data, RbfStructure(ROLL), rng=np.random.default_rng(7))
    c = train_rbf(data, RbfStructure(ROLL), rng=np.random.default_rng(8))
    np.testing.assert_array_equal(a.model.theta, b.model.theta)
    assert a.history == b.history
    assert not np.array_equal(a.model.theta, c.model.theta)


def test_history_records_every_stage(fw_roll):
    y, u = fw_roll["train"]
    res = train_rbf((y[:2000], u[:2000]), RbfStructure(ROLL), rng=0,
                    settings=CtSettings(epochs=2, output_fit="joint"))
    assert res.history.stages == ("init", "epoch 1", "epoch 2", "refit")
    assert res.model.ranges["roll"] == (float(y[:2000].min()), float(y[:2000].max()))
    assert set(res.model.ranges) == {"roll", "roll_cmd"}
    assert len(res.history.mse) == len(res.history.rmse) == 4
    assert res.history.mse[-1] <= min(res.history.mse[1:-1]) + 1e-15  # refit is optimal for its Gaussians
    assert res.n_samples == 1998 and res.n_updates == 2 * 1998
    assert res.settings.to_dict()["alpha_max"] == 10.0


def test_simulation_sensitivities_match_finite_differences(fw_roll):
    y, u = fw_roll["train"]
    model = train_rbf((y[:1500], u[:1500]), RbfStructure(ROLL), rng=0, settings=CtSettings(epochs=1)).model
    phi0, uw, _ = simulation_windows(model, (y, u), horizon=30, stride=1000)
    ys, sens = simulate_sensitivity(model, phi0, uw)
    theta = model.theta
    eps = 1e-5
    for i in range(0, len(theta), 3):
        e = np.zeros_like(theta)
        e[i] = eps
        fd = (simulate_sensitivity(model.with_theta(theta + e), phi0, uw)[0]
              - simulate_sensitivity(model.with_theta(theta - e), phi0, uw)[0]) / (2 * eps)
        np.testing.assert_allclose(sens[..., i], fd, rtol=1e-5, atol=1e-8)


def test_simulation_fine_tuning_lowers_the_window_error(fw_roll):
    y, u = fw_roll["train"]
    model = train_rbf((y, u), RbfStructure(ROLL), rng=0).model
    tuned, before, after = refine_simulation(model, (y, u), horizon=100, max_nfev=5)
    # refine_simulation hands back the model unchanged (after == before) when it cannot improve it
    assert after < before
    assert not np.array_equal(tuned.theta, model.theta)
    res = train_rbf((y, u), RbfStructure(ROLL), rng=0, settings=CtSettings(sim_horizon=100, sim_iters=5))
    assert res.history.stages[-1] == "simulation"


def test_kmeans_is_seeded_and_finds_clusters():
    rng = np.random.default_rng(0)
    pts = np.concatenate([rng.normal(c, 0.05, (100, 2)) for c in ([0, 0], [3, 0], [0, 3])])
    c1, lab = kmeans(pts, 3, np.random.default_rng(1))
    c2, _ = kmeans(pts, 3, np.random.default_rng(1))
    np.testing.assert_array_equal(c1, c2)
    found = sorted(map(tuple, np.round(c1).astype(int)))
    assert found == [(0, 0), (0, 3), (3, 0)]
    assert np.bincount(lab).tolist() == [100, 100, 100]


def test_bad_training_data_is_named():
    t = np.arange(500) * DT
    y = np.sin(t)[:, None]
    u = np.cos(t)[:, None]
    st = RbfStructure(ROLL)
    with pytest.raises(DataError, match="input 'roll_cmd' has no excitation"):
        train_rbf((y, np.zeros_like(u)), st, rng=0)
    with pytest.raises(DataError, match="output 'roll' has no excitation"):
        train_rbf((np.zeros_like(y), u), st, rng=0)
    bad = y.copy()
    bad[100] = np.nan
    with pytest.raises(DataError, match="'roll' is not finite at sample 100"):
        train_rbf((bad, u), st, rng=0)
    with pytest.raises(DataError, match="samples for 28 parameters"):
        train_rbf((y[:40], u[:40]), st, rng=0)


@pytest.mark.parametrize("kw", [{"epochs": -1}, {"alpha_min": 0.0}, {"alpha_min": 10.0, "alpha_max": 1.0},
                                {"order": "random"}, {"init_output": "ones"}, {"ridge": -1.0},
                                {"sim_horizon": 1.5}, {"refit_output": 1}])
def test_bad_settings_are_named(kw):
    with pytest.raises(DataError, match=next(iter(kw))):
        CtSettings(**kw)


def test_metrics_baseline_on_attitude_data(fw_roll):
    # at 100 Hz persisting the last sample already scores ~1 one step ahead
    y, _ = fw_roll["val"][0]
    assert persistence_r2(y, lag=2)[0] > 0.99
