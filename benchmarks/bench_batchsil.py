"""Batch SIL throughput: real-time factor per core, beside the three-process
lockstep session flying the same test flight, in the same run.

* the batch SIL (qpsil.batchsil, one process, one core): every mode/axis
  test flight (hover, held transition, cruise; roll and pitch) in a
  session's world (the typical sensors and the estimator, the seed's
  airframe: what ``qpsil run`` flies) and in drawn variations; simulated seconds per wall second and per CPU
  second (= per core);
* where a control step's time goes in the batch SIL (physics, state read,
  autopilot, the wire's rounding), from the same loop timed in pieces;
* JSBSim alone (the ceiling: 400 physics steps per simulated second);
* the three-process lockstep session (``qpsil run``'s supervisor: logger,
  flight, autopilot over UDP, the MCAP log) flying the hover roll step's
  scenario: real-time factor on the wall clock and per CPU second of all
  its processes (the supervisor's own included).

The goal of issue 15 is 200x real time per core. Run by hand:
``.venv/bin/python benchmarks/bench_batchsil.py [--flights N]``; the load
average is printed before and after (the machine is shared).
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from kernel.gains import Gains  # noqa: E402
from qpsil.batchsil import BatchSIL, TestFlight, gains_file  # noqa: E402
from qpsil.variations import draw, of_session  # noqa: E402

GOAL_RTF_PER_CORE = 200.0
FLIGHTS = [TestFlight(m, a) for m in ("quad", "transition", "fw") for a in ("roll", "pitch")]


def _cpu() -> float:
    return time.process_time()


def bench_batch(flights: int) -> dict:
    sim = BatchSIL()
    sim.fly(FLIGHTS[0], variation=of_session(0))  # load and trim once, outside the timing
    rows = []
    for f in FLIGHTS:
        for what, variations in (("session", [of_session(i) for i in range(flights)]), ("varied", [draw(1, i) for i in range(flights)])):
            w0, c0 = time.perf_counter(), _cpu()
            sim_s = 0.0
            ok = 0
            for v in variations:
                rec = sim.fly(f, variation=v)
                sim_s += rec.sim_s
                ok += rec.ok
            wall, cpu = time.perf_counter() - w0, _cpu() - c0
            rows.append((f.label, what, len(variations), ok, sim_s, wall, cpu))
    return {"rows": rows}


def bench_pieces(steps: int = 2000) -> dict:
    """One hover flight's control loop, timed in pieces (the batch SIL's own calls)."""
    from autopilot.config import PARAMS, CheckedParamStore
    from autopilot.control import Autopilot
    from autopilot.mission import MissionRunner
    from autopilot.step import control_step
    from kernel.dialect import mavlink
    from kernel.state import InitialCondition
    from sil.flight import applied_controls, sensor_model, step_messages
    from sil.sensors import SensorSpec
    from sil.wire.codec import FrameCodec
    from sil.wire.messages import (
        HIL_ACTUATORS,
        HIL_SENSOR,
        HIL_STATE,
        ActuatorCommand,
        SensorSample,
        StateSample,
    )

    sim = BatchSIL()
    model = sim.model
    model.reset(InitialCondition("hover", height_m=10.0))
    held = model.trim_controls
    model.set_controls(held)
    ap = Autopilot(CheckedParamStore(PARAMS).config(), 0.01)
    runner = MissionRunner(ap)
    sensors = sensor_model(SensorSpec.typical(), 0, 0.01)
    cs, cz, ca = FrameCodec(HIL_STATE), FrameCodec(HIL_SENSOR), FrameCodec(HIL_ACTUATORS)
    ap.step(StateSample.decode(cs.through(*step_messages(model.state(), sensors, 0)[1])))
    ap.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1.0, 0, 0, 0, 0, 0, 0))
    tot = dict.fromkeys(("physics (4 steps)", "state read", "sensor+state fields", "wire rounding + decode",
                         "estimator + autopilot + mission", "reply apply"), 0.0)
    pc = time.perf_counter
    for k in range(1, steps + 1):
        a = pc()
        s = model.state()
        b = pc()
        z, args = step_messages(s, sensors, k * 10_000)
        c = pc()
        state = StateSample.decode(cs.through(*args))
        sample = SensorSample.decode(cz.through(*z))
        d = pc()
        reply = control_step(ap, runner, state, sample)
        e = pc()
        held, u = applied_controls(ActuatorCommand.decode(ca.through(*reply)), held)
        model.set_controls(u)
        f = pc()
        model.run(4)
        g = pc()
        ap.modes.events.clear()
        runner.outbox.clear()
        tot["state read"] += b - a
        tot["sensor+state fields"] += c - b
        tot["wire rounding + decode"] += d - c + (f - e) * 0.5
        tot["estimator + autopilot + mission"] += e - d
        tot["reply apply"] += (f - e) * 0.5
        tot["physics (4 steps)"] += g - f
    return {k: v / steps * 1e6 for k, v in tot.items()}


def bench_jsbsim(steps: int = 40000) -> float:
    from kernel.state import InitialCondition

    sim = BatchSIL()
    sim.model.reset(InitialCondition("hover", height_m=10.0))
    run = sim.model.jsbsim.run
    best = 0.0
    for _ in range(3):
        t = time.perf_counter()
        for _ in range(steps // 3):
            run()
        best = max(best, (steps // 3) / (time.perf_counter() - t))
    return best


def bench_session(settle_s: float) -> dict:
    from qpsil.validation import push_hook
    from sil.scenario import parse_scenario
    from sil.supervisor import SessionConfig, run_session

    flight = TestFlight("quad", "roll", settle_s=settle_s)
    gf = gains_file({("quad", "roll"): Gains(1.3, 0.12, 0.06)})
    with tempfile.TemporaryDirectory() as tmp:
        scenario = parse_scenario(flight.scenario_text(0), str(Path(tmp) / "flight.toml"))
        cfg = SessionConfig(scenario=scenario, out_dir=Path(tmp) / "session", lockstep=True, seed=0,
                            gcs_targets=(), live=False)
        ch0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        c0, w0 = _cpu(), time.perf_counter()
        res = run_session(cfg, before_release=push_hook(gf, {}))
        wall_all = time.perf_counter() - w0
        ch1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = (_cpu() - c0) + (ch1.ru_utime - ch0.ru_utime) + (ch1.ru_stime - ch0.ru_stime)
        if not res.ok:
            raise SystemExit(f"the session failed: {res.reason}")
        return {"sim_s": res.sim_time_s, "wall_s": res.wall_time_s, "wall_all_s": wall_all, "cpu_s": cpu}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--flights", type=int, default=3, help="flights per mode/axis and kind (default 3)")
    args = p.parse_args()
    print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())} ({os.cpu_count()} cores)")
    b = bench_batch(args.flights)
    print(f"\nbatch SIL, one process (flights of {FLIGHTS[0].settle_s:g} s settle + 1 s lead-in + "
          f"{FLIGHTS[0].horizon_s:g} s step; the transition flies ~5 s more to its hold):")
    print(f"  {'flight':<17}{'world':<9}{'n':>3}{'ok':>4}{'sim s':>8}{'wall s':>8}{'RTF':>7}{'RTF/core':>10}")
    sim_t = wall_t = cpu_t = 0.0
    for label, what, n, ok, sim_s, wall, cpu in b["rows"]:
        print(f"  {label:<17}{what:<9}{n:>3}{ok:>4}{sim_s:>8.1f}{wall:>8.2f}{sim_s / wall:>7.1f}{sim_s / cpu:>10.1f}")
        sim_t, wall_t, cpu_t = sim_t + sim_s, wall_t + wall, cpu_t + cpu
    batch_core = sim_t / cpu_t
    print(f"  {'all':<26}{sim_t:>15.1f}{wall_t:>8.2f}{sim_t / wall_t:>7.1f}{batch_core:>10.1f}")
    pieces = bench_pieces()
    total = sum(pieces.values())
    print(f"\nbatch SIL control step, hover, typical sensors: {total:.0f} us on the wall clock = "
          f"{0.01e6 / total:.0f}x real time (timed in pieces, under the load printed)")
    for k, v in pieces.items():
        print(f"  {k:<32}{v:>7.1f} us  {100 * v / total:>4.0f} %")
    js = bench_jsbsim()
    print(f"\nJSBSim alone: {js:,.0f} physics steps/s = {js / 400:.0f}x real time at 400 Hz (the ceiling)")
    print("\nthree-process lockstep session (supervisor, logger, flight, autopilot; hover roll step; "
          "typical sensors):")
    for settle in (1.0, 60.0):
        s = bench_session(settle)
        session_core = s["sim_s"] / s["cpu_s"]
        print(f"  settle {settle:g} s: {s['sim_s']:.2f} s simulated in {s['wall_s']:.2f} s from release "
              f"({s['wall_all_s']:.2f} s with start-up): RTF {s['sim_s'] / s['wall_s']:.1f} on the wall clock; "
              f"{s['cpu_s']:.2f} CPU s in all processes with start-up: RTF {session_core:.1f} per core")
    print(f"\nRTF per core: batch SIL {batch_core:.1f}, three-process session {session_core:.1f} (the long one) "
          f"({batch_core / session_core:.1f}x); goal {GOAL_RTF_PER_CORE:.0f}: "
          f"{'met' if batch_core >= GOAL_RTF_PER_CORE else 'not met'}")
    print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
