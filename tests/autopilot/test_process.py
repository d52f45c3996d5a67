"""The autopilot process over real loopback UDP, with a scripted flight
(a Link that sends real HIL_STATE_QUATERNION messages): the SIL-link
contract, commands and their COMMAND_ACKs, the parameter service's
rejected writes, the ground-link failsafe, exit codes."""

from __future__ import annotations

import json
import math
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from autopilot.config import PARAMS, CheckedParamStore
from autopilot.process import EXIT_SIL_LOST
from autopilot.processconfig import parse_args
from kernel.dialect import mavlink as M
from kernel.errors import ConfigError
from kernel.telemetry import FlightMode
from sil.wire.ids import GCS_PORT
from sil.wire.link import Link, parse_endpoint
from sil.wire.messages import HIL_STATE, StateSample

from .silrig import Expecting, TextJoiner

REPO = Path(__file__).resolve().parents[2]
P_INDEX = {s.name: i for i, s in enumerate(PARAMS)}


def sample(t_us: int, alt: float = 0.15, **kw) -> StateSample:
    v = dict(qw=1.0, qx=0.0, qy=0.0, qz=0.0, p=0.0, q=0.0, r=0.0, lat_deg=1.8587, lon_deg=103.0856,
             alt_msl_m=alt, vn=0.0, ve=0.0, vd=0.0, ias_mps=0.0, airspeed_mps=0.0, ax=0.0, ay=0.0, az=-9.80665)
    v.update(kw)
    return StateSample(t_us, **v)


class Rig(Expecting):
    """The autopilot process plus a scripted flight and a ground station."""

    def __init__(self, tmp: Path, params: dict | None = None, extra: tuple[str, ...] = ()) -> None:
        self.dir = tmp
        self.flight = Link("flight", system_id=1, component_id=25)
        self.gcs = Link("gcs", system_id=255, component_id=190)
        self.params_path = tmp / "params.json"
        if params:
            self.params_path.write_text(json.dumps({"format": "qpsil-params", "version": 1, "params": params}))
        self.log = open(tmp / "ap.log", "w")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "autopilot", "--sim", f"udp:127.0.0.1:{self.flight.address[1]}",
             "--gcs-bind", "udp:127.0.0.1:0", "--gcs-target", f"udp:127.0.0.1:{self.gcs.address[1]}",
             "--params", str(self.params_path), "--port-file", str(tmp / "ports.json"),
             "--stats", str(tmp / "stats.json"), *extra],
            stderr=self.log, stdout=subprocess.DEVNULL, cwd=REPO)
        end = time.monotonic() + 20
        while not (tmp / "ports.json").exists():
            assert time.monotonic() < end and self.proc.poll() is None, "autopilot did not start"
            time.sleep(0.02)
        ports = json.loads((tmp / "ports.json").read_text())
        self.ap_gcs = parse_endpoint(ports["gcs"])
        self.ap_sil = parse_endpoint(ports["sil"])
        self.seen: list = []
        self.pending: list = []
        self.joiner = TextJoiner()

    def state(self, s: StateSample) -> list:
        """Send one state; the autopilot's SIL replies (HIL_ACTUATOR_CONTROLS)."""
        self.flight.send(s.encode(), to=self.ap_sil)
        return self.sil_replies()

    def sil_replies(self, timeout: float = 2.0) -> list:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            got = [m for m in self.flight.recv(0.05) if m.get_type() == "HIL_ACTUATOR_CONTROLS"]
            if got:
                return got
        return []

    def gcs_msgs(self, timeout: float = 0.2) -> list:
        out = []
        for m in self.gcs.recv(timeout):
            if m.get_type() == "STATUSTEXT":
                text = self.joiner.feed(m)
                if text is None:
                    continue
                m.text = text
            out.append(m)
        self.seen += out
        return out

    def _fetch(self, timeout: float) -> list:
        return self.gcs_msgs(timeout)

    def command(self, cmd: int, *p: float, confirmation: int = 0):
        params = [float(x) for x in p] + [0.0] * (7 - len(p))
        self.gcs.send(M.MAVLink_command_long_message(1, 1, cmd, confirmation, *params), to=self.ap_gcs)
        ack = self.expect(lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd)
        assert ack is not None, f"no COMMAND_ACK for {cmd}"
        return ack.result

    def texts(self) -> list[str]:
        return [m.text for m in self.seen if m.get_type() == "STATUSTEXT"]

    def stop(self) -> tuple[int, dict]:
        if self.proc.poll() is None:
            self.proc.terminate()
        code = self.proc.wait(10)
        return code, json.loads((self.dir / "stats.json").read_text())

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        self.flight.close()
        self.gcs.close()
        self.log.close()


