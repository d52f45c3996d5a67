"""The autopilot process against hostile well-formed input over real UDP:
strangers on the ground link (no key: the allow-list; with a key: signing),
spoofed SIL states, the two packets that used to crash it, parameter
bursts, stale temporary files, and its exit code when signalled during the
shutdown."""

from __future__ import annotations

import json
import math
import os
import signal
import time

import pytest

from kernel.dialect import mavlink as M
from kernel.telemetry import FlightMode
from sil.wire.link import Link
from sil.wire.signing import Signing, key_from_text

from .test_process import Rig, sample


@pytest.fixture
def rig(tmp_path):
    r = Rig(tmp_path)
    yield r
    r.close()


def _airborne(rig: Rig, t0: int = 0) -> int:
    """Feed states at 20 m, arm in the air (HOVER); the next free time_usec."""
    t = t0
    for _ in range(3):
        t += 10_000
        assert rig.state(sample(t, alt=20.0))
    assert rig.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    t += 10_000
    assert rig.state(sample(t, alt=20.0))
    return t + 10_000


def _ack(link: Link, command: int, timeout: float = 3.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        for m in link.recv(0.05):
            if m.get_type() == "COMMAND_ACK" and m.command == command:
                return m
    return None


def test_a_stranger_neither_commands_nor_writes_nor_uploads(tmp_path):
    rig = Rig(tmp_path)
    stranger = Link("stranger", system_id=42, component_id=190)
    try:
        t = _airborne(rig)
        to = rig.ap_gcs
        stranger.send(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0.0, 21196.0,
                                                     0, 0, 0, 0, 0), to=to)  # a forced disarm in flight
        assert _ack(stranger, M.MAV_CMD_COMPONENT_ARM_DISARM).result == M.MAV_RESULT_DENIED
        stranger.send(M.MAVLink_param_set_message(1, 1, b"Q_RLL_P", 1e-45, M.MAV_PARAM_TYPE_REAL32), to=to)
        stranger.send(M.MAVLink_set_mode_message(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                                 int(FlightMode.LAND)), to=to)
        stranger.send(M.MAVLink_mission_clear_all_message(1, 1, 0), to=to)
        got = {}
        end = time.monotonic() + 3.0
        while not {"PARAM_VALUE", "COMMAND_ACK", "MISSION_ACK"} <= got.keys() and time.monotonic() < end:
            for m in stranger.recv(0.05):
                got.setdefault(m.get_type(), m)
        assert got["PARAM_VALUE"].param_value == 2.5  # the unchanged value: the protocol's "not set"
        assert got["COMMAND_ACK"].result == M.MAV_RESULT_DENIED  # SET_MODE's
        assert got["MISSION_ACK"].type == M.MAV_MISSION_DENIED
        for _ in range(5):
            assert rig.state(sample(t, alt=20.0))
            t += 10_000
        # qpsil's own ground id (255) still flies it
        assert rig.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                           int(FlightMode.LAND)) == M.MAV_RESULT_ACCEPTED
        code, stats = rig.stop()
    finally:
        stranger.close()
        rig.close()
    assert code == 0
    assert stats["mode"] == "LAND"  # armed all along, until our own LAND
    assert stats["counters"]["gcs_refused"] == 4
    assert stats["guard"]["refused"] == {"COMMAND_LONG": 1, "PARAM_SET": 1, "SET_MODE": 1,
                                         "MISSION_CLEAR_ALL": 1}
    assert stats["params"]["sets_refused"] == 1 and stats["params"]["sets_accepted"] == 0
    assert not (tmp_path / "params.json").exists() or "Q_RLL_P" not in (tmp_path / "params.json").read_text()


def test_with_a_key_only_signed_frames_are_heard(tmp_path):
    keyfile = tmp_path / "key"
    keyfile.write_text("swordfish42\n")
    keyfile.chmod(0o600)
    rig = Rig(tmp_path, extra=("--signing-key", str(keyfile)))
    signed = Link("signed", system_id=42, component_id=190, signing=Signing(key_from_text("swordfish42")))
    try:
        t = 10_000
        assert rig.state(sample(t))
        # qpsil's unsigned ground station (id 255) is not heard at all now
        rig.gcs.send(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0,
                                                    0, 0), to=rig.ap_gcs)
        assert _ack(rig.gcs, M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) is None
        # a key holder is, whatever its system id; and what it gets back is signed
        signed.send(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0,
                                                   0, 0), to=rig.ap_gcs)
        ack = _ack(signed, M.MAV_CMD_COMPONENT_ARM_DISARM)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        assert signed.signing.stats.signed_ok >= 1  # what came back was signed with the key
        code, stats = rig.stop()
    finally:
        signed.close()
        rig.close()
    gcs = stats["links"]["gcs"]
    assert code == 0 and gcs["rx_unsigned"] >= 1 and stats["guard"]["signed"]
    assert signed.stats.rx_bad_signature == 0 and signed.stats.rx_msgs >= 1


