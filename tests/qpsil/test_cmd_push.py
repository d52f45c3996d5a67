"""``qpsil push`` and ``qpsil params`` end to end: the real command line against a
parameter server with the autopilot's own table over loopback UDP."""

import pytest

from autopilot import config
from autopilot.param_service import ParamServer
from autopilot.params import ParamSpec, ParamStore
from kernel import gainsfile
from kernel.dialect import mavlink
from kernel.params import ParamType, float32, format_value
from qpsil.cli import main
from tuner import profiles

FAST = ["--timeout", "0.2", "--retries", "3", "--heartbeat-timeout", "3"]

GAINS = """\
format = "qpsil-gains"
version = 1

[provenance]
tool = "test"

[[gains]]
mode = "quad"
axis = "roll"
kp = 1.8
ki = 0.25
kd = 0.07

[[gains]]
mode = "fw"
axis = "pitch"
kp = {fw_kp}
ki = 0.4
kd = 0.0
"""


def quiet(_line):
    pass


@pytest.fixture
def server():
    with ParamServer(ParamStore(config.PARAMS, warn=quiet), heartbeat_hz=20.0) as srv:
        yield srv


def to(srv):
    return ["--to", f"udp:127.0.0.1:{srv.address[1]}"]


def gains_file(tmp_path, text=None, **fmt):
    path = tmp_path / "gains.toml"
    path.write_text(text if text is not None else GAINS.format(**{"fw_kp": 1.2, **fmt}))
    return str(path)


def writes(srv):
    return srv.service.stats.sets_accepted + srv.service.stats.sets_rejected


def test_push_applies_and_prints_old_to_new(server, tmp_path, capsys):
    rc = main(["push", gains_file(tmp_path), *to(server), *FAST])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert server.store["Q_RLL_P"] == float32(1.8) and server.store["F_PIT_P"] == float32(1.2)
    assert server.store["Q_RLL_I"] == float32(0.25) and server.store["F_PIT_I"] == float32(0.4)
    assert "->" in out and "quad/roll kp" in out and "applied" in out
    assert "MAV_AUTOPILOT_GENERIC" in out and "c-cast" in out


def test_dry_run_writes_nothing(server, tmp_path, capsys):
    before = server.store.values()
    assert main(["push", gains_file(tmp_path), *to(server), *FAST, "--dry-run"]) == 0
    assert "would set" in capsys.readouterr().out
    assert writes(server) == 0 and server.store.values() == before


def test_rejected_value_rolls_back_and_exits_non_zero(tmp_path, capsys):
    # a target stricter than qpsil's table (F_PIT_P max 4 here, 10 in the
    # autopilot's): the value passes our check, the target refuses it
    specs = [ParamSpec(s.name, s.type, s.default, s.min, 4.0, s.units, s.description) if s.name == "F_PIT_P"
             else s for s in config.PARAMS]
    with ParamServer(ParamStore(specs, warn=quiet), heartbeat_hz=20.0) as server:
        before = server.store.values()
        rc = main(["push", gains_file(tmp_path, fw_kp=5.0), *to(server), *FAST])
        out = capsys.readouterr().out
        assert rc == 1
        assert "failed, rolled back" in out and "above max 4" in out and "target unchanged" in out
        assert server.store.values() == before


def test_values_outside_the_autopilot_table_are_refused_before_connecting(server, tmp_path, capsys):
    rc = main(["push", gains_file(tmp_path, fw_kp=50.0), *to(server), *FAST])  # F_PIT_P max 10
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "F_PIT_P: 50 above max 10" in err and "\n" not in err
    assert writes(server) == 0 and server.service.stats.read_requests == 0