@pytest.fixture
def rig(tmp_path):
    r = Rig(tmp_path)
    yield r
    r.close()


@pytest.fixture(scope="module")
def shared_rig(tmp_path_factory):
    """One process for the read-only checks (every case leaves it unchanged)."""
    r = Rig(tmp_path_factory.mktemp("shared"))
    yield r
    r.close()


def test_each_state_is_answered_and_a_repeat_gets_the_cached_reply(rig):
    (r0,) = rig.state(sample(0))
    assert r0.time_usec == 0 and r0.flags & M.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP
    assert not r0.mode & M.MAV_MODE_FLAG_SAFETY_ARMED and list(r0.controls[:8]) == [0.0] * 8
    (r1,) = rig.state(sample(10_000))
    assert r1.time_usec == 10_000
    (again,) = rig.state(sample(10_000))
    assert again.get_msgbuf() == r1.get_msgbuf()  # the same bytes: the controller did not run again
    assert rig.state(sample(5_000)) == []  # an older state is not answered
    code, stats = rig.stop()
    assert code == 0 and stats["exit_reason"] == "signal SIGTERM"
    c = stats["counters"]
    assert c["steps"] == 2 and c["repeated_states"] == 1 and c["stale_states"] == 1


def test_command_acks(rig):
    assert rig.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_FAILED  # no state yet
    rig.state(sample(0))
    assert rig.command(M.MAV_CMD_NAV_VTOL_TAKEOFF, 0, 0, 0, 0, 0, 0, 10) == M.MAV_RESULT_DENIED  # disarmed
    assert rig.command(M.MAV_CMD_DO_REPOSITION) == M.MAV_RESULT_UNSUPPORTED
    assert rig.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    (r,) = rig.state(sample(10_000))
    assert r.mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert r.controls[0] == pytest.approx(0.1)  # Q_SPIN_ARM idle
    assert rig.command(M.MAV_CMD_USER_1, 0, 1, 0, 0.2, 6) == M.MAV_RESULT_DENIED  # a test on the ground
    assert any("on the ground" in t for t in rig.texts())
    assert rig.command(M.MAV_CMD_DO_VTOL_TRANSITION, 4) == M.MAV_RESULT_DENIED
    assert rig.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                       FlightMode.FAILSAFE) == M.MAV_RESULT_DENIED
    assert rig.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == M.MAV_RESULT_ACCEPTED
    rig.state(sample(20_000))  # lockstep: the heartbeat is on simulated time (a mode change sends one)
    hb = rig.expect(lambda m: m.get_type() == "HEARTBEAT" and m.custom_mode == FlightMode.DISARMED)
    assert hb is not None and hb.type == 22 and hb.autopilot == M.MAV_AUTOPILOT_GENERIC


def test_a_retransmitted_command_is_acknowledged_not_repeated(rig):
    rig.state(sample(0))
    assert rig.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert rig.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, confirmation=1) == M.MAV_RESULT_ACCEPTED
    _, stats = rig.stop()
    assert stats["counters"]["command_retries"] == 1 and stats["counters"]["commands"] == 1


