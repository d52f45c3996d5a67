"""Benchmark of the air: the Dryden model against MIL-F-8785C, its cost,
and the SIL hover in light turbulence per seed.

Targets (issue 12): gust std and spectrum within 20 % of the
specification's in hover and cruise, light and moderate; for any seed the
hover holds 10 m +-1.5 m and the logged airspeed's std is within 20 % of
the specification's. Run by hand::

    .venv/bin/python benchmarks/bench_air.py [--hover-s 300] [--seeds 1 2 77 1234] [--no-sil]

Part 1 runs ``sil.turbulence`` alone (long runs: 600 correlation lengths).
Part 2 flies ``qpsil run`` hovers at 10 m in a 1.8 m/s wind (the issue's
case) and compares each seed's airspeed spread with what the specification
predicts for a window of the same length, computed here by spectral
synthesis of the MIL-F-8785C spectra (random-phase sums of cosines, not
sil.turbulence's filters), and with its ensemble value.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.signal import welch

from kernel.telemetry import FlightMode, ctrl_index
from sil.log.reader import LogReader
from sil.turbulence import DrydenTurbulence, dryden_psd_hz, spec_params

WIND = 1.8
HEIGHT = 10.0


def part1() -> None:
    print("1. sil.turbulence against MIL-F-8785C (std over 600 L_u/V; Welch PSD in 8 log bands "
          "0.05-2 Hz against the Dryden PSD)")
    bands = np.geomspace(0.05, 2.0, 9)
    for level in ("light", "moderate"):
        for case, h, V in (("hover", 10.0, 1.8), ("cruise", 30.0, 18.0)):
            p = spec_params(level, h)
            dt = 0.05
            n = int(600 * p.L_u / V / dt)
            g = DrydenTurbulence(np.random.default_rng(11), level).run(n, dt, V, h)
            ratio = g.std(axis=0) / np.array(p.sigmas)
            f, pxx = welch(g, fs=1 / dt, nperseg=4096, axis=0)
            theory = dryden_psd_hz(f, V, p)
            worst = 0.0
            for i in range(3):
                for lo, hi in zip(bands[:-1], bands[1:]):
                    m = (f >= lo) & (f < hi)
                    worst = max(worst, abs(pxx[m, i].mean() / theory[i][m].mean() - 1))
            print(f"   {level:<9}{case:<7} h {h:4.0f} m V {V:4.1f} m/s: sigma u v w = "
                  f"{p.sigma_u:.3f} {p.sigma_v:.3f} {p.sigma_w:.3f} m/s, std/sigma = "
                  f"{' '.join(f'{r:.3f}' for r in ratio)}; worst PSD band {100 * worst:.1f} % off")
    t = DrydenTurbulence(np.random.default_rng(0), "light", mean_wind_ned=(WIND, 0, 0))
    n = 200_000
    t0 = time.perf_counter()
    for _ in range(n):
        t.step_ned(0.0025, (0.05, -0.02, 0.01), HEIGHT)
    print(f"   cost: {(time.perf_counter() - t0) / n * 1e6:.2f} us per step_ned (one per 400 Hz physics step)")


def _spec_psd(f: np.ndarray, V: float, sig: tuple[float, float, float], L: tuple[float, float, float]):
    om = 2 * np.pi * f / V
    su = 2 * np.pi / V * sig[0] ** 2 * 2 * L[0] / np.pi / (1 + (L[0] * om) ** 2)

    def lat(s: float, length: float) -> np.ndarray:
        x2 = (length * om) ** 2
        return 2 * np.pi / V * s**2 * length / np.pi * (1 + 3 * x2) / (1 + x2) ** 2

    return su, lat(sig[1], L[1]), lat(sig[2], L[2])


def spec_window_std(T: float, V: float, level: str = "light", n_real: int = 300) -> tuple[float, float, float]:
    """(mean, sd) of the std over a T-second window of |W + g|, g synthesised
    from the spectra (Shinozuka's random-phase cosine sums; MIL-F-8785C
    sigma and L at 10 m from the formulas), and the ensemble std."""
    h = HEIGHT / 0.3048
    sw = 0.1 * {"light": 15.0, "moderate": 30.0}[level] * 1852 / 3600
    k = 0.177 + 0.000823 * h
    su = sw / k**0.4
    lu = h / k**1.2 * 0.3048
    sig, L = (su, su, sw), (lu, lu, HEIGHT)
    rng = np.random.default_rng(0)
    dt = 0.1
    t = np.arange(0, T, dt)
    f = np.linspace(0.5 / T / 4, 5.0, 4000)  # covers well below 1/T (the window's slow part)
    df = f[1] - f[0]
    amps = [np.sqrt(2 * s * df) for s in _spec_psd(f, V, sig, L)]
    stds = []
    for _ in range(n_real):
        g = np.stack([(a[None, :] * np.cos(2 * np.pi * f[None, :] * t[:, None]
                                          + rng.uniform(0, 2 * np.pi, len(f))[None, :])).sum(1) for a in amps], 1)
        stds.append(np.linalg.norm(g + np.array([WIND, 0.0, 0.0]), axis=1).std())
    ens = rng.standard_normal((400_000, 3)) * np.array(sig)
    return (float(np.mean(stds)), float(np.std(stds)),
            float(np.linalg.norm(ens + np.array([WIND, 0.0, 0.0]), axis=1).std()))


def part2(seeds: list[int], hover_s: float) -> None:
    print(f"\n2. qpsil run: hover {hover_s:g} s at {HEIGHT:g} m in a {WIND} m/s wind, light turbulence, "
          "typical sensors, varied airframe")
    # fewer realisations for a longer window: the same cost (samples x realisations), still >= 30
    mean_w, sd_w, ens = spec_window_std(hover_s - 10.0, WIND, n_real=max(30, int(300 * 300 / hover_s)))
    print(f"   specification (spectral synthesis): airspeed std over {hover_s - 10:g} s = {mean_w:.3f} "
          f"+- {sd_w:.3f} m/s (window), {ens:.3f} m/s (ensemble)")
    with tempfile.TemporaryDirectory() as tmp:
        scen = Path(tmp) / "hover.toml"
        scen.write_text(f'[scenario]\nname = "hover-long"\n\n[wind]\nnorth_mps = {WIND}\nturbulence = "light"\n\n'
                        '[[step]]\naction = "arm"\n\n[[step]]\naction = "takeoff"\nheight_m = 10.0\n\n'
                        f'[[step]]\naction = "hover"\nduration_s = {hover_s}\n\n[[step]]\naction = "land"\n')
        print(f"   {'seed':>6} {'height min..max m':>18} {'airspeed mean':>14} {'std':>6} {'max':>6} "
              f"{'std/window':>11} {'std/ensemble':>13} {'wall s':>7}")
        for seed in seeds:
            out = Path(tmp) / f"s{seed}"
            t0 = time.perf_counter()
            p = subprocess.run([sys.executable, "-m", "qpsil.cli", "run", str(scen), "--seed", str(seed),
                                "--out", str(out), "--no-gcs", "--quiet"], capture_output=True, text=True)
            wall = time.perf_counter() - t0
            if p.returncode != 0:
                print(f"   {seed:>6} FAILED: {p.stderr.strip().splitlines()[-1]}")
                continue
            log = LogReader(out / "session.mcap")
            t, c = log.ctrl()
            mode = c[:, ctrl_index("mode")]
            t0h = t[np.argmax((mode == FlightMode.HOVER) & (t > 1.0))] + 10.0
            t1h = t[mode == FlightMode.LAND][0]
            sel = (t > t0h) & (t < t1h)
            alt = c[sel, ctrl_index("alt")]
            air = np.array([(r.log_time_ns * 1e-9, r.data["true_airspeed"] * 0.01)
                            for r in log.messages(["mavlink/HIL_STATE_QUATERNION"])])
            v = air[(air[:, 0] > t0h) & (air[:, 0] < t1h), 1]
            print(f"   {seed:>6} {alt.min():8.2f}..{alt.max():<8.2f} {v.mean():14.2f} {v.std():6.2f} {v.max():6.2f} "
                  f"{v.std() / mean_w:11.2f} {v.std() / ens:13.2f} {wall:7.1f}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--hover-s", type=float, default=300.0)
    ap.add_argument("--seeds", type=int, nargs="*", default=[1, 2, 77, 1234])
    ap.add_argument("--no-sil", action="store_true")
    a = ap.parse_args()
    print(f"load average {os.getloadavg()[0]:.1f}, python {sys.version.split()[0]}, numpy {np.__version__}")
    part1()
    if not a.no_sil:
        part2(a.seeds, a.hover_s)
    return 0


if __name__ == "__main__":
    sys.exit(main())