@pytest.mark.parametrize(
    "text, match",
    [
        (GAINS.format(fw_kp="nan"), "kp = nan: must be finite"),
        (GAINS.format(fw_kp=1.0).replace("kd = 0.07\n", ""), "missing kd"),
        (GAINS.format(fw_kp=1.0).replace("version = 1", "version = 7"), "format version 7 is not supported"),
        (GAINS.format(fw_kp=1.0).replace('axis = "pitch"', 'axis = "yaw"'), None),  # with --axes below
    ],
    ids=["nan", "missing-key", "wrong-version", "wrong-axis-set"],
)
def test_bad_gains_files_are_one_line_errors_and_write_nothing(server, tmp_path, capsys, text, match):
    before = server.store.values()
    rc = main(["push", gains_file(tmp_path, text), *to(server), *FAST, "--axes", "roll,pitch"])
    err = capsys.readouterr().err
    assert rc == 2
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("qpsil push: error: ")
    assert (match or "--axes roll,pitch: " + gains_file(tmp_path, text) + " has no pitch gains "
            "(it has quad/roll, fw/yaw)") in lines[0]
    assert writes(server) == 0 and server.store.values() == before


def test_unreachable_target_is_a_clear_one_line_timeout(tmp_path, capsys):
    import socket

    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    try:
        rc = main(["push", gains_file(tmp_path), "--to", f"udp:127.0.0.1:{port}", "--heartbeat-timeout", "0.3"])
    finally:
        probe.close()
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert err == (f"qpsil push: error: no autopilot HEARTBEAT from udp:127.0.0.1:{port} within 0.3 s "
                   "(is the autopilot running, and is this its MAVLink address?)")


def test_damper_mismatch_is_refused_before_writing(server, tmp_path, capsys):
    text = GAINS.format(fw_kp=1.2).replace("kd = 0.07\n", "kd = 0.07\ndamp = 0.3\n")
    rc = main(["push", gains_file(tmp_path, text), *to(server), *FAST])
    assert rc == 2
    have = format_value(server.store["Q_RLL_DAMP"])
    assert f"tuned with damp 0.3 but the target's Q_RLL_DAMP is {have}" in capsys.readouterr().err
    assert writes(server) == 0


def test_profile_refusal_needs_no_connection(tmp_path, capsys):
    text = GAINS.format(fw_kp=1.2).replace('mode = "fw"', 'mode = "transition"')
    text = text.replace("kd = 0.07\n", "kd = 0.07\ndamp = 0.1\n")
    rc = main(["push", gains_file(tmp_path, text), "--to", "udp:127.0.0.1:9", "--profile", "px4"])
    assert rc == 2 and "no transition-specific attitude loop" in capsys.readouterr().err


PX4_TABLE = (
    ParamSpec("MC_ROLL_P", ParamType.REAL32, 6.5, 0.0, 12.0),
    ParamSpec("MC_ROLLRATE_P", ParamType.REAL32, 0.15, 0.0, 0.6),
    ParamSpec("MC_ROLLRATE_I", ParamType.REAL32, 0.2, 0.0, 10.0),
    ParamSpec("MC_ROLLRATE_D", ParamType.REAL32, 0.003, 0.0, 0.01),
    ParamSpec("MC_ROLLRATE_FF", ParamType.REAL32, 0.0, 0.0, 5.0),
    ParamSpec("MC_ROLLRATE_K", ParamType.REAL32, 1.0, 0.01, 5.0),
    ParamSpec("MAV_SYS_ID", ParamType.INT32, 1, 1, 250),
)


def test_px4_profile_converts_and_pushes_byte_wise(tmp_path, capsys):
    text = GAINS.format(fw_kp=1.2).split("[[gains]]\nmode = \"fw\"")[0].replace("kd = 0.07\n", "kd = 0.07\ndamp = 0.12\n")
    text += "[params]\nMAV_SYS_ID = 7\n"
    path = gains_file(tmp_path, text)
    store = ParamStore(PX4_TABLE, warn=quiet)
    before = store.values()
    with ParamServer(store, autopilot=mavlink.MAV_AUTOPILOT_PX4, heartbeat_hz=20.0) as srv:
        rc = main(["push", path, *to(srv), *FAST, "--profile", "px4"])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "PX4" in out and "bytewise" in out
    # the target holds exactly the profile's conversion (the formula itself is
    # checked against the cascade's feedback in tests/tuner/test_profiles.py),
    # read with the target's own angle loop and rate scale
    context = {"MC_ROLL_P": before["MC_ROLL_P"], "MC_ROLLRATE_K": before["MC_ROLLRATE_K"]}
    expected = profiles.PX4.convert(gainsfile.load(path).gains, context).values
    assert sorted(expected) == ["MC_ROLLRATE_D", "MC_ROLLRATE_FF", "MC_ROLLRATE_I", "MC_ROLLRATE_P"]
    assert {name: store[name] for name in expected} == {name: float32(v) for name, v in expected.items()}
    assert all(store[name] != before[name] for name in expected)  # every one written
    assert store["MC_ROLL_P"] == 6.5 and store["MAV_SYS_ID"] == 7  # angle loop kept; raw param set