def test_autopilot_version_announces_c_cast_and_mission_int(rig):
    assert rig.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == M.MAV_RESULT_ACCEPTED
    v = rig.expect(lambda m: m.get_type() == "AUTOPILOT_VERSION")
    assert v.capabilities & M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    assert v.capabilities & M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    assert not v.capabilities & M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    assert rig.command(M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1) == M.MAV_RESULT_ACCEPTED
    assert rig.expect(lambda m: m.get_type() == "AUTOPILOT_VERSION") is not None


def test_a_non_finite_state_is_a_failsafe_with_motors_off(rig):
    rig.state(sample(0, alt=20.0))
    assert rig.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    (r,) = rig.state(sample(10_000, alt=20.0))
    assert r.mode & M.MAV_MODE_FLAG_SAFETY_ARMED and r.controls[0] > 0.5  # hovering
    bad = HIL_STATE(20_000, (1.0, 0.0, 0.0, 0.0), math.nan, 0.0, 0.0, 18587000, 1030856000, 20000,
                    0, 0, 0, 0, 0, 0, 0, -1000)
    rig.flight.send(bad, to=rig.ap_sil)
    (r,) = rig.sil_replies()
    assert r.time_usec == 20_000 and not r.mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert list(r.controls[:8]) == [0.0] * 8
    crit = rig.expect(lambda m: m.get_type() == "STATUSTEXT" and m.severity == M.MAV_SEVERITY_CRITICAL)
    assert crit is not None and "FAILSAFE" in crit.text
    assert rig.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_DENIED
    _, stats = rig.stop()
    assert stats["mode"] == "FAILSAFE" and stats["counters"]["bad_states"] == 1


def test_a_nan_attitude_at_the_first_state_holds_the_failsafe_without_crashing(rig):
    # A NaN quaternion makes roll, pitch and yaw NaN: the first step is due for
    # ATTITUDE and VFR_HUD (whose heading is an integer), which once crashed the process.
    nan_q = (math.nan, math.nan, math.nan, math.nan)
    bad = HIL_STATE(0, nan_q, 0.0, 0.0, 0.0, 18587000, 1030856000, 20000, 0, 0, 0, 0, 0, 0, 0, -1000)
    rig.flight.send(bad, to=rig.ap_sil)
    (r,) = rig.sil_replies()
    assert r.time_usec == 0 and list(r.controls[:8]) == [0.0] * 8
    rig.flight.send(HIL_STATE(10_000, nan_q, 0.0, 0.0, 0.0, 18587000, 1030856000, 20000,
                              0, 0, 0, 0, 0, 0, 0, -1000), to=rig.ap_sil)
    (r,) = rig.sil_replies()
    assert r.time_usec == 10_000 and rig.proc.poll() is None  # still answering
    status = rig.expect(lambda m: m.get_type() == "SYS_STATUS")
    # every navigation sensor unhealthy (the battery monitor and the absent fence do not read the state)
    not_nav = M.MAV_SYS_STATUS_SENSOR_BATTERY | M.MAV_SYS_STATUS_GEOFENCE
    assert status is not None and status.onboard_control_sensors_health & ~not_nav == 0
    hb = rig.expect(lambda m: m.get_type() == "HEARTBEAT" and m.custom_mode == FlightMode.FAILSAFE)
    assert hb is not None and hb.system_status == M.MAV_STATE_CRITICAL
    assert not [m for m in rig.seen if m.get_type() in ("ATTITUDE", "VFR_HUD", "LOCAL_POSITION_NED")]
    (r,) = rig.state(sample(20_000))  # a valid state again: still FAILSAFE, telemetry resumes
    assert not r.mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    att = rig.expect(lambda m: m.get_type() == "ATTITUDE")
    assert att is not None and math.isfinite(att.yaw)
    assert rig.expect(lambda m: m.get_type() == "VFR_HUD") is not None
    code, stats = rig.stop()
    assert code == 0 and stats["mode"] == "FAILSAFE" and stats["counters"]["bad_states"] == 2


