"""Statistical tests of sil.turbulence.DrydenTurbulence against MIL-F-8785C.

Run length.  A sample std over T seconds of a process with correlation time
tau = L/V has about N_eff = T / (2 tau) independent samples and a relative
standard error of about 1 / sqrt(2 N_eff) (for the first-order u filter,
exactly sqrt(tau / (2 T))).  Every long run here is T = 1000 L_u / V, i.e.
N_eff = 500 for u (standard error 3.2 %; v and w, with shorter scales and
an integral length of L/2, do better), so the 20 % tolerance is more than
six standard errors: a failure means a wrong model, not bad luck.  The
discretisation is exact at any dt, so long runs use dt = 0.05 s (20 Hz, above
the 2 Hz PSD band); separate tests check dt invariance and the 400 Hz
physics step.

Cases: light and moderate, cruise (h = 30 m, V = 18 m/s) and hover (h = 10 m,
vehicle at rest in 1.8 m/s wind: V = 1.8 m/s), plus calm hover (V = 0,
bounded by v_min) and arbitrary V(t), h(t) histories.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.signal import welch

from kernel.errors import ConfigError
from sil import turbulence as T

DT = 0.05
CASES = {  # name: (h_m, airspeed_mps)
    "cruise": (30.0, 18.0),
    "hover": (10.0, 1.8),
}
LEVEL_SEED = {"light": 11, "moderate": 22}
BANDS_HZ = np.geomspace(0.05, 2.0, 9)  # 8 log bands


def params(level, h):
    return T.dryden_params(h, *T.level_params(level))


_cache: dict = {}


def long_run(level: str, case: str) -> np.ndarray:
    key = (level, case)
    if key not in _cache:
        h, V = CASES[case]
        p = params(level, h)
        n = int(1000 * p.L_u / V / DT)
        turb = T.DrydenTurbulence(np.random.default_rng(LEVEL_SEED[level] + len(case)), level)
        _cache[key] = turb.run(n, DT, V, h)
    return _cache[key]


def sigmas(p):
    return np.array([p.sigma_u, p.sigma_v, p.sigma_w])


def test_intensities_and_scales_follow_mil_f_8785c():
    p = params("light", 10.0)  # 32.8 ft
    k = 0.177 + 0.000823 * 10 / 0.3048
    assert p.sigma_w == pytest.approx(0.1 * 15 * 1852 / 3600)
    assert p.sigma_u == p.sigma_v == pytest.approx(p.sigma_w / k**0.4)
    assert p.sigma_u == pytest.approx(1.457, abs=1e-3)  # "about 1.4 m/s"
    assert p.L_w == pytest.approx(10.0) and p.L_u == pytest.approx(67.37, abs=0.01)
    assert params("moderate", 10.0).sigma_w == pytest.approx(2 * p.sigma_w)
    assert params("severe", 10.0).sigma_w == pytest.approx(3 * p.sigma_w)
    # 10 ft floor, and continuity at 1000 ft and 2000 ft
    assert params("light", 0.5) == params("light", 3.048)
    for h_ft in (1000.0, 2000.0):
        lo, hi = params("moderate", (h_ft - 1e-6) * 0.3048), params("moderate", (h_ft + 1e-6) * 0.3048)
        assert np.allclose(sigmas(lo), sigmas(hi), rtol=1e-5) and lo.L_u == pytest.approx(hi.L_u, rel=1e-5)
    hi = params("moderate", 3000.0)
    assert hi.L_u == hi.L_w == pytest.approx(1750 * 0.3048)
    assert hi.sigma_u == pytest.approx(np.interp(3000 / 0.3048, [7500, 15000], [10.1, 8.0]) * 0.3048)


def test_discretisation_is_the_exact_one():
    """Phi = expm(A x); L L' = P - Phi P Phi' (P = I/4 stationary)."""
    from scipy.linalg import expm
    A = np.array([[0.0, 1.0], [-1.0, -2.0]])
    for x in (1e-3, 0.049, 0.05, 0.7, 5.0):
        f11, f12, f21, f22, l11, l21, l22 = T.second_order_step(x)
        phi = expm(A * x)
        assert np.allclose([[f11, f12], [f21, f22]], phi, atol=1e-14)
        L = np.array([[l11, 0.0], [l21, l22]])
        assert np.allclose(L @ L.T, (np.eye(2) - phi @ phi.T) / 4, rtol=1e-8, atol=1e-15)


@pytest.mark.parametrize("level", ["light", "moderate"])
@pytest.mark.parametrize("case", list(CASES))
def test_std_within_20_percent_of_sigma(level, case):
    h, V = CASES[case]
    sig = sigmas(params(level, h))
    g = long_run(level, case)
    ratio = g.std(axis=0) / sig
    print(f"\n{level} {case}: {len(g) * DT:.0f} s, std/sigma u v w = {np.round(ratio, 3)}")
    assert np.all(np.abs(ratio - 1) < 0.2), ratio
    assert np.all(np.abs(g.mean(axis=0)) < 0.2 * sig)


@pytest.mark.parametrize("level", ["light", "moderate"])
@pytest.mark.parametrize("case", list(CASES))
def test_stationary_first_half_vs_second_half(level, case):
    h, V = CASES[case]
    sig = sigmas(params(level, h))
    g = long_run(level, case)
    a, b = g[: len(g) // 2].std(axis=0), g[len(g) // 2:].std(axis=0)
    print(f"\n{level} {case}: halves std/sigma {np.round(a / sig, 3)} {np.round(b / sig, 3)}")
    assert np.all(np.abs(b / a - 1) < 0.15), (a, b)
    assert np.all(np.abs(a / sig - 1) < 0.2) and np.all(np.abs(b / sig - 1) < 0.2)


def sampled_psd(f, V, p, fs):
    """One-sided PSD of the process sampled at fs: the continuous Dryden PSD
    folded (aliased) about the sampling frequency (exact discretisation =
    exact samples, so this is the discrete-time PSD to compare with)."""
    k = np.arange(-400, 401)[:, None]
    ff = np.abs(f[None, :] + k * fs)
    ff[ff == 0] = 1e-12
    return [s.sum(axis=0) for s in T.dryden_psd_hz(ff, V, p)]


@pytest.mark.parametrize("level", ["light", "moderate"])
@pytest.mark.parametrize("case", list(CASES))
def test_psd_matches_dryden_in_bands(level, case):
    h, V = CASES[case]
    p = params(level, h)
    g = long_run(level, case)
    fs = 1 / DT
    f, pxx = welch(g, fs=fs, nperseg=4096, axis=0)  # 205 s segments, df = 0.0049 Hz
    theory = sampled_psd(f, V, p, fs)
    cont = T.dryden_psd_hz(f, V, p)
    worst, worst_c = [], []
    for i, name in enumerate("uvw"):
        for lo, hi in zip(BANDS_HZ[:-1], BANDS_HZ[1:]):
            m = (f >= lo) & (f < hi)
            r = pxx[m, i].mean() / theory[i][m].mean()  # vs the sampled (folded) Dryden PSD
            rc = pxx[m, i].mean() / cont[i][m].mean()  # vs the continuous Dryden PSD
            worst.append((abs(r - 1), name, lo, r))
            worst_c.append((abs(rc - 1), name, lo, rc))
            assert abs(r - 1) < 0.2 and abs(rc - 1) < 0.2, (name, lo, hi, r, rc)
    w, wc = max(worst), max(worst_c)
    print(f"\n{level} {case}: worst band ratio {w[3]:.3f} ({w[1]}, band from {w[2]:.3f} Hz) vs sampled PSD; "
          f"{wc[3]:.3f} ({wc[1]}, {wc[2]:.3f} Hz) vs continuous PSD")


def test_std_is_independent_of_dt_including_the_400_hz_physics_step():
    h, V = CASES["cruise"]
    p = params("light", h)
    T_s = 1000 * p.L_w / V  # w only (short scale): 1667 s
    for dt in (0.0025, 0.02, 0.25):
        g = T.DrydenTurbulence(np.random.default_rng(5), "light").run(int(T_s / dt), dt, V, h)
        r = g[:, 2].std() / p.sigma_w
        print(f"\ndt {dt}: std_w/sigma_w {r:.3f}")
        assert abs(r - 1) < 0.1


def test_calm_hover_is_bounded_by_v_min():
    """V = 0 (vehicle at rest, no wind): advected at v_min, std stays sigma."""
    p = params("light", 10.0)
    turb = T.DrydenTurbulence(np.random.default_rng(3), "light")
    n = int(1000 * p.L_u / turb.v_min / 1.0)
    g = turb.run(n, 1.0, 0.0, 10.0)
    ratio = g.std(axis=0) / sigmas(p)
    print(f"\ncalm hover {n} s: std/sigma {np.round(ratio, 3)}, max |g|/sigma {np.round(np.abs(g).max(0) / sigmas(p), 2)}")
    assert np.all(np.abs(ratio - 1) < 0.2)
    assert np.all(np.abs(g).max(axis=0) < 6 * sigmas(p))


def test_ensemble_std_is_constant_in_time_for_any_seed():
    """Across 300 seeds the std at fixed instants (from the first sample on)
    is sigma: the state starts stationary and stays so. 1/sqrt(600) = 4 %
    standard error: 20 % is five of them."""
    p = params("light", 10.0)
    seeds, dt, checkpoints = 300, 1.0, (1, 10, 100, 1000, 2000)
    snap = np.empty((len(checkpoints), seeds, 3))
    for s in range(seeds):
        turb = T.DrydenTurbulence(np.random.default_rng(1000 + s), "light")
        k = 0
        for j, c in enumerate(checkpoints):
            while k < c:
                turb.step(dt, 1.8, 10.0)
                k += 1
            snap[j, s] = turb.uvw
    ratio = snap.std(axis=1) / sigmas(p)
    print(f"\nensemble std/sigma at t = {checkpoints} s:\n{np.round(ratio, 3)}")
    assert np.all(np.abs(ratio - 1) < 0.2)


def test_every_seed_stays_at_sigma():
    """The measured JSBSim failure was per-seed: check 20 seeds, 200 L_u/V each
    (N_eff = 100 for u, standard error 7 %: 20 % is ~3 of them)."""
    h, V = CASES["hover"]
    p = params("light", h)
    n = int(200 * p.L_u / V / 0.5)
    worst = 0.0
    for seed in range(20):
        g = T.DrydenTurbulence(np.random.default_rng(seed), "light").run(n, 0.5, V, h)
        r = g.std(axis=0) / sigmas(p)
        worst = max(worst, float(np.abs(r - 1).max()))
        assert np.all(np.abs(r - 1) < 0.25), (seed, r)
        assert np.all(np.abs(g).max(axis=0) < 6 * sigmas(p)), seed
    print(f"\n20 seeds x {n * 0.5:.0f} s: worst |std/sigma - 1| = {worst:.3f}")


def test_variance_holds_for_arbitrary_airspeed_and_height_histories():
    """V jumps every step in 0..25 m/s and h wanders 2..250 m (20 000 s): the state
    stays N(0, P), so gust / sigma(h) has unit std."""
    rng = np.random.default_rng(9)
    turb = T.DrydenTurbulence(np.random.default_rng(10), "moderate")
    n = 400_000
    V = rng.uniform(0.0, 25.0, n)
    h = 126 + 124 * np.sin(np.arange(n) * 2e-4)
    z = np.empty((n, 3))
    for i in range(n):
        turb.step(0.05, V[i], h[i])
        z[i] = np.array(turb.uvw) / sigmas(turb.params(h[i]))
    r = z.std(axis=0)
    print(f"\nvarying V, h: std of gust/sigma(h) {np.round(r, 3)}")
    assert np.all(np.abs(r - 1) < 0.1)


def test_deterministic_per_seed_and_state_round_trip():
    def gusts(seed, n=500):
        t = T.DrydenTurbulence(np.random.default_rng(seed), "light", mean_wind_ned=(1.8, 0, 0))
        return np.array([t.step_ned(0.0025, (0.1, -0.2, 0.0), 10.0) for _ in range(n)])

    assert np.array_equal(gusts(77), gusts(77))
    assert not np.array_equal(gusts(77), gusts(78))
    t = T.DrydenTurbulence(np.random.default_rng(1), "light")
    for _ in range(5000):  # crosses a normal-block boundary
        t.step(0.0025, 18.0, 30.0)
    st = t.get_state()
    a = [t.step(0.0025, 18.0, 30.0) for _ in range(5000)]
    t.set_state(st)
    b = [t.step(0.0025, 18.0, 30.0) for _ in range(5000)]
    assert a == b
    # rotary gusts on or off: the same u, v, w
    t1 = T.DrydenTurbulence(np.random.default_rng(4), "light")
    t2 = T.DrydenTurbulence(np.random.default_rng(4), "light", wingspan_m=1.9)
    assert [t1.step(0.01, 18, 30) for _ in range(100)] == [t2.step(0.01, 18, 30) for _ in range(100)]


def test_frame_follows_the_mean_wind_and_never_jumps():
    t = T.DrydenTurbulence(np.random.default_rng(2), "light", mean_wind_ned=(0.0, 3.0, 0.0))
    assert t.azimuth == pytest.approx(math.pi / 2)
    g = t.step(0.01, 3.0, 10.0)
    u, v, w = t.uvw
    assert g == pytest.approx((-v, u, w))  # u along east, v to its right (south)
    t.set_flow_azimuth(t.azimuth + math.pi * 0.999)  # reversed flow: same axis line
    assert abs(math.remainder(t.azimuth - math.pi / 2, 2 * math.pi)) < 0.01


def test_rotary_gusts_match_the_spec_rms():
    b, (h, V), dt = 1.9, CASES["cruise"], 0.0025
    p = params("light", h)
    sp, sq, sr = T.rotary_sigmas(p, b)
    turb = T.DrydenTurbulence(np.random.default_rng(6), "light", wingspan_m=b)
    n = int(1000 * p.L_w / V / dt)
    pqr = np.empty((n, 3))
    for i in range(n):
        turb.step(dt, V, h)
        pqr[i] = turb.pqr
    r = pqr[1000:].std(axis=0) / np.array([sp, sq, sr])
    print(f"\nrotary std/spec p q r {np.round(r, 3)} (spec {sp:.4f} {sq:.4f} {sr:.4f} rad/s)")
    assert abs(r[0] - 1) < 0.1 and np.all(np.abs(r[1:] - 1) < 0.2)


def test_bad_inputs_raise():
    with pytest.raises(ConfigError):
        T.DrydenTurbulence(np.random.default_rng(0), "stormy")
    with pytest.raises(ConfigError):
        T.DrydenTurbulence(np.random.RandomState(0), "light")  # type: ignore[arg-type]
    t = T.DrydenTurbulence(np.random.default_rng(0), "light")
    for args in ((0.0, 1.0, 10.0), (0.01, math.nan, 10.0), (0.01, 1.0, math.inf)):
        with pytest.raises(ConfigError):
            t.step(*args)
