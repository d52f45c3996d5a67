"""Hostile well-formed input against a hovering SIL session, as issue 11 probed it.

Starts ``python -m sil.flight`` (hover at 10 m, real time x1, ``--control``
the probe's own control link where the tree knows the option) and
``python -m autopilot`` (parameter file), arms from qpsil's ground id 255,
then, from a stranger (system id 42, its own sockets):

1. PARAM_SET Q_RLL_P = 1e-45, SET_MODE LAND, a forced disarm in flight;
2. COMMAND_LONG DO_SET_MODE with param1 NaN and inf (used to crash it);
3. a NaN HIL_STATE_QUATERNION and one with time_usec 2^62 to the SIL port;
4. DO_PAUSE_CONTINUE (pause) to the flight;
5. bursts of 256 and 3,107 PARAM_SETs from id 255 (the worst step
   interval as the telemetry shows it, against the 10 ms period);
6. last, the flight stopped (SIGSTOP) while a stranger sends HEARTBEATs to
   the autopilot's SIL port: how long until the autopilot declares the SIL
   link lost (FS_SIL_TMO 5 s)?

Prints what each probe changed. Run by hand (``PYTHONPATH=TREE`` picks the
tree whose processes are probed): ``.venv/bin/python benchmarks/probe_hostile.py``.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from kernel.dialect import mavlink as M  # noqa: E402
from kernel.telemetry import FlightMode  # noqa: E402
from sil.wire.link import Link, parse_endpoint  # noqa: E402


def wait_ports(path: Path, proc) -> dict:
    end = time.monotonic() + 60
    while time.monotonic() < end:
        if proc.poll() is not None:
            raise SystemExit(f"exited with {proc.returncode}")
        try:
            return json.loads(path.read_text())
        except (FileNotFoundError, json.JSONDecodeError):
            time.sleep(0.02)
    raise SystemExit("did not start")


def main() -> None:
    # --skip 2,3b: leave out probes (e.g. the crashing ones, to see the rest on an old tree)
    skip = set(sys.argv[sys.argv.index("--skip") + 1].split(",")) if "--skip" in sys.argv else set()
    tree = os.environ.get("PYTHONPATH") or str(REPO)
    env = dict(os.environ, PYTHONPATH=tree)
    tmp = Path(tempfile.mkdtemp(prefix="qpsil-probe-"))
    ctl = Link("control", system_id=255, component_id=190)
    helptext = subprocess.run([sys.executable, "-m", "sil.flight", "--help"], env=env, cwd=tmp,
                              capture_output=True, text=True).stdout
    control = ["--control", f"udp:127.0.0.1:{ctl.address[1]}"] if "--control udp" in helptext else []
    flight = subprocess.Popen([sys.executable, "-m", "sil.flight", "--ic", "hover:10", "--realtime", "--speed", "1",
                               *control, "--port-file", str(tmp / "f.ports"), "--stats", str(tmp / "f.stats")],
                              env=env, cwd=tmp, stdout=subprocess.DEVNULL, stderr=open(tmp / "flight.log", "w"))
    sim = wait_ports(tmp / "f.ports", flight)["sil"]
    gcs = Link("gcs", system_id=255, component_id=190, rcvbuf=16 << 20)
    ap = subprocess.Popen([sys.executable, "-m", "autopilot", "--sim", sim, "--gcs-bind", "udp:127.0.0.1:0",
                           "--gcs-target", f"udp:127.0.0.1:{gcs.address[1]}", "--params", str(tmp / "p.json"),
                           "--realtime", "--port-file", str(tmp / "a.ports"), "--stats", str(tmp / "a.stats")],
                          env=env, cwd=tmp, stdout=subprocess.DEVNULL, stderr=open(tmp / "ap.log", "w"))
    ports = wait_ports(tmp / "a.ports", ap)
    ap_gcs, ap_sil, fl = parse_endpoint(ports["gcs"]), parse_endpoint(ports["sil"]), parse_endpoint(sim)
    stranger = Link("stranger", system_id=42, component_id=190)
    state = {"mode": None, "armed": None, "steps": [], "roll": 0.0}

    def pump(dt: float) -> list:
        end = time.monotonic() + dt
        got = []
        while True:
            for m in gcs.recv(0.01):
                k = m.get_type()
                if k == "HEARTBEAT" and m.get_srcComponent() == 1:
                    state["mode"] = FlightMode(m.custom_mode).name
                    state["armed"] = bool(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
                elif k == "DEBUG_FLOAT_ARRAY":
                    state["steps"].append((time.monotonic(), m.time_usec))
                elif k == "ATTITUDE":
                    state["roll"] = max(state["roll"], abs(m.roll))
                got.append(m)
            if time.monotonic() >= end:
                return got

    def q_rll_p() -> float | None:
        gcs.send(M.MAVLink_param_request_read_message(1, 1, b"Q_RLL_P", -1), to=ap_gcs)
        for m in pump(0.5):
            if m.get_type() == "PARAM_VALUE" and m.param_id == "Q_RLL_P":
                return m.param_value
        return None

    def worst(since: float) -> float:
        s = [w for w, _ in state["steps"] if w >= since]
        return max((b - a for a, b in zip(s, s[1:])), default=math.nan) * 1e3

    def alive() -> str:
        return "running" if ap.poll() is None else f"EXITED {ap.returncode}"

    try:
        gcs.send(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0),
                 to=ap_gcs)
        pump(3.0)
        print(f"tree {tree}; armed {state['armed']} in {state['mode']}, Q_RLL_P {q_rll_p()}")
        stranger.send(M.MAVLink_param_set_message(1, 1, b"Q_RLL_P", 1e-45, M.MAV_PARAM_TYPE_REAL32), to=ap_gcs)
        pump(0.5)
        print(f"1a stranger PARAM_SET Q_RLL_P 1e-45: Q_RLL_P now {q_rll_p()}")
        stranger.send(M.MAVLink_set_mode_message(1, 1, int(FlightMode.LAND)), to=ap_gcs)
        pump(1.5)
        print(f"1b stranger SET_MODE LAND: mode {state['mode']}")
        if state["mode"] == "LAND":  # back to a hover for the next probes
            gcs.send(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, int(FlightMode.HOVER),
                                                    0, 0, 0, 0, 0), to=ap_gcs)
            pump(1.0)
        stranger.send(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0,
                                                     0, 0), to=ap_gcs)
        pump(1.0)
        print(f"1c stranger forced disarm in flight: armed {state['armed']}, mode {state['mode']}")
        if not state["armed"]:  # re-arm in the air (as it falls) for the remaining probes
            gcs.send(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0,
                                                    0), to=ap_gcs)
            pump(3.0)
            print(f"   re-armed from id 255 for the next probes: armed {state['armed']}, mode {state['mode']}")
        for p1 in (() if "2" in skip else (math.nan, math.inf)):
            stranger.send(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_DO_SET_MODE, 0, p1, 3, 0, 0, 0, 0, 0),
                          to=ap_gcs)
            gcs.send(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_DO_SET_MODE, 0, p1, 3, 0, 0, 0, 0, 0),
                     to=ap_gcs)
            pump(0.5)
            print(f"2  DO_SET_MODE param1 {p1} (stranger and id 255): autopilot {alive()}")
        nan = M.MAVLink_hil_state_quaternion_message(10**12, [math.nan, 0, 0, 0], 0, 0, 0, 18587000, 1030856000, 10000,
                                                     0, 0, 0, 0, 0, 0, 0, -1000)
        if "3a" not in skip:
            stranger.send(nan, to=ap_sil)
        pump(0.5)
        print(f"3a stranger NaN state to the SIL port: mode {state['mode']}, armed {state['armed']}, {alive()}")
        far = M.MAVLink_hil_state_quaternion_message(2**62, [1, 0, 0, 0], 0, 0, 0, 18587000, 1030856000, 10000,
                                                     0, 0, 0, 0, 0, 0, 0, -1000)
        if "3b" not in skip:
            stranger.send(far, to=ap_sil)
        pump(0.5)
        print(f"3b stranger state with time_usec 2^62: autopilot {alive()}, mode {state['mode']}")
        n0 = len(state["steps"])
        stranger.send(M.MAVLink_command_long_message(1, 25, M.MAV_CMD_DO_PAUSE_CONTINUE, 0, 0, 0, 0, 0, 0, 0, 0),
                      to=fl)
        pump(2.0)
        print(f"4  stranger pause to the flight: {len(state['steps']) - n0} control steps in the next 2 s "
              f"(200 = not paused)")
        if len(state["steps"]) - n0 < 100:
            ctl.send(M.MAVLink_command_long_message(1, 25, M.MAV_CMD_DO_PAUSE_CONTINUE, 0, 1, 0, 0, 0, 0, 0, 0),
                     to=fl)
            stranger.send(M.MAVLink_command_long_message(1, 25, M.MAV_CMD_DO_PAUSE_CONTINUE, 0, 1, 0, 0, 0, 0, 0,
                                                         0), to=fl)
            pump(1.0)
        for n in (256, 3107):
            state["roll"] = 0.0
            t0 = time.monotonic()
            for i in range(n):
                gcs.send(M.MAVLink_param_set_message(1, 1, b"Q_RLL_P", 2.4 if i % 2 else 2.45,
                                                     M.MAV_PARAM_TYPE_REAL32), to=ap_gcs)
            pump(6.0)
            print(f"5  burst of {n} PARAM_SETs: worst step interval {worst(t0):.1f} ms (period 10 ms), "
                  f"max |roll| {state['roll']:.3f} rad, mode {state['mode']}, armed {state['armed']}, {alive()}")
        os.kill(flight.pid, signal.SIGSTOP)
        t0 = time.monotonic()
        while ap.poll() is None and time.monotonic() - t0 < 30.0:
            stranger.send(M.MAVLink_heartbeat_message(1, 0, 0, 0, 4, 3), to=ap_sil)
            pump(0.2)
        lost = time.monotonic() - t0
        print(f"6  flight stopped, stranger heartbeats to the SIL port: autopilot {alive()} after {lost:.1f} s "
              f"(FS_SIL_TMO 5 s)")
        os.kill(flight.pid, signal.SIGCONT)
    finally:
        for p in (ap, flight):
            if p.poll() is None:
                p.terminate()
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
        for link in (gcs, stranger, ctl):
            link.close()
        try:
            s = json.loads((tmp / "a.stats").read_text())
            print(f"autopilot stats: exit {s.get('exit_code')} ({s.get('exit_reason')}); "
                  f"refused {s.get('counters', {}).get('gcs_refused', '-')}, foreign SIL "
                  f"{s.get('counters', {}).get('foreign_sil', '-')}, bad states "
                  f"{s.get('counters', {}).get('bad_states')}")
        except (OSError, ValueError):
            print(f"autopilot left no stats; its log ends: {(tmp / 'ap.log').read_text()[-300:]}")


if __name__ == "__main__":
    main()