def test_one_heartbeat_schedule_while_states_flow_faster_than_real_time(rig):
    assert rig.expect(lambda m: m.get_type() == "HEARTBEAT") is not None  # before states: the wall schedule
    t0 = time.monotonic()
    for k in range(50):  # 5 simulated seconds in about 1.5 wall seconds
        rig.state(sample(k * 100_000))
        time.sleep(0.02)
    rig.gcs_msgs(0.3)
    assert time.monotonic() - t0 > 1.0  # long enough for a second, independent wall heartbeat
    start = next(i for i, m in enumerate(rig.seen) if m.get_type() == "ATTITUDE_TARGET")
    beats = [m for m in rig.seen[start:] if m.get_type() == "HEARTBEAT"]
    assert len(beats) == 5  # simulated t = 0, 1, 2, 3, 4 s, none extra on the wall clock


def test_ground_link_loss_lands_once_a_gcs_was_seen(tmp_path):
    r = Rig(tmp_path, params={"FS_GCS_ACT": 2, "FS_GCS_TMO": 1.0})
    try:
        r.state(sample(0, alt=20.0))
        assert r.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        hb = M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
        for k in range(1, 6):
            r.gcs.send(hb, to=r.ap_gcs)
            r.state(sample(k * 10_000, alt=20.0))
            time.sleep(0.2)
        assert r.expect(lambda m: m.get_type() == "STATUSTEXT" and "lost" in m.text, 0.3) is None
        lost = r.expect(lambda m: m.get_type() == "STATUSTEXT" and "ground link lost after" in m.text, 4.0)
        assert lost is not None and lost.text.endswith("land")
        (reply,) = r.state(sample(100_000, alt=20.0))
        assert r.expect(lambda m: m.get_type() == "HEARTBEAT" and m.custom_mode == FlightMode.LAND) is not None
        r.gcs.send(hb, to=r.ap_gcs)
        assert r.expect(lambda m: m.get_type() == "STATUSTEXT" and "regained" in m.text) is not None
        _, stats = r.stop()
        assert stats["counters"]["gcs_failsafes"] == 1
    finally:
        r.close()


def test_no_ground_link_failsafe_before_a_gcs_was_seen(tmp_path):
    r = Rig(tmp_path, params={"FS_GCS_ACT": 2, "FS_GCS_TMO": 1.0})
    try:
        r.state(sample(0, alt=20.0))
        r.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        time.sleep(1.5)
        r.state(sample(10_000, alt=20.0))
        assert r.expect(lambda m: m.get_type() == "STATUSTEXT" and "lost" in m.text, 0.5) is None
        assert r.stop()[1]["counters"]["gcs_failsafes"] == 0
    finally:
        r.close()


def test_a_ground_station_that_left_before_the_lockstep_release_arms_no_failsafe(tmp_path):
    """A push before the release (the world stands at t = 0) and gone: its
    wall-clock silence is no link lost in flight. A ground station heard
    once states flow arms the failsafe as before."""
    r = Rig(tmp_path, params={"FS_GCS_ACT": 0, "FS_GCS_TMO": 1.0})
    try:
        hb = M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
        r.gcs.send(hb, to=r.ap_gcs)
        time.sleep(1.0)  # heard before the first state (two sockets: no order between them)
        t0 = time.monotonic()
        k = 0
        while time.monotonic() - t0 < 2.0:
            r.state(sample(k * 10_000, alt=20.0))
            k += 1
            time.sleep(0.05)
        early = r.expect(lambda m: m.get_type() == "STATUSTEXT" and "lost" in m.text, 0.3)
        assert early is None, early.text
        r.gcs.send(hb, to=r.ap_gcs)  # now in flight
        t0 = time.monotonic()
        while time.monotonic() - t0 < 2.0:
            r.state(sample(k * 10_000, alt=20.0))
            k += 1
            time.sleep(0.05)
        lost = r.expect(lambda m: m.get_type() == "STATUSTEXT" and "ground link lost after" in m.text, 2.0)
        assert lost is not None and lost.text.endswith("continue")
    finally:
        r.close()


