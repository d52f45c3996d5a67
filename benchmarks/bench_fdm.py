"""In-process physics speed of sil.fdm.FlightModel.

Runs the loop the flight process runs at a 100 Hz control rate over 400 Hz
physics: set_controls and state() once every 4 physics steps. Prints
physics steps per second for a hover and a turbulent cruise, best of a few
repeats (the machines are shared and noisy). Target: >= 50,000 steps/s.

    .venv/bin/python benchmarks/bench_fdm.py [--seconds 20]
"""

from __future__ import annotations

import argparse
import time

from sil.fdm import FlightModel, InitialCondition, Wind

TARGET_STEPS_PER_S = 50_000


def measure(model: FlightModel, ic: InitialCondition, wind: Wind, sim_seconds: float,
            steps_per_control: int = 4) -> float:
    """Physics steps per wall-clock second for ``sim_seconds`` of flight."""
    model.reset(ic, wind, seed=1)
    u = list(model.trim_controls)
    n_control = int(sim_seconds * model.physics_rate_hz) // steps_per_control
    t0 = time.perf_counter()
    for k in range(n_control):
        u[5] = model.trim_controls[5] + (0.02 if k & 64 else -0.02)  # a small aileron square wave
        model.set_controls(u)
        model.run(steps_per_control)
        model.state()
    wall = time.perf_counter() - t0
    return n_control * steps_per_control / wall


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per run")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)

    t0 = time.perf_counter()
    model = FlightModel()
    build_ms = (time.perf_counter() - t0) * 1e3
    t0 = time.perf_counter()
    model.reset(InitialCondition("cruise", height_m=100.0, airspeed_mps=18.0))
    trim_ms = (time.perf_counter() - t0) * 1e3
    t0 = time.perf_counter()
    model.reset(InitialCondition("hover", height_m=10.0))
    hover_ms = (time.perf_counter() - t0) * 1e3
    print(f"model build {build_ms:.1f} ms; first cruise reset (trim solve) {trim_ms:.1f} ms; "
          f"hover reset {hover_ms:.1f} ms")

    cases = {
        "hover, calm": (InitialCondition("hover", height_m=10.0), Wind()),
        "cruise 18 m/s, moderate turbulence": (
            InitialCondition("cruise", height_m=100.0, airspeed_mps=18.0),
            Wind(north_mps=3.0, turbulence="moderate")),
    }
    worst = float("inf")
    for name, (ic, wind) in cases.items():
        best = max(measure(model, ic, wind, args.seconds) for _ in range(args.repeats))
        worst = min(worst, best)
        print(f"{name:38s} {best:10,.0f} physics steps/s "
              f"({best / model.physics_rate_hz:,.0f}x real time at {model.physics_rate_hz:g} Hz)")
    verdict = "meets" if worst >= TARGET_STEPS_PER_S else "MISSES"
    print(f"target {TARGET_STEPS_PER_S:,} steps/s: {verdict} (slowest case {worst:,.0f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
