"""The same frames over real UDP to running processes: ``python -m autopilot``
and ``python -m sil.flight`` take hypothesis-built frames of every message
they handle, on every port, from their peer's address and a stranger's,
and neither exits; afterwards each still answers its peer."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from kernel.dialect import mavlink as M
from sil.wire.link import Link, parse_endpoint
from sil.wire.messages import StateSample

from .mavgen import by_id, frame, messages, senders
from .test_autopilot_handlers import GCS_TYPES, SIL_TYPES
from .test_flight_handlers import TYPES as FLIGHT_TYPES

REPO = Path(__file__).resolve().parents[2]
FUZZ = settings(max_examples=60, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow])


def _start(args: list[str], tmp: Path, name: str) -> tuple[subprocess.Popen, dict]:
    ports = tmp / f"{name}.ports.json"
    log = open(tmp / f"{name}.log", "w")
    proc = subprocess.Popen([sys.executable, "-m", *args, "--port-file", str(ports)],
                            stdout=subprocess.DEVNULL, stderr=log, cwd=REPO)
    end = time.monotonic() + 60
    while not ports.exists():
        assert proc.poll() is None, f"{name} exited at start: {(tmp / f'{name}.log').read_text()}"
        assert time.monotonic() < end, f"{name} did not start"
        time.sleep(0.02)
    return proc, json.loads(ports.read_text())


def _stop(proc: subprocess.Popen) -> int:
    proc.terminate()
    try:
        return proc.wait(10)
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.wait()


def _state(t_us: int) -> StateSample:
    return StateSample(t_us, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.8587, 103.0856, 20.0, 0.0, 0.0, 0.0,
                       0.0, 0.0, 0.0, 0.0, -9.80665)


@pytest.fixture(scope="module")
def autopilot(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("fuzz-udp-ap")
    flight = Link("flight", system_id=1, component_id=25)
    gcs = Link("gcs", system_id=255, component_id=190)
    stranger = Link("stranger", system_id=42, component_id=190)
    # the flight here sends one state: keep the SIL-loss failsafe (exit 3) out
    # of the fuzz however slowly a loaded machine runs it
    (tmp / "params.json").write_text(json.dumps({"format": "qpsil-params", "version": 1,
                                                 "params": {"FS_SIL_TMO": 120.0}}))
    proc, ports = _start(["autopilot", "--sim", f"udp:127.0.0.1:{flight.address[1]}", "--gcs-bind",
                          "udp:127.0.0.1:0", "--gcs-target", f"udp:127.0.0.1:{gcs.address[1]}",
                          "--params", str(tmp / "params.json"), "--stats", str(tmp / "ap.stats.json")],
                         tmp, "autopilot")
    ap_sil, ap_gcs = parse_endpoint(ports["sil"]), parse_endpoint(ports["gcs"])
    flight.send(_state(10_000).encode(), to=ap_sil)
    gcs.send(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0),
             to=ap_gcs)
    try:
        yield proc, flight, gcs, stranger, ap_sil, ap_gcs, tmp
    finally:
        code = _stop(proc)
        for link in (flight, gcs, stranger):
            link.close()
        assert code == 0, (tmp / "autopilot.log").read_text()[-2000:]


ap_sends = st.lists(st.tuples(st.sampled_from(["gcs", "sil", "stranger-gcs", "stranger-sil"]),
                              st.one_of(*[messages(c) for c in GCS_TYPES + SIL_TYPES]), senders()),
                    min_size=1, max_size=20)


@pytest.mark.sil
@FUZZ
@given(script=ap_sends)
def test_autopilot_process_survives_any_frame(autopilot, script):
    proc, flight, gcs, stranger, ap_sil, ap_gcs, _ = autopilot
    for port, msg, src in script:
        data = frame(msg, src)
        if port == "gcs":
            gcs.send_raw(data, ap_gcs)
        elif port == "sil":
            flight.send_raw(data, ap_sil)
        else:
            stranger.send_raw(data, ap_gcs if port == "stranger-gcs" else ap_sil)
    for link in (flight, gcs, stranger):
        link.recv(0.0)
    assert proc.poll() is None


@pytest.mark.sil
def test_autopilot_still_answers_after_the_fuzz(autopilot):
    proc, flight, gcs, _, ap_sil, ap_gcs, _ = autopilot
    time.sleep(0.2)
    while gcs.recv(0.0) or flight.recv(0.0):
        pass
    gcs.send(M.MAVLink_param_request_read_message(1, 1, b"Q_RLL_P", -1), to=ap_gcs)
    end = time.monotonic() + 5.0
    got = None
    while got is None and time.monotonic() < end:
        for m in gcs.recv(0.1):
            if m.get_type() == "PARAM_VALUE" and m.param_id == "Q_RLL_P":
                got = m
    assert got is not None and proc.poll() is None


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("fuzz-udp-flight")
    pilot = Link("pilot", system_id=1, component_id=1)
    ctl = Link("control", system_id=255, component_id=190)
    stranger = Link("stranger", system_id=42, component_id=190)
    proc, ports = _start(["sil.flight", "--paused", "--autopilot", f"udp:127.0.0.1:{pilot.address[1]}",
                          "--control", f"udp:127.0.0.1:{ctl.address[1]}", "--stats",
                          str(tmp / "flight.stats.json")], tmp, "flight")
    try:
        yield proc, pilot, ctl, stranger, parse_endpoint(ports["sil"]), tmp
    finally:
        code = _stop(proc)
        for link in (pilot, ctl, stranger):
            link.close()
        assert code == 0, (tmp / "flight.log").read_text()[-2000:]


fl_sends = st.lists(st.tuples(st.sampled_from(["pilot", "control", "stranger"]),
                              st.one_of(*[messages(c) for c in FLIGHT_TYPES]), senders()),
                    min_size=1, max_size=20)


@pytest.mark.sil
@FUZZ
@given(script=fl_sends)
def test_flight_process_survives_any_frame(flight, script):
    proc, pilot, ctl, stranger, addr, _ = flight
    links = {"pilot": pilot, "control": ctl, "stranger": stranger}
    for who, msg, src in script:
        if who == "control" and msg.get_type() == "COMMAND_LONG" and msg.command == M.MAV_CMD_DO_PAUSE_CONTINUE:
            continue  # the supervisor's own release would start the flight: not what is fuzzed
        links[who].send_raw(frame(msg, src), addr)
    for link in links.values():
        link.recv(0.0)
    assert proc.poll() is None


@pytest.mark.sil
def test_flight_still_paused_and_answering_after_the_fuzz(flight, tmp_path):
    proc, pilot, ctl, stranger, addr, tmp = flight
    time.sleep(0.2)
    while ctl.recv(0.0):
        pass
    ctl.send(M.MAVLink_ping_message(77, 5, 0, 0), to=addr)
    end = time.monotonic() + 5.0
    got = None
    while got is None and time.monotonic() < end:
        for m in ctl.recv(0.1):
            if m.get_type() == "PING" and m.time_usec == 77:
                got = m
    assert got is not None and proc.poll() is None
    assert not [m for m in pilot.recv(0.2) if m.get_type() == "HIL_STATE_QUATERNION"]  # still paused


def test_message_types_cover_what_the_processes_decode():
    """The fuzzed types are every type the handlers act on: the flight's
    accept list, and every type the autopilot's dispatch names."""
    from autopilot import process
    from sil import flight as flight_mod

    assert {c.id for c in FLIGHT_TYPES} == set(flight_mod._ACCEPT_IDS)
    assert {c.id for c in SIL_TYPES} == set(process._SIL_IDS)
    names = {c.msgname for c in GCS_TYPES}
    assert process._MISSION_KINDS <= names
    assert {"HEARTBEAT", "COMMAND_LONG", "COMMAND_INT", "SET_MODE", "PARAM_SET", "PARAM_REQUEST_READ",
            "PARAM_REQUEST_LIST"} <= names
    assert len(by_id(*[c.id for c in GCS_TYPES])) == len(GCS_TYPES)
