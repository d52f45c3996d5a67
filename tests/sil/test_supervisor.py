"""`qpsil run` end to end: three real processes, real UDP, a real MCAP file.

These fly the real JSBSim model in lockstep; they are marked ``sil``.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from kernel.telemetry import FlightMode, ctrl_index
from sil.log.reader import LogReader
from sil.scenario import parse_scenario
from sil.supervisor import SessionConfig, run_session
from sil.wire.link import Link

pytestmark = pytest.mark.sil

SHORT = """\
[scenario]
name = "short"

[[step]]
action = "arm"

[[step]]
action = "takeoff"
height_m = 3.0

[[step]]
action = "hover"
duration_s = 2.0

[[step]]
action = "land"
"""

LONG = SHORT.replace("duration_s = 2.0", "duration_s = 600.0")


def qpsil(*args: str, **kw) -> subprocess.Popen:
    # a kernel-picked ground link port: tests use no fixed port
    extra = ("--gcs", "0") if args[0] == "run" and "--gcs" not in args else ()
    return subprocess.Popen([sys.executable, "-m", "qpsil.cli", *args, *extra], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kw)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie not yet reaped by its (dead) parent counts as gone
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


def _wait_gone(pids, timeout=10.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if not any(_alive(p) for p in pids):
            return True
        time.sleep(0.05)
    return False


def _wait_file(path: Path, timeout=30.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if path.exists():
            try:
                return json.loads(path.read_text())
            except json.JSONDecodeError:
                pass
        time.sleep(0.05)
    raise AssertionError(f"{path} never appeared")


def test_run_hover_end_to_end(tmp_path):
    out = tmp_path / "hover"
    p = qpsil("run", "hover", "--out", str(out), "--no-gcs", "--quiet", "--seed", "4")
    stdout, stderr = p.communicate(timeout=600)
    assert p.returncode == 0, stderr
    assert "complete" in stderr and "real-time factor" in stderr
    log = LogReader(out / "session.mcap")
    topics = log.topics()
    for t in ("HIL_STATE_QUATERNION", "HIL_SENSOR", "HIL_ACTUATOR_CONTROLS", "DEBUG_FLOAT_ARRAY",
              "HEARTBEAT", "PARAM_VALUE", "MISSION_ITEM_INT", "ATTITUDE"):
        assert topics.get(f"mavlink/{t}", 0) > 0, t
    assert topics["mavlink/HIL_STATE_QUATERNION"] == topics["mavlink/HIL_ACTUATOR_CONTROLS"]
    meta = log.metadata()["session"]
    assert meta["seed"] == "4" and meta["scenario_name"] == "hover"
    assert "takeoff" in meta["scenario"]
    params = json.loads(meta["params"])
    assert "Q_RLL_P" in params
    for key in ("qpsil_version", "jsbsim_version", "pymavlink_version", "mcap_version"):
        assert meta[key]
    t, ctrl = log.ctrl()
    hover = ctrl[:, ctrl_index("mode")] == FlightMode.HOVER
    assert hover.sum() > 5000  # 60 s at 100 Hz
    alt = ctrl[hover, ctrl_index("alt")]
    assert abs(alt[-3000:].mean() - 10.0) < 0.5
    summary = json.loads((out / "summary.json").read_text())
    assert summary["ok"] and summary["sim_time_s"] > 60
    assert [s["step"] for s in summary["steps"]] == ["arm", "takeoff 10 m", "hover 60 s", "land"]


def test_run_transition_end_to_end(tmp_path):
    out = tmp_path / "tr"
    p = qpsil("run", "transition", "--out", str(out), "--no-gcs", "--quiet")
    _, stderr = p.communicate(timeout=900)
    assert p.returncode == 0, stderr
    t, ctrl = LogReader(out / "session.mcap").ctrl()
    modes = set(ctrl[:, ctrl_index("mode")].astype(int))
    assert {FlightMode.TAKEOFF, FlightMode.HOVER, FlightMode.TRANSITION, FlightMode.CRUISE,
            FlightMode.BACK_TRANSITION, FlightMode.LAND} <= modes
    cruise = ctrl[:, ctrl_index("mode")] == FlightMode.CRUISE
    assert cruise.sum() > 5000


def _messages(path: Path) -> list[tuple[str, int, str]]:
    """Every logged message: topic, simulation time (ns), payload as JSON."""
    return [(r.topic, r.log_time_ns, json.dumps(r.data, sort_keys=True))
            for r in LogReader(path).messages()]


def test_same_seed_same_log(tmp_path):
    """Determinism: two sessions of one seed write the same file byte for byte
    (same messages, order, simulated times and chunks), ending at the same simulated instant
    (the autopilot pauses the flight tail_s after the mission: no wall-clock
    tail); another seed flies another flight (air, sensors, airframe)."""
    scen = tmp_path / "short.toml"
    scen.write_text(SHORT.replace('name = "short"', 'name = "short"\n\n[wind]\nnorth_mps = 1.0\n'
                                                    'turbulence = "light"'))
    logs = []
    for k, seed in enumerate((7, 7, 8)):
        out = tmp_path / f"s{k}"
        p = qpsil("run", str(scen), "--out", str(out), "--no-gcs", "--quiet", "--seed", str(seed))
        _, stderr = p.communicate(timeout=300)
        assert p.returncode == 0, stderr
        logs.append(_messages(out / "session.mcap"))
    a, b, c = logs
    # byte for byte: the messages, their publish times (the log time in
    # lockstep), the chunks and the metadata; the wall clock stays beside
    assert (tmp_path / "s0" / "session.mcap").read_bytes() == (tmp_path / "s1" / "session.mcap").read_bytes()
    assert a == b
    states = [[(t, d) for topic, t, d in m if topic == "mavlink/HIL_STATE_QUATERNION"] for m in (a, b, c)]
    reached = [[t for topic, t, _ in m if topic == "mavlink/MISSION_ITEM_REACHED"] for m in (a, b)]
    assert reached[0] == reached[1] and len(reached[0]) == 4
    # the end: the mission's end plus the scenario's tail, exactly, in both
    assert states[0][-1][0] == states[1][-1][0] == reached[0][-1] + 1_000_000_000
    # another seed: other gusts, other sensor errors, another airframe
    assert [d for _, d in states[2]] != [d for _, d in states[0]]
    sensors = [[d for topic, _, d in m if topic == "mavlink/HIL_SENSOR"] for m in (a, c)]
    assert sensors[0][:10] != sensors[1][:10]


def test_two_sessions_side_by_side(tmp_path):
    scen = tmp_path / "short.toml"
    scen.write_text(SHORT)
    procs = [qpsil("run", str(scen), "--out", str(tmp_path / f"p{k}"), "--no-gcs", "--quiet")
             for k in range(2)]
    for p in procs:
        _, stderr = p.communicate(timeout=300)
        assert p.returncode == 0, stderr


def test_ctrl_c_stops_cleanly_and_keeps_the_log(tmp_path):
    scen = tmp_path / "long.toml"
    scen.write_text(LONG)
    out = tmp_path / "int"
    p = qpsil("run", str(scen), "--out", str(out), "--no-gcs", "--quiet")
    pids = _wait_file(out / "pids.json")
    time.sleep(3.0)
    p.send_signal(signal.SIGINT)
    _, stderr = p.communicate(timeout=60)
    assert p.returncode == 130, stderr
    assert "interrupted" in stderr
    assert _wait_gone(pids.values()), "a child outlived the session"
    log = LogReader(out / "session.mcap")  # complete and indexed: opens without recovery
    assert log.topics()["mavlink/HIL_STATE_QUATERNION"] > 100


def test_a_killed_process_is_named(tmp_path):
    scen = tmp_path / "long.toml"
    scen.write_text(LONG)
    out = tmp_path / "kill"
    p = qpsil("run", str(scen), "--out", str(out), "--no-gcs", "--quiet")
    pids = _wait_file(out / "pids.json")
    time.sleep(3.0)
    os.kill(pids["flight"], signal.SIGKILL)
    _, stderr = p.communicate(timeout=60)
    assert p.returncode == 1
    assert "flight process was killed by signal 9" in stderr
    assert _wait_gone(pids.values())
    assert LogReader(out / "session.mcap").topics()["mavlink/HIL_STATE_QUATERNION"] > 100
    summary = json.loads((out / "summary.json").read_text())
    assert not summary["ok"] and "flight" in summary["reason"]


def test_sigkill_of_the_whole_session_is_recoverable(tmp_path):
    scen = tmp_path / "long.toml"
    scen.write_text(LONG)
    out = tmp_path / "k9"
    # real time: publish_time is the wall clock there (a lockstep log's is the
    # log time, and its chunks close every 0.5 s of simulated time)
    p = qpsil("run", str(scen), "--out", str(out), "--no-gcs", "--quiet", "--realtime")
    pids = _wait_file(out / "pids.json")
    time.sleep(4.0)
    t_kill = time.time()
    # children first: killing the supervisor first would send them SIGTERM
    # (PR_SET_PDEATHSIG) and let the logger finish the file cleanly
    for pid in [pids["logger"], pids["flight"], pids["autopilot"], p.pid]:
        os.kill(pid, signal.SIGKILL)
    p.communicate(timeout=30)
    assert _wait_gone(pids.values())
    mcap = out / "session.mcap"
    with pytest.raises(Exception):
        LogReader(mcap).topics()
    r = subprocess.run([sys.executable, "-m", "qpsil.cli", "log", "recover", str(mcap)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    recovered = [f for f in out.iterdir() if f.name != "session.mcap" and f.suffix == ".mcap"]
    assert len(recovered) == 1
    log = LogReader(recovered[0])
    last_wall = max(rec.publish_time_ns for rec in log.messages(["mavlink/HIL_STATE_QUATERNION"]))
    # The logger writes as it goes: a kill loses only what it had not yet
    # written (about the last second; 5 s is generous for a loaded machine).
    assert t_kill - last_wall / 1e9 < 5.0, "more than the last few seconds were lost"


def test_step_timeout_names_the_step_and_line(tmp_path):
    scen = tmp_path / "slow.toml"
    scen.write_text(SHORT.replace("height_m = 3.0", "height_m = 3.0\ntimeout_s = 0.5"))
    out = tmp_path / "to"
    p = qpsil("run", str(scen), "--out", str(out), "--no-gcs", "--quiet")
    _, stderr = p.communicate(timeout=120)
    assert p.returncode == 1
    assert f"step 2 (takeoff 3 m, {scen}:7) timed out after 0.5 s of simulation" in stderr
    assert LogReader(out / "session.mcap").topics()


def test_bad_scenario_is_one_line(tmp_path):
    scen = tmp_path / "bad.toml"
    scen.write_text(SHORT.replace("height_m = 3.0", "height = 3.0"))
    p = qpsil("run", str(scen), "--out", str(tmp_path / "b"), "--no-gcs", "--quiet")
    _, stderr = p.communicate(timeout=60)
    assert p.returncode == 2
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and f"{scen}:9: unknown key 'height'" in lines[0], stderr


def test_process_that_will_not_start(tmp_path):
    cfg = SessionConfig(scenario=parse_scenario(SHORT, "short.toml"), out_dir=tmp_path / "n",
                        gcs_targets=(), python=str(tmp_path / "no-such-python"))
    res = run_session(cfg)
    assert not res.ok and "logger process would not start" in res.reason


def test_telemetry_reaches_a_ground_station(tmp_path):
    """The autopilot sends to every --telemetry target: a station listening there sees the flight."""
    scen = tmp_path / "short.toml"
    scen.write_text(SHORT)
    with Link("gcs") as gcs:
        p = qpsil("run", str(scen), "--out", str(tmp_path / "g"), "--quiet",
                  "--telemetry", f"udp:127.0.0.1:{gcs.address[1]}")
        seen = set()
        deadline = time.monotonic() + 120
        while p.poll() is None and time.monotonic() < deadline:
            seen |= {m.get_type() for m in gcs.recv(timeout=0.2)}
        _, stderr = p.communicate(timeout=60)
    assert p.returncode == 0, stderr
    assert {"HEARTBEAT", "ATTITUDE", "VFR_HUD", "LOCAL_POSITION_NED", "SYS_STATUS", "GLOBAL_POSITION_INT",
            "GPS_RAW_INT", "HOME_POSITION", "EXTENDED_SYS_STATE", "BATTERY_STATUS"} <= seen
