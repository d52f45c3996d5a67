"""A PARAM_SET burst during a hover: how long does it hold a control step back?

Starts ``python -m sil.flight`` (the JSBSim quadplane, airborne hover at
10 m) and ``python -m autopilot`` (with a parameter file, so every accepted
write is to be saved), arms in the air, lets the hover settle, then sends
``--writes`` (default 5,000) PARAM_SETs of Q_RLL_P as fast as one socket
sends them (values alternating, so each is a real change) and waits until
the autopilot has echoed them all. Measured, without and with the burst:

* **step interval** (wall): the time between consecutive control steps, as
  the ``ctrl`` DEBUG_FLOAT_ARRAY of each step arrives at a ground link, next
  to the simulated period (10 ms). In real time a step held back by more
  than one period shows as an interval over two periods; in lockstep the
  flight waits for every reply, so the worst interval is the stall;
* the autopilot's own **worst step** (state in to reply and telemetry out)
  and **worst ground-link slice** (the most a state can wait behind
  ground-link work), from its ``--stats``;
* in real time, the flight's **missing** replies (a period that ended
  unanswered) and the saver's **saves** (how many file writes the burst cost).

Run by hand: ``.venv/bin/python benchmarks/bench_params.py [--writes N]
[--clock lockstep|realtime|both]``. ``PYTHONPATH=/other/tree`` runs the
processes of another tree (e.g. main before this change) through the same
measurement; its stats may lack the newer counters (shown as "-").
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from kernel.dialect import mavlink as M  # noqa: E402
from sil.wire.link import Link, parse_endpoint  # noqa: E402

PERIOD_S = 0.01


def _wait_ports(path: Path, proc: subprocess.Popen, what: str) -> dict:
    end = time.monotonic() + 60
    while time.monotonic() < end:
        if proc.poll() is not None:
            raise SystemExit(f"{what} exited with {proc.returncode}")
        try:
            return json.loads(path.read_text())
        except (FileNotFoundError, json.JSONDecodeError):
            time.sleep(0.02)
    raise SystemExit(f"{what} did not start")


class Run:
    def __init__(self, tmp: Path, clock: str) -> None:
        # The processes run the tree PYTHONPATH names (default: this one), from
        # a scratch folder, so no other tree on sys.path[0] wins.
        env = dict(os.environ, PYTHONPATH=os.environ.get("PYTHONPATH") or str(REPO))
        self.tmp = tmp
        clk = ["--lockstep"] if clock == "lockstep" else ["--realtime", "--speed", "1"]
        self.flight = subprocess.Popen(
            [sys.executable, "-m", "sil.flight", "--bind", "udp:127.0.0.1:0", "--ic", "hover:10", *clk,
             "--port-file", str(tmp / "flight.ports"), "--stats", str(tmp / "flight.stats.json")],
            stdout=subprocess.DEVNULL, stderr=open(tmp / "flight.log", "w"), env=env, cwd=tmp)
        sim = _wait_ports(tmp / "flight.ports", self.flight, "flight")["sil"]
        self.tele = Link("telemetry", system_id=255, component_id=190, rcvbuf=16 << 20,
                         accept_ids={M.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY, M.MAVLINK_MSG_ID_COMMAND_ACK,
                                     M.MAVLINK_MSG_ID_HEARTBEAT})
        self.tele.fast_decode(M.MAVLink_debug_float_array_message)
        self.ap = subprocess.Popen(
            [sys.executable, "-m", "autopilot", "--sim", sim, "--gcs-bind", "udp:127.0.0.1:0",
             "--gcs-target", f"udp:127.0.0.1:{self.tele.address[1]}", "--params", str(tmp / "params.json"),
             "--lockstep" if clock == "lockstep" else "--realtime",
             "--port-file", str(tmp / "ap.ports"), "--stats", str(tmp / "ap.stats.json")],
            stdout=subprocess.DEVNULL, stderr=open(tmp / "ap.log", "w"), env=env, cwd=tmp)
        self.ap_addr = parse_endpoint(_wait_ports(tmp / "ap.ports", self.ap, "autopilot")["gcs"])
        self.arrivals: list[tuple[float, int]] = []  # (wall s, time_usec) of each step's ctrl record

    def pump(self, timeout: float = 0.0) -> list:
        others = []
        for m in self.tele.recv(timeout):
            if m.get_type() == "DEBUG_FLOAT_ARRAY":
                self.arrivals.append((time.monotonic(), m.time_usec))
            else:
                others.append(m)
        return others

    def arm(self) -> None:
        end = time.monotonic() + 30
        while time.monotonic() < end:
            self.tele.send(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0,
                                                          0, 0, 0), to=self.ap_addr)
            t = time.monotonic() + 0.5
            while time.monotonic() < t:
                for m in self.pump(0.05):
                    if m.get_type() == "COMMAND_ACK" and m.command == M.MAV_CMD_COMPONENT_ARM_DISARM \
                            and m.result == M.MAV_RESULT_ACCEPTED:
                        return
        raise SystemExit("the autopilot did not arm")

    def settle(self, sim_s: float) -> None:
        t0 = self.arrivals[-1][1] if self.arrivals else 0
        while not self.arrivals or self.arrivals[-1][1] - t0 < sim_s * 1e6:
            self.pump(0.05)

    def window(self, since: float) -> list[tuple[float, int]]:
        return [a for a in self.arrivals if a[0] >= since]

    def burst(self, n: int) -> tuple[float, float]:
        """Send n PARAM_SETs as fast as possible; wait for every echo. (send s, until all echoed s)."""
        sender = Link("burst", system_id=255, component_id=190, rcvbuf=16 << 20,
                      accept_ids={M.MAVLINK_MSG_ID_PARAM_VALUE})
        msgs = [sender.pack(M.MAVLink_param_set_message(1, 1, b"Q_RLL_P", 2.45 if i % 2 else 2.4,
                                                        M.MAV_PARAM_TYPE_REAL32)) for i in range(n)]
        t0 = time.monotonic()
        for i, data in enumerate(msgs):
            sender.send_raw(data, self.ap_addr, msgs=1)
            if i % 64 == 0:
                self.pump(0.0)
        t_sent = time.monotonic() - t0
        echoed = 0
        end = time.monotonic() + 120
        while echoed < n and time.monotonic() < end:
            echoed += len(sender.recv(0.01))
            self.pump(0.0)
        t_all = time.monotonic() - t0
        sender.close()
        if echoed < n:
            print(f"  warning: {echoed} of {n} writes echoed")
        return t_sent, t_all

    def stop(self) -> tuple[dict, dict]:
        for p in (self.ap, self.flight):
            p.terminate()
        for p in (self.ap, self.flight):
            p.wait(20)
        self.tele.close()
        load = lambda n: json.loads((self.tmp / n).read_text()) if (self.tmp / n).exists() else {}  # noqa: E731
        return load("ap.stats.json"), load("flight.stats.json")


def intervals(window: list[tuple[float, int]]) -> tuple[float, float, int]:
    """(worst wall interval ms, worst sim interval ms, steps) over consecutive records."""
    worst_wall = worst_sim = 0.0
    for (w0, t0), (w1, t1) in zip(window, window[1:]):
        worst_wall = max(worst_wall, (w1 - w0) * 1e3)
        worst_sim = max(worst_sim, (t1 - t0) * 1e-3)
    return worst_wall, worst_sim, len(window)


def bench(clock: str, writes: int) -> dict:
    with tempfile.TemporaryDirectory(prefix="qpsil-bench-params-") as d:
        run = Run(Path(d), clock)
        try:
            run.arm()
            run.settle(2.0)
            t_quiet = time.monotonic()
            run.settle(3.0)
            quiet = intervals(run.window(t_quiet))
            t_burst = time.monotonic()
            t_sent, t_all = run.burst(writes)
            run.settle(1.0)
            loud = intervals(run.window(t_burst))
            saved = json.loads((Path(d) / "params.json").read_text()) if (Path(d) / "params.json").exists() else {}
        finally:
            ap, fl = run.stop()
    c = ap.get("counters", {})
    return {"clock": clock, "quiet": quiet, "burst": loud, "t_sent": t_sent, "t_all": t_all,
            "worst_step_ms": c.get("worst_step_ms"), "worst_slice_ms": c.get("worst_gcs_slice_ms"),
            "worst_slice_cpu_ms": c.get("worst_gcs_slice_cpu_ms"),
            "accepted": ap.get("params", {}).get("sets_accepted"),
            "saves": (ap.get("param_saver") or {}).get("saves"),
            "missing": fl.get("counters", {}).get("missing"), "exit": (ap.get("exit_code"), fl.get("exit_code")),
            "on_disk": saved.get("params", {}).get("Q_RLL_P"), "mode": ap.get("mode")}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--writes", type=int, default=5000)
    ap.add_argument("--clock", choices=("lockstep", "realtime", "both"), default="both")
    a = ap.parse_args()
    clocks = ("lockstep", "realtime") if a.clock == "both" else (a.clock,)
    fmt = lambda v, f=".2f": "-" if v is None else format(v, f)  # noqa: E731
    print(f"bench_params: {a.writes} PARAM_SETs of Q_RLL_P at full rate during a hover at 10 m "
          f"(control period {PERIOD_S * 1e3:g} ms); processes from "
          f"{os.environ.get('PYTHONPATH') or REPO}")
    for clock in clocks:
        r = bench(clock, a.writes)
        qw, qs, qn = r["quiet"]
        bw, bs, bn = r["burst"]
        print(f"\n[{clock}]")
        print(f"  step interval, wall, worst: {qw:8.2f} ms without writes ({qn} steps), "
              f"{bw:8.2f} ms during the burst ({bn} steps); simulated worst {bs:.2f} ms")
        if clock == "realtime":
            print(f"  worst control-step delay during the burst: {max(0.0, bw - PERIOD_S * 1e3):.2f} ms beyond "
                  f"one period; flight replies missing (whole run): {fmt(r['missing'], 'd')}")
        print(f"  autopilot worst step {fmt(r['worst_step_ms'])} ms, worst ground-link slice "
              f"{fmt(r['worst_slice_ms'])} ms wall, {fmt(r['worst_slice_cpu_ms'])} ms CPU (the most a state "
              f"waited behind writes; wall beyond CPU is the machine's scheduler)")
        print(f"  burst sent in {r['t_sent']:.2f} s, all {fmt(r['accepted'], 'd')} writes accepted and echoed "
              f"after {r['t_all']:.2f} s; file saves {fmt(r['saves'], 'd')}; on disk Q_RLL_P = "
              f"{r['on_disk']}; mode at the end {r['mode']}; exit codes (autopilot, flight) {r['exit']}")


if __name__ == "__main__":
    main()