def test_sil_silence_before_states_flow_is_not_a_failsafe_but_after_it_is(tmp_path):
    r = Rig(tmp_path, params={"FS_SIL_TMO": 0.5})
    try:
        time.sleep(1.0)
        assert r.proc.poll() is None  # waiting for a flight that has not started: fine
        r.state(sample(0))
        assert r.proc.wait(5) == EXIT_SIL_LOST
        stats = json.loads((tmp_path / "stats.json").read_text())
        assert "sil link lost" in stats["exit_reason"]
    finally:
        r.close()


# -- the parameter service's rejected writes ----------------------------------------


def read_param(rig: Rig, name: str):
    rig.gcs.send(M.MAVLink_param_request_read_message(1, 1, name.encode(), -1), to=rig.ap_gcs)
    return rig.expect(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name)


def set_param(rig: Rig, name: str, value: float, ptype: int = M.MAV_PARAM_TYPE_REAL32):
    rig.gcs.send(M.MAVLink_param_set_message(1, 1, name.encode(), value, ptype), to=rig.ap_gcs)


@pytest.mark.parametrize("name,value,ptype,reason", [
    ("Q_RLL_P", math.nan, M.MAV_PARAM_TYPE_REAL32, "NaN"),
    ("Q_RLL_P", math.inf, M.MAV_PARAM_TYPE_REAL32, "not finite"),
    ("Q_RLL_P", -0.5, M.MAV_PARAM_TYPE_REAL32, "below min"),
    ("Q_RLL_P", 11.0, M.MAV_PARAM_TYPE_REAL32, "above max"),
    ("Q_RLL_P", 2.0, M.MAV_PARAM_TYPE_INT32, "is REAL32"),
    ("FS_GCS_ACT", 1.5, M.MAV_PARAM_TYPE_UINT8, "not an integer"),
    ("FS_GCS_ACT", 7.0, M.MAV_PARAM_TYPE_UINT8, "above max"),
    ("T_BLEND_LO", 20.0, M.MAV_PARAM_TYPE_REAL32, "T_BLEND_LO < T_BLEND_HI"),
])
def test_rejected_write_keeps_the_value_and_says_why(shared_rig, name, value, ptype, reason):
    rig = shared_rig
    before = read_param(rig, name)
    assert before is not None
    set_param(rig, name, value, ptype)
    echo = rig.expect(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name)
    assert echo is not None and echo.param_value == before.param_value
    text = rig.expect(lambda m: m.get_type() == "STATUSTEXT" and name in m.text)
    assert text is not None and reason in text.text and text.severity == M.MAV_SEVERITY_WARNING
    assert read_param(rig, name).param_value == before.param_value
    assert not rig.params_path.exists()  # nothing was written


def test_unknown_parameter_write_gets_a_statustext_and_no_value(shared_rig):
    rig = shared_rig
    n_values = len([m for m in rig.seen if m.get_type() == "PARAM_VALUE"])
    set_param(rig, "NO_SUCH_PARAM", 1.0)
    text = rig.expect(lambda m: m.get_type() == "STATUSTEXT" and "NO_SUCH_PARAM" in m.text)
    assert text is not None and "unknown" in text.text
    rig.gcs_msgs(0.3)
    assert len([m for m in rig.seen if m.get_type() == "PARAM_VALUE"]) == n_values
    assert not rig.params_path.exists()


def test_accepted_write_persists_and_survives_a_restart(tmp_path):
    r = Rig(tmp_path)
    try:
        set_param(r, "Q_PIT_P", 1.25)
        echo = r.expect(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "Q_PIT_P")
        assert echo.param_value == pytest.approx(1.25) and echo.param_index == P_INDEX["Q_PIT_P"]
        r.stop()
    finally:
        r.close()
    saved = json.loads((tmp_path / "params.json").read_text())["params"]
    assert saved == {"Q_PIT_P": 1.25}
    (tmp_path / "ports.json").unlink()
    r = Rig(tmp_path)
    try:
        assert read_param(r, "Q_PIT_P").param_value == pytest.approx(1.25)
    finally:
        r.close()