def test_params_list_get_set(server, capsys):
    assert main(["params", "list", "Q_RLL_*", *to(server), *FAST]) == 0
    out = capsys.readouterr().out
    assert "Q_RLL_P" in out and "Q_RLL_DAMP" in out and "Q_PIT_P" not in out
    assert f"of {len(config.PARAMS)} parameters" in out

    assert main(["params", "get", "Q_RLL_P", "F_ASPD", *to(server), *FAST]) == 0
    out = capsys.readouterr().out
    assert "Q_RLL_P" in out and "F_ASPD" in out

    assert main(["params", "set", "Q_RLL_P", "2.5", *to(server), *FAST]) == 0
    assert server.store["Q_RLL_P"] == 2.5
    capsys.readouterr()

    assert main(["params", "set", "Q_RLL_P", "nan", *to(server), *FAST]) == 2
    assert main(["params", "set", "Q_RLL_P", "-1", *to(server), *FAST]) == 1
    assert "below min 0" in capsys.readouterr().out and server.store["Q_RLL_P"] == 2.5

    assert main(["params", "get", "NO_SUCH", *to(server), "--timeout", "0.1", "--retries", "2"]) == 1
    assert "not on the target: NO_SUCH" in capsys.readouterr().err


# -- against the real autopilot process ----------------------------------------------
def _start_autopilot(tmp_path, params):
    import json
    import os
    import subprocess
    import sys
    import time

    port_file = tmp_path / f"ports-{time.monotonic_ns()}.json"
    proc = subprocess.Popen(
        [sys.executable, "-m", "autopilot", "--sim", "udp:127.0.0.1:9", "--gcs-bind", "udp:127.0.0.1:0",
         "--gcs-target", "udp:127.0.0.1:9", "--params", str(params), "--port-file", str(port_file)],
        stderr=subprocess.DEVNULL, env=dict(os.environ),
    )
    deadline = time.monotonic() + 20
    while not port_file.exists():
        assert proc.poll() is None and time.monotonic() < deadline, "autopilot did not start"
        time.sleep(0.05)
    return proc, json.loads(port_file.read_text())["gcs"]


@pytest.mark.sil
def test_push_to_the_autopilot_process_persists_across_restarts(tmp_path, capsys):
    params = tmp_path / "params.json"
    gains = gains_file(tmp_path)
    proc, gcs = _start_autopilot(tmp_path, params)
    try:
        assert main(["push", gains, "--to", gcs, *FAST]) == 0
        assert main(["params", "set", "F_PIT_P", "50", "--to", gcs, *FAST]) == 1  # rejected: unchanged
    finally:
        proc.terminate()
        proc.wait(timeout=10)
    capsys.readouterr()
    proc, gcs = _start_autopilot(tmp_path, params)
    try:
        assert main(["params", "get", "Q_RLL_P", "F_PIT_P", "F_PIT_I", "--to", gcs, *FAST]) == 0
    finally:
        proc.terminate()
        proc.wait(timeout=10)
    rows = {line.split("│")[2].strip(): line.split("│")[3].strip()
            for line in capsys.readouterr().out.splitlines() if line.count("│") == 5}
    assert rows == {"Q_RLL_P": "1.8", "F_PIT_P": "1.2", "F_PIT_I": "0.4"}
    stored = ParamStore(config.PARAMS, params, warn=quiet)
    assert not stored.load().warnings and stored["Q_RLL_P"] == float32(1.8)
