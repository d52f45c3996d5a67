"""The logger process (``python -m sil.logger``) fed over real loopback UDP
by real Links with taps, stopped by signals, read back from real MCAP."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest

from sil.log.format import meta_path
from sil.log.reader import LogReader
from sil.log.recover import recover
from sil.wire.link import parse_endpoint
from tests.sil.fake_session import GROUND, FakeSession, TapRig, canonical, expected_records
from tests.sil.fake_session import play as play_through

REPO = Path(__file__).resolve().parents[2]


def start_logger(tmp_path: Path, *extra: str) -> tuple[subprocess.Popen, dict[str, str]]:
    port_file = tmp_path / "ports.json"
    proc = subprocess.Popen(
        [sys.executable, "-m", "sil.logger", "--out", str(tmp_path / "session.mcap"),
         "--port-file", str(port_file), "--stats", str(tmp_path / "stats.json"), *extra],
        cwd=REPO, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 20
    while not port_file.exists():
        if proc.poll() is not None:
            pytest.fail(f"logger exited {proc.returncode}: {proc.stderr.read()}")
        if time.monotonic() > deadline:
            proc.kill()
            pytest.fail("logger wrote no port file")
        time.sleep(0.02)
    return proc, json.loads(port_file.read_text())


def stop(proc: subprocess.Popen, sig=signal.SIGTERM) -> tuple[int, str]:
    proc.send_signal(sig)
    try:
        _, err = proc.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        proc.kill()
        pytest.fail("logger did not stop on a signal")
    return proc.returncode, err


def play(ports: dict[str, str], session: FakeSession, between=None) -> list:
    rig = TapRig(parse_endpoint(ports["tap_sil"]), parse_endpoint(ports["tap_gcs"]))
    try:
        return play_through(rig, session, between)
    finally:
        rig.close()


@pytest.mark.sil
def test_session_recorded_completely(tmp_path):
    meta_file = tmp_path / "metadata.json"  # appears only after the logger started
    proc, ports = start_logger(tmp_path, "--metadata", str(meta_file))
    assert set(ports) == {"tap_sil", "tap_gcs", "tap_json"}
    assert all(v.startswith("udp:127.0.0.1:") for v in ports.values())

    def write_meta(k):
        if k == 700:
            tmp = meta_file.with_suffix(".tmp")
            tmp.write_text(json.dumps({"scenario": "[[steps]]\narm = true\n", "seed": "42",
                                       "params": json.dumps({"Q_ROLL_KP": 0.8})}))
            os.replace(tmp, meta_file)

    sent = play(ports, FakeSession(), between=write_meta)
    time.sleep(0.3)
    rc, err = stop(proc)
    assert rc == 0, err
    assert "SIGTERM" in err

    stats = json.loads((tmp_path / "stats.json").read_text())
    n = sum(len(d.msgs) for d in sent)
    assert stats["exit_reason"] == "SIGTERM"
    assert stats["messages"] == n and stats["seq_lost"] == 0
    for link in ("sil", "gcs"):
        s = stats["links"][link]
        assert s["rx_bad"] == 0 and s["rx_unknown"] == 0 and s["socket_drops"] in (0, None)
        assert s["rx_datagrams"] == sum(1 for d in sent if d.link == link)
    assert stats["sequence"]["sil 1/25"] == {"received": 3000, "lost": 0, "repeated": 0,
                                             "reordered": 0, "numbered": True}

    r = LogReader(tmp_path / "session.mcap")
    got = list(r.messages())
    assert Counter(canonical(g.data) for g in got) == Counter(expected_records(sent))
    assert r.topics()["mavlink/HIL_STATE_QUATERNION"] == 1500
    wall = [g.publish_time_ns for g in got]
    assert min(wall) > 1.6e18 and max(wall) - min(wall) < 600e9  # wall clock ns
    for g in got:
        if g.data["_sysid"] == 1 and "time_usec" in g.data:
            assert g.log_time_ns == g.data["time_usec"] * 1000
        if g.data["mavpackettype"] == "SYSTEM_TIME":  # the ground station's clock is not ours
            assert g.log_time_ns < 10e9
    meta = r.metadata()
    session = meta["session"]
    assert session["seed"] == "42" and session["scenario"].startswith("[[steps]]")
    assert json.loads(session["params"]) == {"Q_ROLL_KP": 0.8}
    for key in ("qpsil_version", "jsbsim_version", "pymavlink_version", "mcap_version"):
        assert session[key] and session[key] != "unknown", key
    assert meta["logger"]["messages"] == str(n)
    assert json.loads(meta_path(tmp_path / "session.mcap").read_text())["seed"] == "42"


@pytest.mark.sil
def test_sigint_finishes_the_file_too(tmp_path):
    proc, ports = start_logger(tmp_path, "--compression", "lz4")
    sent = play(ports, FakeSession(steps=100))
    time.sleep(0.2)
    rc, err = stop(proc, signal.SIGINT)
    assert rc == 0, err
    assert LogReader(tmp_path / "session.mcap").message_count == sum(len(d.msgs) for d in sent)
    assert json.loads((tmp_path / "stats.json").read_text())["exit_reason"] == "SIGINT"


@pytest.mark.sil
def test_loss_and_malformed_datagrams_are_counted(tmp_path):
    proc, ports = start_logger(tmp_path)
    sent = play(ports, FakeSession(steps=300, skip_seq={100: 3, 200: 1}))
    junk = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    good = next(d for d in reversed(sent) if len(d.msgs) == 1).data
    for data in (b"\x00garbage", good[:-1] + bytes([good[-1] ^ 0xFF]), good[:9]):
        junk.sendto(data, parse_endpoint(ports["tap_gcs"]))
    junk.close()
    time.sleep(0.3)
    rc, err = stop(proc)
    assert rc == 0, err
    stats = json.loads((tmp_path / "stats.json").read_text())
    assert stats["seq_lost"] == 4
    assert stats["sequence"]["sil 1/25"]["lost"] == 4
    assert stats["links"]["gcs"]["rx_bad"] == 3 and stats["links"]["gcs"]["last_error"]
    # The damaged datagrams cost only themselves.
    assert LogReader(tmp_path / "session.mcap").message_count == sum(len(d.msgs) for d in sent)


@pytest.mark.sil
def test_sigkill_then_recover_keeps_all_but_the_last_second(tmp_path):
    meta = tmp_path / "metadata.json"
    meta.write_text(json.dumps({"scenario_name": "killed", "seed": "1"}))
    proc, ports = start_logger(tmp_path, "--metadata", str(meta))
    session = FakeSession(steps=2500)
    sent_at: list[float] = []

    def pace(k):  # about 500 steps/s of wall time: a real-time-like session
        sent_at.append(time.monotonic())
        if k % 25 == 24:
            time.sleep(0.05)

    sent = play(ports, session, between=pace)
    killed_at = time.monotonic()
    proc.kill()
    proc.wait(10)
    path = tmp_path / "session.mcap"
    from sil.log.errors import LogError

    with pytest.raises(LogError, match="qpsil log recover"):
        LogReader(path)
    result = recover(path)
    r = LogReader(result)
    got = Counter(canonical(g.data) for g in r.messages())
    by_step: dict[int, list] = {}
    for d in sent:
        by_step.setdefault(d.time_ns // 4_000_000, []).append(d)
    old_enough = [k for k, t in enumerate(sent_at) if t < killed_at - 1.0]
    assert old_enough, "the session was too short to test recovery"
    must = Counter(expected_records([d for k in old_enough for d in by_step[k]]))
    assert not must - got, f"lost {sum((must - got).values())} messages older than 1 s"
    assert not got - Counter(expected_records(sent))  # nothing invented
    assert r.metadata()["session"]["scenario_name"] == "killed"
    assert result.messages >= sum(must.values())


def test_bad_arguments_fail_with_one_line(tmp_path):
    busy = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    busy.bind(("127.0.0.1", 0))
    port = busy.getsockname()[1]
    try:
        res = subprocess.run(
            [sys.executable, "-m", "sil.logger", "--out", str(tmp_path / "s.mcap"),
             "--bind-sil", f"udp:127.0.0.1:{port}", "--stats", str(tmp_path / "stats.json")],
            cwd=REPO, capture_output=True, text=True, timeout=60)
    finally:
        busy.close()
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "cannot bind" in lines[0] and str(port) in lines[0]
    assert json.loads((tmp_path / "stats.json").read_text())["exit_reason"].startswith("error")
    res = subprocess.run([sys.executable, "-m", "sil.logger", "--out", str(tmp_path / "s.mcap"),
                          "--chunk-size", "10"], cwd=REPO, capture_output=True, text=True,
                         timeout=60)
    assert res.returncode == 2 and "--chunk-size" in res.stderr


def test_unreadable_metadata_is_reported_not_fatal(tmp_path):
    from sil.logger import Logger, LoggerConfig

    meta = tmp_path / "metadata.json"
    meta.write_text('{"seed": "1"}')
    logger = Logger(LoggerConfig(out=tmp_path / "session.mcap", metadata=meta))
    logger._poll_metadata()
    meta.write_text("{not json")
    logger.stop("test")
    logger.finish()
    session = LogReader(tmp_path / "session.mcap").metadata()["session"]
    assert session["seed"] == "1"  # the last good content
    assert "unreadable metadata" in session["metadata_error"]


@pytest.mark.sil
def test_reproducible_logs_do_not_keep_the_wall_clocks_interleaving_before_the_first_state(tmp_path):
    """Before the vehicle's first state a lockstep session stands at t = 0 and
    ground stations talk to the paused autopilot on the wall clock: the same
    conversation interleaved two ways gives one file, each sender's messages
    in its own order, the senders one after another."""
    files = []
    for k in range(2):
        out = tmp_path / f"r{k}"
        out.mkdir()
        proc, ports = start_logger(out, "--reproducible")
        session = FakeSession(steps=300)
        rig = TapRig(parse_endpoint(ports["tap_sil"]), parse_endpoint(ports["tap_gcs"]))
        try:
            first = session.step(0)
            # the ground's requests and the autopilot's (untimed) answers; then the state
            talk = first[:6]
            assert [d.msgs[0].get_type() for d in talk] == ["COMMAND_LONG", "SYSTEM_TIME", "COMMAND_ACK"] + [
                "PARAM_VALUE"] * 3
            if k:  # another way round
                talk = [d for d in talk if d.sender != GROUND] + [d for d in talk if d.sender == GROUND]
            for d in talk + first[6:]:
                rig.send(d)
            for step in range(1, session.steps):
                for d in session.step(step):
                    rig.send(d)
        finally:
            rig.close()
        time.sleep(0.3)
        rc, err = stop(proc)
        assert rc == 0, err
        files.append(out / "session.mcap")
    assert files[0].read_bytes() == files[1].read_bytes()
    got = list(LogReader(files[0]).messages())
    head = [(g.data["_sysid"], g.data["_compid"], g.topic) for g in got[:6]]
    assert head == [(1, 1, "mavlink/COMMAND_ACK")] + [(1, 1, "mavlink/PARAM_VALUE")] * 3 + [
        (255, 190, "mavlink/COMMAND_LONG"), (255, 190, "mavlink/SYSTEM_TIME")]
    assert got[6].topic == "mavlink/HIL_SENSOR" and all(g.log_time_ns == 0 for g in got[:7])


def test_what_is_held_before_the_first_state_is_bounded(tmp_path):
    """Past --pre-state-max bytes the logger stops holding the pre-state group
    for its order and writes it as it came: nothing is lost either way."""
    proc, ports = start_logger(tmp_path, "--reproducible", "--pre-state-max", "300")
    session = FakeSession(steps=50)
    sent = play(ports, session)
    time.sleep(0.3)
    rc, err = stop(proc)
    assert rc == 0, err
    got = list(LogReader(tmp_path / "session.mcap").messages())
    assert Counter(canonical(g.data) for g in got) == Counter(expected_records(sent))
    # past the bound the rest of step 0's conversation came in arrival order: the ground's two first
    assert [g.topic for g in got[:2]] == ["mavlink/COMMAND_LONG", "mavlink/SYSTEM_TIME"]
    _, err = subprocess.Popen([sys.executable, "-m", "sil.logger", "--out", str(tmp_path / "x.mcap"),
                               "--pre-state-max", "-1"], cwd=REPO, stderr=subprocess.PIPE, text=True).communicate(timeout=30)
    assert "--pre-state-max" in err


def test_reproducible_logs_are_the_same_bytes(tmp_path):
    """--reproducible (what a lockstep session asks for): one session played
    twice, at whatever pace the machine gives, into two directories gives one
    file byte for byte; publish_time is the log time; the wall-clock facts
    stay beside the log."""
    files = []
    for k in range(2):
        out = tmp_path / f"r{k}"
        out.mkdir()
        proc, ports = start_logger(out, "--reproducible", "--flush-interval", "0.2")
        # the second one stalls halfway: a wall-clock flush falls elsewhere
        play(ports, FakeSession(), between=(lambda i, k=k: time.sleep(0.5) if k and i == 700 else None))
        time.sleep(0.3)
        rc, err = stop(proc)
        assert rc == 0, err
        files.append(out / "session.mcap")
    assert files[0].read_bytes() == files[1].read_bytes()
    r = LogReader(files[0])
    got = list(r.messages())
    assert got and all(g.publish_time_ns == r.epoch_ns + g.log_time_ns for g in got)
    from mcap.reader import make_reader

    with open(files[0], "rb") as f:
        assert len(make_reader(f).get_summary().chunk_indexes) > 1
    meta = r.metadata()
    assert "log" not in meta["session"] and "logger_started_unix_s" not in meta["session"]
    assert "wall_time_s" not in meta["logger"] and "address" not in meta["logger"]["links"]
    beside = json.loads(meta_path(files[1]).read_text())
    assert beside["log"] == str(files[1]) and float(beside["logger_started_unix_s"]) > 1.6e9