def test_bad_command_lines_and_ports():
    with pytest.raises(ConfigError, match="--sim"):
        parse_args(["--sim", "nowhere"])
    with pytest.raises(ConfigError, match="control-rate"):
        parse_args(["--sim", "udp:127.0.0.1:5000", "--control-rate", "0"])
    cfg = parse_args(["--sim", "udp:127.0.0.1:5000"])
    assert cfg.gcs_bind == ("127.0.0.1", GCS_PORT) and cfg.gcs_targets == (("127.0.0.1", 14550),)
    busy = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    busy.bind(("127.0.0.1", 0))
    try:
        p = subprocess.run([sys.executable, "-m", "autopilot", "--sim", "udp:127.0.0.1:5000",
                            "--gcs-bind", f"udp:127.0.0.1:{busy.getsockname()[1]}"],
                           capture_output=True, text=True, cwd=REPO, timeout=30)
    finally:
        busy.close()
    assert p.returncode == 1 and "cannot bind" in p.stderr and p.stderr.count("\n") == 1
    p = subprocess.run([sys.executable, "-m", "autopilot"], capture_output=True, text=True, cwd=REPO, timeout=30)
    assert p.returncode == 2 and "--sim" in p.stderr


def test_checked_store_is_what_the_process_uses(tmp_path):
    store = CheckedParamStore(PARAMS)
    assert store["Q_RLL_P"] == pytest.approx(2.5)


def test_an_inconsistent_parameter_file_is_set_aside_and_the_defaults_fly(tmp_path):
    path = tmp_path / "params.json"
    path.write_text(json.dumps({"format": "qpsil-params", "version": 1,
                                "params": {"T_BLEND_LO": 20.0, "T_BLEND_HI": 18.0}}))
    r = Rig(tmp_path)
    try:
        assert read_param(r, "T_BLEND_LO").param_value == pytest.approx(8.0)  # the default
        r.stop()
    finally:
        r.close()
    log = (tmp_path / "ap.log").read_text()
    assert "T_BLEND_LO < T_BLEND_HI" in log and "params.json.rejected" in log
    kept = json.loads((tmp_path / "params.json.rejected").read_text())["params"]
    assert kept == {"T_BLEND_LO": 20.0, "T_BLEND_HI": 18.0}  # nothing lost: the file is kept aside


def test_sequence_numbers_advance_per_frame(rig):
    rig.state(sample(0))
    rig.state(sample(10_000))
    kinds = ("DEBUG_FLOAT_ARRAY", "ATTITUDE_TARGET")
    end = time.monotonic() + 3.0
    while sum(m.get_type() in kinds for m in rig.seen) < 4 and time.monotonic() < end:
        rig.gcs_msgs(0.1)
    seqs = [m.get_seq() for m in rig.seen if m.get_type() in kinds]
    assert len(seqs) == 4 and len(set(seqs)) == 4
    assert seqs[1] == (seqs[0] + 1) & 0xFF  # one step's frames, numbered one after another