def test_spoofed_states_and_heartbeats_are_not_taken(rig):
    spoofer = Link("spoofer", system_id=1, component_id=25)
    try:
        assert rig.state(sample(10_000))
        nan = M.MAVLink_hil_state_quaternion_message(20_000, [math.nan, 0, 0, 0], 0, 0, 0, 18587000, 1030856000,
                                                     20000, 0, 0, 0, 0, 0, 0, 0, -1000)
        spoofer.send(nan, M.MAVLink_heartbeat_message(0, 0, 0, 0, 4, 3), to=rig.ap_sil)
        assert not [m for m in spoofer.recv(0.5) if m.get_type() == "HIL_ACTUATOR_CONTROLS"]
        reply = rig.state(sample(20_000))  # the real next state is still taken, not "repeated"
        assert reply and reply[0].time_usec == 20_000
        code, stats = rig.stop()
    finally:
        spoofer.close()
    assert stats["counters"]["foreign_sil"] == 2 and stats["counters"]["bad_states"] == 0
    assert stats["mode"] != "FAILSAFE"


def test_the_two_crash_packets_are_refused(rig):
    assert rig.state(sample(10_000))
    for p1 in (math.nan, math.inf, -math.inf, 1e30):
        rig.gcs.send(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_DO_SET_MODE, 0, p1, 3, 0, 0, 0, 0, 0),
                     to=rig.ap_gcs)
        assert _ack(rig.gcs, M.MAV_CMD_DO_SET_MODE).result == M.MAV_RESULT_DENIED
    rig.flight.send(sample(2**62).encode(), to=rig.ap_sil)
    assert not rig.sil_replies(0.5)
    reply = rig.state(sample(20_000))  # later states are not locked out as stale
    assert reply and reply[0].time_usec == 20_000
    code, stats = rig.stop()
    assert code == 0 and stats["counters"]["bad_states"] == 1


def test_a_write_burst_is_applied_at_once_and_saved_in_a_few_writes(tmp_path):
    """500 PARAM_SETs at once while states flow: every state is answered,
    the last value is in force and on disk, written in far fewer saves."""
    rig = Rig(tmp_path)
    try:
        t = 10_000
        assert rig.state(sample(t))
        n = 500
        for i in range(n):
            rig.gcs.send(M.MAVLink_param_set_message(1, 1, b"Q_RLL_P", 1.0 + (i % 50) * 0.01,
                                                     M.MAV_PARAM_TYPE_REAL32), to=rig.ap_gcs)
            if i % 50 == 0:
                t += 10_000
                reply = rig.state(sample(t))
                assert reply and reply[-1].time_usec == t
        final = 1.0 + ((n - 1) % 50) * 0.01
        end = time.monotonic() + 30.0  # generous: the saver writes within a second on any sane disk
        on_disk = None
        while time.monotonic() < end:
            try:
                on_disk = json.loads((tmp_path / "params.json").read_text())["params"].get("Q_RLL_P")
            except (FileNotFoundError, json.JSONDecodeError):
                pass
            if on_disk is not None and abs(on_disk - final) < 1e-6:
                break
            time.sleep(0.05)
        code, stats = rig.stop()
    finally:
        rig.close()
    assert on_disk is not None and abs(on_disk - final) < 1e-6
    assert stats["params"]["sets_accepted"] == n
    saver = stats["param_saver"]
    assert saver["requests"] == n and 1 <= saver["saves"] <= n // 5 and saver["failures"] == 0


def test_stale_temp_files_of_killed_writers_are_removed(tmp_path):
    stale = tmp_path / "params.json.tmp999999999"
    stale.write_text("{half a file")
    live = tmp_path / f"params.json.tmp{os.getppid()}"  # a live process's: left alone
    live.write_text("{")
    rig = Rig(tmp_path)
    try:
        assert rig.state(sample(10_000))
        assert not stale.exists() and live.exists()
    finally:
        rig.close()


def test_sigterm_during_a_sil_lost_shutdown_keeps_exit_3(tmp_path):
    rig = Rig(tmp_path, params={"FS_SIL_TMO": 0.5})
    try:
        assert rig.state(sample(10_000))
        end = time.monotonic() + 30.0
        while rig.proc.poll() is None and time.monotonic() < end:
            if "SIL link lost" in (tmp_path / "ap.log").read_text():
                try:
                    rig.proc.send_signal(signal.SIGTERM)  # as the supervisor does, again and again
                except ProcessLookupError:
                    break
            time.sleep(0.001)
        code = rig.proc.wait(10)
    finally:
        rig.close()
    assert code == 3
    assert json.loads((tmp_path / "stats.json").read_text())["exit_code"] == 3