def test_long_texts_from_the_process_and_the_parameter_service_never_share_a_chunk_id(rig):
    rig.state(sample(0))
    # a refused command (an event of the process) and a refused write (the
    # parameter service), both longer than one STATUSTEXT, one after the other
    assert rig.command(M.MAV_CMD_USER_1, 0, 1, 0, 0.2, 6) == M.MAV_RESULT_DENIED
    set_param(rig, "T_BLEND_LO", 20.0)
    assert rig.expect(lambda m: m.get_type() == "STATUSTEXT" and "T_BLEND_LO" in m.text) is not None
    assert rig.command(M.MAV_CMD_DO_VTOL_TRANSITION, 4) == M.MAV_RESULT_DENIED
    set_param(rig, "F_ASPD", 30.0)
    assert rig.expect(lambda m: m.get_type() == "STATUSTEXT" and "F_ASPD" in m.text) is not None
    chunked = [m for m in rig.seen if m.get_type() == "STATUSTEXT" and m.id]
    assert len(chunked) >= 3, [m.text for m in chunked]
    assert len({m.id for m in chunked}) == len(chunked)  # one id per text
    assert any("refused" in m.text for m in chunked) and any("rejected" in m.text for m in chunked)


def test_command_int_and_set_mode_messages(rig):
    rig.state(sample(0, alt=20.0))
    rig.gcs.send(M.MAVLink_command_int_message(1, 1, M.MAV_FRAME_MISSION, M.MAV_CMD_COMPONENT_ARM_DISARM,
                                               0, 0, 1.0, 0, 0, 0, 0, 0, 0.0), to=rig.ap_gcs)
    ack = rig.expect(lambda m: m.get_type() == "COMMAND_ACK" and m.command == M.MAV_CMD_COMPONENT_ARM_DISARM)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    rig.gcs.send(M.MAVLink_set_mode_message(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, FlightMode.LAND),
                 to=rig.ap_gcs)
    ack = rig.expect(lambda m: m.get_type() == "COMMAND_ACK" and m.command == M.MAVLINK_MSG_ID_SET_MODE)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    rig.state(sample(10_000, alt=20.0))
    assert rig.expect(lambda m: m.get_type() == "HEARTBEAT" and m.custom_mode == FlightMode.LAND) is not None
    rig.gcs.send(M.MAVLink_set_mode_message(1, 0, FlightMode.HOVER), to=rig.ap_gcs)  # not a custom mode
    ack = rig.expect(lambda m: m.get_type() == "COMMAND_ACK" and m.command == M.MAVLINK_MSG_ID_SET_MODE)
    assert ack.result == M.MAV_RESULT_DENIED


def test_mission_upload_download_and_start_over_udp(rig):
    from sil.mission import item_matches, scenario_items
    from sil.scenario import load_scenario

    items = scenario_items(load_scenario("hover"))
    assert rig.command(M.MAV_CMD_MISSION_START, 0, 0) == M.MAV_RESULT_DENIED  # nothing uploaded
    rig.gcs.send(M.MAVLink_mission_count_message(1, 1, len(items), 0), to=rig.ap_gcs)
    while True:
        m = rig.expect(lambda m: m.get_type() in ("MISSION_REQUEST_INT", "MISSION_ACK"))
        if m.get_type() == "MISSION_ACK":
            break
        rig.gcs.send(items[m.seq].to_mavlink(m.seq), to=rig.ap_gcs)
    assert m.type == M.MAV_MISSION_ACCEPTED
    rig.gcs.send(M.MAVLink_mission_request_list_message(1, 1, 0), to=rig.ap_gcs)
    count = rig.expect(lambda m: m.get_type() == "MISSION_COUNT")
    assert count.count == len(items)
    rig.gcs.send(M.MAVLink_mission_request_int_message(1, 1, 1, 0), to=rig.ap_gcs)
    got = rig.expect(lambda m: m.get_type() == "MISSION_ITEM_INT")
    assert item_matches(items[1], got)
    assert rig.command(M.MAV_CMD_MISSION_START, 0, len(items) - 1) == M.MAV_RESULT_ACCEPTED
    rig.state(sample(0))  # the first step runs the first item: arm
    cur = rig.expect(lambda m: m.get_type() == "MISSION_CURRENT" and m.mission_state == M.MISSION_STATE_ACTIVE)
    assert cur is not None and cur.total == len(items)
    rig.state(sample(10_000))
    assert rig.expect(lambda m: m.get_type() == "MISSION_ITEM_REACHED" and m.seq == 0) is not None
