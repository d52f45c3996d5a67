"""The SIL flight process over real loopback UDP, flying the real JSBSim model.

A small test autopilot (:class:`Pilot`) lives here: it answers every
HIL_STATE_QUATERNION with a HIL_ACTUATOR_CONTROLS, caching its reply per
time_usec as the contract asks, so resends do not re-run its law.
"""

from __future__ import annotations

import json
import math
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from kernel import channels
from kernel.dialect import mavlink
from kernel.errors import ConfigError
from sil.fdm import InitialCondition, Wind
from sil.flight import EXIT_DIVERGED, EXIT_OK, EXIT_TIMEOUT, FlightServer, main
from sil.flightconfig import EXIT_USAGE, FlightConfig, parse_args
from sil.wire.link import Link, parse_endpoint
from sil.wire.messages import ActuatorCommand, StateSample

REPO = Path(__file__).resolve().parents[2]
HIL_STATE_ID = mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION


# -- a test autopilot ------------------------------------------------------------


class Pilot:
    """Answers states from a flight with ``law(sample) -> 8 controls``."""

    def __init__(self, flight: tuple[str, int], law, *, armed=True, lockstep=True):
        self.link = Link("pilot", system_id=1, component_id=1)
        self.flight = flight
        self.law = law
        self.armed = armed
        self.lockstep = lockstep
        self.states: list = []  # every HIL_STATE_QUATERNION received, resends included
        self.samples: list[StateSample] = []  # one per distinct time_usec
        self.sensors: list = []
        self.other: list = []
        self._cache: dict[int, bytes] = {}

    def hello(self):  # type 22 = MAV_TYPE_VTOL_FIXEDROTOR (not in this pymavlink)
        self.link.send(mavlink.MAVLink_heartbeat_message(
            22, mavlink.MAV_AUTOPILOT_GENERIC, 0, 0, 3, 3), to=self.flight)

    def reply_bytes(self, sample: StateSample) -> bytes:
        u = self.law(sample)
        cmd = ActuatorCommand(sample.time_usec, tuple(u), armed=self.armed, lockstep=self.lockstep)
        return self.link.pack(cmd.encode())

    def serve(self, done, *, wall_timeout=120.0, answer=True):
        """Answer states until ``done()`` (or the wall timeout)."""
        end = time.monotonic() + wall_timeout
        finished = False
        while not finished and time.monotonic() < end:
            finished = done()  # then one more read: the last datagram may be in flight
            for msg in self.link.recv(timeout=0.1 if finished else 0.05):
                kind = msg.get_type()
                if kind == "HIL_STATE_QUATERNION":
                    self.states.append(msg)
                    t = msg.time_usec
                    if t not in self._cache:
                        s = StateSample.decode(msg)
                        self.samples.append(s)
                        self._cache[t] = self.reply_bytes(s) if answer else b""
                    if answer:
                        self.link.send_raw(self._cache[t], self.flight)
                elif kind == "HIL_SENSOR":
                    self.sensors.append(msg)
                else:
                    self.other.append(msg)

    def close(self):
        self.link.close()


class Flight:
    """A FlightServer in a thread, for tests that talk to it directly."""

    def __init__(self, **cfg):
        cfg.setdefault("timeout_s", 20.0)
        # hover_law spreads one collective over four rotors: the nominal airframe's trim
        cfg.setdefault("airframe", "nominal")
        self.server = FlightServer(FlightConfig(**cfg))
        self.code = None
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self):
        self.code = self.server.run()

    def __enter__(self):
        self.thread.start()
        return self

    def done(self):
        return not self.thread.is_alive()

    def __exit__(self, *exc):
        self.server.stop("test over")
        self.thread.join(30)
        self.server.close()


def hover_law(trim, height_sp=10.0):
    """Altitude + attitude PD around the model's hover trim, through the
    lift-rotor geometry of kernel.channels (thrust fraction = command**2)."""
    t_trim = sum(u * u for u in trim[:4]) / 4.0

    def law(s: StateSample):
        h = -s.down_m
        thrust = t_trim * (1.0 + 0.5 * (height_sp - h) - 0.8 * (-s.vd))
        m_roll = -0.8 * s.roll - 0.25 * s.p
        m_pitch = -0.8 * s.pitch - 0.25 * s.q
        m_yaw = -0.3 * s.yaw - 0.2 * s.r
        u = []
        for i in range(4):
            f = (thrust + t_trim * (channels.ROLL_SIGN[i] * m_roll + channels.PITCH_SIGN[i] * m_pitch
                                    + channels.YAW_SIGN[i] * m_yaw))
            u.append(math.sqrt(min(max(f, 0.0), 1.0)))
        return u + [0.0, 0.0, 0.0, 0.0]

    return law


def held_law(u):
    return lambda s: u


# -- configuration and command line ------------------------------------------


def test_defaults_and_cli():
    cfg = parse_args([])
    assert cfg.lockstep and cfg.physics_rate_hz == 400 and cfg.control_rate_hz == 100
    assert cfg.substeps == 4 and cfg.time_usec(3) == 30_000 and cfg.bind == ("127.0.0.1", 0)
    cfg = parse_args(["--realtime", "--speed", "5", "--ic", "cruise:18:50", "--heading", "90",
                      "--wind", "1,-2,0.5", "--turbulence", "light", "--seed", "7",
                      "--control-rate", "400", "--duration", "3", "--autopilot", "udp:127.0.0.1:9"])
    assert not cfg.lockstep and cfg.speed == 5.0 and cfg.substeps == 1
    assert cfg.ic == InitialCondition("cruise", height_m=50.0, airspeed_mps=18.0, heading_deg=90.0)
    assert cfg.wind == Wind(1.0, -2.0, 0.5, "light") and cfg.seed == 7
    assert cfg.autopilot == ("127.0.0.1", 9) and cfg.duration_s == 3.0


@pytest.mark.parametrize("ic", [
    InitialCondition("ground", heading_deg=-12.5),
    InitialCondition("hover", height_m=123.4567, heading_deg=1e-05),
    InitialCondition("cruise", height_m=50.0, airspeed_mps=17.123456789, heading_deg=-90.0),
])
def test_ic_text_round_trips_exactly(ic):
    assert InitialCondition.from_arg(ic.to_arg(), heading_deg=ic.heading_deg) == ic
    wind = Wind(-1.25, 0.1 + 0.2, -3e-7, "severe")
    assert Wind.from_arg(wind.to_arg(), turbulence="severe") == wind


def test_supervisor_passes_the_scenario_exactly():
    """The flight flies the scenario's numbers, not six significant digits of
    them, and a negative wind or heading is not taken for an option."""
    from sil.scenario import parse_scenario
    from sil.supervisor import Session, SessionConfig

    sc = parse_scenario('[initial]\nkind = "cruise"\nheight_m = 123.4567\nairspeed_mps = 17.654321\n'
                        'heading_deg = -1e-05\n[wind]\nnorth_mps = -1.5\neast_mps = 2.000001\n'
                        'down_mps = -0.25\nturbulence = "moderate"\n[[step]]\naction = "arm"\n', "x.toml")
    session = Session(SessionConfig(scenario=sc, out_dir=Path("unused"), seed=2**31 - 1, lockstep=False,
                                    speed=2.5, gcs_targets=()))
    argv = session._flight_args()
    cfg = parse_args([a for a in argv if a != "--paused"] + ["--paused"])
    assert cfg.ic == sc.initial and cfg.wind == sc.wind
    assert cfg.seed == 2**31 - 1 and cfg.speed == 2.5 and not cfg.lockstep and cfg.paused


def test_seed_range_is_one_constant():
    from sil.scenario import Scenario
    from sil.supervisor import SessionConfig

    with pytest.raises(ConfigError, match="--seed"):
        parse_args(["--seed", str(2**31)])
    with pytest.raises(ConfigError, match="--seed"):
        SessionConfig(scenario=Scenario("x", ()), out_dir=Path("unused"), seed=2**31)
    assert parse_args(["--seed", str(2**31 - 1)]).seed == 2**31 - 1


@pytest.mark.sil
def test_autopilot_given_by_name_matches_numeric_replies():
    pilot_link = Link("named")
    with Flight(autopilot=("localhost", pilot_link.address[1]), duration_s=0.05) as f:
        pilot = Pilot(f.server.address, held_law(channels.SAFE))
        pilot.link.close()
        pilot.link = pilot_link  # no HEARTBEAT: the flight was told where the autopilot is
        pilot.serve(f.done)
        pilot.close()
    assert f.code == EXIT_OK and f.server.counters.accepted == 5 and f.server.counters.foreign == 0


@pytest.mark.parametrize("argv, option", [
    (["--control-rate", "300"], "--control-rate"),  # does not divide 400
    (["--control-rate", "800"], "--control-rate"),  # above the physics rate
    (["--physics-rate", "0"], "--physics-rate"),
    (["--ic", "hover:high"], "--ic"),
    (["--ic", "hover:-3"], "--ic"),
    (["--ic", "cruise:0:50"], "--ic"),
    (["--ic", "cruise:90:50"], "--ic"),  # the FDM's own range check, reason kept
    (["--wind", "80,0,0"], "--wind"),
    (["--wind", "1,2"], "--wind"),
    (["--turbulence", "hurricane"], "--turbulence"),
    (["--seed", "-1"], "--seed"),
    (["--sensors", "noisy"], "--sensors"),
    (["--airframe", "heavy"], "--airframe"),
    (["--timeout", "0"], "--timeout"),
    (["--duration", "nan"], "--duration"),
    (["--speed", "5"], "--speed"),  # without --realtime
    (["--realtime", "--speed", "-1"], "--speed"),
    (["--bind", "udp:127.0.0.1"], "--bind"),
    (["--lockstep", "--realtime"], "--realtime"),
])
def test_bad_option_is_one_error_naming_it(argv, option):
    with pytest.raises(ConfigError, match=option):
        parse_args(argv)


def test_main_bad_option_prints_one_line(capsys):
    assert main(["--control-rate", "300"]) == EXIT_USAGE
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--control-rate" in err[0] and "divide" in err[0]
    assert main(["--ic", "cruise:90:50"]) == EXIT_USAGE
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--ic" in err[0] and "airspeed" in err[0]


def test_untrimmable_cruise_is_a_usage_error(capsys, tmp_path):
    stats = tmp_path / "stats.json"
    assert main(["--ic", "cruise:6:50", "--stats", str(stats)]) == EXIT_USAGE  # below the stall speed
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("flight: error: --ic cruise:6:50: "), err
    data = json.loads(stats.read_text())
    assert data["exit_reason"] == "start-up failed" and data["exit_code"] == EXIT_USAGE


# -- lockstep ------------------------------------------------------------------


@pytest.mark.sil
def test_lockstep_hover_30s_over_loopback():
    with Flight(ic=InitialCondition("hover", height_m=10.0), duration_s=30.0) as f:
        pilot = Pilot(f.server.address, hover_law(f.server.model.trim_controls))
        pilot.hello()
        pilot.serve(f.done)
        pilot.close()
    assert f.code == EXIT_OK, f.server.error
    c = f.server.counters
    assert c.steps == 3000 and c.accepted == 3000
    assert [s.time_usec for s in pilot.samples] == [10_000 * k for k in range(3001)]
    assert len(pilot.sensors) == len(pilot.states)
    heights = [-s.down_m for s in pilot.samples]
    assert max(abs(h - 10.0) for h in heights) < 0.5
    assert max(max(abs(s.roll), abs(s.pitch)) for s in pilot.samples) < 0.05
    last = pilot.samples[-1]
    assert last.time_s == pytest.approx(30.0)
    truth = f.server._last_state  # what the FDM said for that state: the wire agrees
    assert (last.north_m, last.east_m, last.down_m) == pytest.approx(
        (truth.north_m, truth.east_m, truth.down_m), abs=0.02)
    assert (last.roll, last.pitch, last.yaw) == pytest.approx((truth.roll, truth.pitch, truth.yaw), abs=1e-5)
    assert math.hypot(last.north_m, last.east_m) < 1.0
    assert f.server.stats()["exit_reason"] == "duration reached"


def _fly_recorded(seed, turbulence, duration=5.0):
    with Flight(ic=InitialCondition("hover", height_m=10.0), duration_s=duration, seed=seed,
                wind=Wind(2.0, -1.0, 0.0, turbulence), sensors="typical", airframe="varied") as f:
        pilot = Pilot(f.server.address, hover_law(f.server.model.trim_controls))
        pilot.hello()
        pilot.serve(f.done)
        pilot.close()
    assert f.code == EXIT_OK, f.server.error
    return ([bytes(m.get_msgbuf()) for m in pilot.states], [bytes(m.get_msgbuf()) for m in pilot.sensors])


@pytest.mark.sil
@pytest.mark.parametrize("turbulence", ["none", "moderate"])
def test_lockstep_is_deterministic(turbulence):
    a_states, a_sensors = _fly_recorded(3, turbulence)
    b_states, b_sensors = _fly_recorded(3, turbulence)
    assert len(a_states) == 501
    assert a_states == b_states  # every HIL_STATE_QUATERNION, byte for byte
    assert a_sensors == b_sensors  # sensor noise is seeded too
    c_states, c_sensors = _fly_recorded(4, turbulence)
    assert c_sensors != a_sensors  # another seed, other noise
    if turbulence != "none":
        assert c_states != a_states  # ... and other gusts


@pytest.mark.sil
def test_duplicate_stale_unexpected_and_foreign_replies_are_counted():
    with Flight(duration_s=0.05) as f:
        addr = f.server.address
        trim = tuple(f.server.model.trim_controls)
        pilot = Pilot(addr, held_law(trim))
        intruder = Link("intruder")
        pilot.hello()
        end = time.monotonic() + 30
        while not f.done() and time.monotonic() < end:
            for msg in pilot.link.recv(timeout=0.2):
                if msg.get_msgId() != HIL_STATE_ID:
                    continue
                t = msg.time_usec
                reply = pilot.reply_bytes(StateSample.decode(msg))
                intruder.send_raw(reply, addr)  # foreign: not the autopilot
                future = pilot.link.pack(ActuatorCommand(t + 10**9, trim).encode())
                stale = pilot.link.pack(ActuatorCommand(max(t - 20_000, 0), trim).encode())
                # never-sent time, the answer, its duplicate, an older one
                pilot.link.send_raw(future + reply + reply + (stale if t >= 20_000 else b""), addr)
        pilot.close()
        intruder.close()
    c = f.server.counters
    assert f.code == EXIT_OK and c.steps == 5 and c.accepted == 5
    assert c.foreign >= 5 and c.unexpected == 5 and c.duplicate == 5 and c.stale == 3


@pytest.mark.sil
def test_resend_recovers_a_lost_state():
    with Flight(duration_s=0.1, resend_s=0.1) as f:
        pilot = Pilot(f.server.address, held_law(f.server.model.trim_controls))
        pilot.hello()
        # ignore the first state: the flight must resend it, identical
        first = None
        while first is None:
            for msg in pilot.link.recv(timeout=1.0):
                if msg.get_msgId() == HIL_STATE_ID:
                    first = msg
        pilot.serve(f.done)
        pilot.close()
    assert f.code == EXIT_OK and f.server.counters.resends >= 1
    assert pilot.states[0].get_payload() == first.get_payload()
    assert [s.time_usec for s in pilot.samples] == [10_000 * k for k in range(11)]


# -- bad input -----------------------------------------------------------------


@pytest.mark.sil
def test_bad_controls_hold_last_good_value_and_are_counted():
    bad_rounds = {
        3: (math.nan, None, None, None, None, None, None, None),
        4: (None, math.inf, None, None, -math.inf, None, None, None),
        5: (None, None, 1.5, -0.2, None, 2.0, None, None),
    }
    applied = []

    with Flight(duration_s=0.08) as f:
        model = f.server.model
        real_set = model.set_controls

        def spy(u):
            applied.append(tuple(u))
            real_set(u)

        model.set_controls = spy
        trim = tuple(model.trim_controls)
        good = tuple(trim[:4]) + (0.2, 0.1, -0.1, 0.05)

        def law(s):
            k = s.time_usec // 10_000
            u = list(good)
            for ch, v in enumerate(bad_rounds.get(k, (None,) * 8)):
                if v is not None:
                    u[ch] = v
            return u

        pilot = Pilot(f.server.address, law)
        pilot.hello()
        pilot.serve(f.done)
        pilot.close()
    c = f.server.counters
    assert f.code == EXIT_OK and c.steps == 8
    assert c.controls_nan == [1, 0, 0, 0, 0, 0, 0, 0]
    assert c.controls_inf == [0, 1, 0, 0, 1, 0, 0, 0]
    assert c.controls_out_of_range == [0, 0, 1, 1, 0, 1, 0, 0]
    assert all(math.isfinite(v) for u in applied for v in u)
    assert all(u == pytest.approx(good) for u in applied[1:])  # every bad channel held its good value
    stats = f.server.stats()["counters"]
    assert stats["controls_out_of_range"] == [0, 0, 1, 1, 0, 1, 0, 0]


@pytest.mark.sil
def test_malformed_frames_and_unknown_ids_are_counted_not_fatal():
    with Flight(duration_s=0.05) as f:
        pilot = Pilot(f.server.address, held_law(f.server.model.trim_controls))
        raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        good = pilot.link.pack(ActuatorCommand(0, (0.3,) * 5 + (0.1,) * 3).encode())
        bad_crc = bytearray(good)
        bad_crc[14] ^= 0xFF
        unknown = bytearray(pilot.link.pack(mavlink.MAVLink_system_time_message(1, 2)))
        unknown[7] = unknown[8] = 0xEE
        for junk in (b"\x00\x01\x02 garbage", bytes(bad_crc), good[:9], bytes(unknown), b""):
            raw.sendto(junk, f.server.address)
        raw.close()
        time.sleep(0.1)
        pilot.hello()
        pilot.serve(f.done)
        pilot.close()
    ls = f.server.link.stats
    assert f.code == EXIT_OK and f.server.counters.steps == 5
    assert ls.rx_bad >= 3 and ls.rx_unknown == 1


@pytest.mark.sil
def test_silent_peer_times_out_with_one_clear_line_and_stats(tmp_path):
    silent = Link("silent")  # bound but never answers
    stats = tmp_path / "stats.json"
    port_file = tmp_path / "ports.json"
    proc = subprocess.run(
        [sys.executable, "-m", "sil.flight", "--autopilot", f"udp:127.0.0.1:{silent.address[1]}",
         "--timeout", "1", "--resend", "0.3", "--stats", str(stats), "--port-file", str(port_file)],
        capture_output=True, text=True, timeout=60, cwd=REPO)
    silent.close()
    assert proc.returncode == EXIT_TIMEOUT
    errors = [line for line in proc.stderr.splitlines() if line.startswith("flight: error")]
    assert len(errors) == 1, proc.stderr
    assert "lockstep timeout" in errors[0] and "time_usec 0" in errors[0]
    assert f"udp:127.0.0.1:{silent.address[1]}" in errors[0] and "(--timeout 1 s" in errors[0]
    data = json.loads(stats.read_text())
    assert data["exit_reason"] == "lockstep timeout" and data["exit_code"] == EXIT_TIMEOUT
    assert data["counters"]["resends"] >= 2 and data["steps"] == 0
    assert parse_endpoint(json.loads(port_file.read_text())["sil"])[0] == "127.0.0.1"


@pytest.mark.sil
def test_physics_divergence_ends_the_run_naming_time_and_state():
    # A model that blows up at a known step stands for a diverging FDM; the
    # real model is underneath, only run() is wrapped.
    from sil.errors import PhysicsDiverged

    with Flight(duration_s=1.0) as f:
        model = f.server.model
        real_run = model.run

        def run(n):
            real_run(n)
            if f.server.step == 7:
                raise PhysicsDiverged("NaN in velocities/p-rad_sec")

        model.run = run
        pilot = Pilot(f.server.address, held_law(model.trim_controls))
        pilot.hello()
        pilot.serve(f.done)
        pilot.close()
    assert f.code == EXIT_DIVERGED
    err = f.server.error
    assert "t = 0.070 s" in err and "NaN in velocities/p-rad_sec" in err and "height" in err
    assert f.server.stats()["exit_reason"] == "physics diverged"


# -- pause, commands, ping -------------------------------------------------------


def _command(link, addr, command, p1=0.0, target=(1, 25)):
    link.send(mavlink.MAVLink_command_long_message(*target, command, 0, p1, 0, 0, 0, 0, 0, 0), to=addr)
    end = time.monotonic() + 2.0
    while time.monotonic() < end:
        for msg in link.recv(timeout=0.1):
            if msg.get_type() == "COMMAND_ACK" and msg.command == command:
                return msg
    return None


@pytest.mark.sil
def test_paused_until_continue_then_pause_again():
    gcs = Link("gcs", system_id=255, component_id=190)
    with Flight(paused=True, duration_s=0.2, control=gcs.address) as f:
        pilot = Pilot(f.server.address, held_law(f.server.model.trim_controls))
        pilot.hello()
        pilot.serve(lambda: False, wall_timeout=0.5)
        assert pilot.states == [] and f.server.step == 0  # nothing flows while paused
        ack = _command(gcs, f.server.address, mavlink.MAV_CMD_DO_PAUSE_CONTINUE, 1.0)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        assert (ack.target_system, ack.target_component) == (255, 190)
        assert ack.get_srcComponent() == 25
        pilot.serve(lambda: len(pilot.samples) >= 5)
        ack = _command(gcs, f.server.address, mavlink.MAV_CMD_DO_PAUSE_CONTINUE, 0.0)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        pilot.serve(lambda: False, wall_timeout=0.5)
        n_paused = len(pilot.samples)
        pilot.serve(lambda: False, wall_timeout=0.5)
        assert len(pilot.samples) == n_paused  # paused again: no new states
        assert _command(gcs, f.server.address, mavlink.MAV_CMD_DO_PAUSE_CONTINUE, 1.0).result == 0
        pilot.serve(f.done)
        pilot.close()
        gcs.close()
    assert f.code == EXIT_OK and f.server.counters.steps == 20
    assert f.server.counters.commands_accepted == 3


@pytest.mark.sil
def test_commands_ping_and_heartbeat():
    with Flight(paused=True) as f:
        gcs = Link("gcs", system_id=255, component_id=190)
        ack = _command(gcs, f.server.address, mavlink.MAV_CMD_NAV_TAKEOFF)
        assert ack.result == mavlink.MAV_RESULT_UNSUPPORTED
        ack = _command(gcs, f.server.address, mavlink.MAV_CMD_DO_PAUSE_CONTINUE, 7.0)
        assert ack.result == mavlink.MAV_RESULT_DENIED
        assert _command(gcs, f.server.address, mavlink.MAV_CMD_DO_PAUSE_CONTINUE, 1.0,
                        target=(1, 1)) is None  # for the autopilot, not for us
        gcs.send(mavlink.MAVLink_ping_message(123, 9, 0, 0), to=f.server.address)
        got = {}
        end = time.monotonic() + 3.0
        while time.monotonic() < end and not {"PING", "HEARTBEAT"} <= got.keys():
            for msg in gcs.recv(timeout=0.1):
                got[msg.get_type()] = msg
        gcs.close()
    ping = got["PING"]
    assert (ping.time_usec, ping.seq, ping.target_system, ping.target_component) == (123, 9, 255, 190)
    hb = got["HEARTBEAT"]  # command senders get the flight's heartbeat
    assert hb.get_srcComponent() == 25 and hb.system_status == mavlink.MAV_STATE_STANDBY
    c = f.server.counters
    assert c.commands_unsupported == 1 and c.commands_denied == 1 and c.commands_not_for_us == 1
    assert f.server.paused and f.code == EXIT_OK


@pytest.mark.sil
def test_disarmed_autopilot_stops_the_motors():
    applied = []
    with Flight(duration_s=0.03) as f:
        model = f.server.model
        real_set = model.set_controls
        model.set_controls = lambda u: (applied.append(tuple(u)), real_set(u))
        pilot = Pilot(f.server.address, lambda s: [0.6] * 5 + [0.3, -0.2, 0.1], armed=False)
        pilot.hello()
        pilot.serve(f.done)
        pilot.close()
    assert f.server.counters.disarmed == 3
    assert applied[-1] == pytest.approx((0, 0, 0, 0, 0, 0.3, -0.2, 0.1))


# -- the process: SIGTERM, real time -----------------------------------------------


class FlightProcess:
    """``python -m sil.flight ARGS --port-file --stats`` as a child process."""

    def __init__(self, tmp_path, *args):
        self.stats, ports = tmp_path / "stats.json", tmp_path / "ports.json"
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "sil.flight", *args, "--stats", str(self.stats),
             "--port-file", str(ports)], stderr=subprocess.PIPE, text=True, cwd=REPO)
        end = time.monotonic() + 30
        while not ports.exists() and time.monotonic() < end and self.proc.poll() is None:
            time.sleep(0.05)
        self.ports = json.loads(ports.read_text())
        self.address = parse_endpoint(self.ports["sil"])

    def finish(self, timeout=20):
        """Wait for the exit; (exit code, stderr, stats dict)."""
        err = self.proc.communicate(timeout=timeout)[1]
        return self.proc.returncode, err, json.loads(self.stats.read_text())

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


@pytest.mark.sil
def test_sigterm_writes_stats_and_exits_cleanly(tmp_path):
    with FlightProcess(tmp_path) as fp:
        pilot = Pilot(fp.address, held_law((0.0,) * 8))
        pilot.hello()
        pilot.serve(lambda: len(pilot.samples) >= 50)
        fp.proc.send_signal(signal.SIGTERM)
        pilot.serve(lambda: fp.proc.poll() is not None, wall_timeout=10)
        pilot.close()
        code, err, data = fp.finish()
    assert code == EXIT_OK, err
    assert data["exit_reason"] == "signal SIGTERM" and data["steps"] >= 49
    assert "flight: lockstep" in err and "replies" in err


@pytest.mark.sil
def test_realtime_paces_holds_and_counts_missing():
    speed, wall = 5.0, 2.0
    applied = []
    with Flight(lockstep=False, speed=speed, duration_s=speed * wall) as f:
        trim = f.server.model.trim_controls
        model = f.server.model
        real_set = model.set_controls
        model.set_controls = lambda u: (applied.append(f.server.sim_time_s), real_set(u))
        pilot = Pilot(f.server.address, held_law(trim), lockstep=False)
        pilot.hello()
        t0 = time.monotonic()
        pilot.serve(lambda: f.server.sim_time_s >= 4.0)  # answer for the first 4 s ...
        pilot.serve(f.done, answer=False)  # ... then fall silent
        elapsed = time.monotonic() - t0
        pilot.close()
    c = f.server.counters
    assert f.code == EXIT_OK and c.steps == 1000
    # Paced: never faster than the wall clock allows; a busy machine may slow
    # it a lot (generous: 20x), nothing may make it faster.
    assert 0.6 * wall < elapsed < 20 * wall
    assert c.missing >= 500  # the silent 6 s of simulation
    # Answered for 4 s (400 states): on a loaded machine many replies are late
    # (a 2 ms period at x5), but a good share must arrive and be applied.
    assert c.accepted + c.late >= 100
    assert c.resends == 0
    assert len(applied) == c.accepted + c.late  # nothing else touched the controls ...
    assert max(applied) < 4.5  # ... so the last values were held through the silence


def test_port_file_written_after_bind_and_sigint(tmp_path):
    with FlightProcess(tmp_path, "--paused", "--bind", "udp:127.0.0.1:0") as fp:
        host, port = fp.address
        assert host == "127.0.0.1" and port > 0 and list(fp.ports) == ["sil"]
        fp.proc.send_signal(signal.SIGINT)
        code, _, data = fp.finish()
    assert code == EXIT_OK and data["exit_reason"] == "signal SIGINT" and data["steps"] == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ports.json", "stats.json"]  # no tmp left


@pytest.mark.sil
def test_real_fdm_divergence_exits_4_with_time_and_state(tmp_path):
    """Full roll torque and every surface hard over at a 50 Hz physics step:
    the real model spins up past its attitude-rate limit."""
    with FlightProcess(tmp_path, "--physics-rate", "50", "--control-rate", "50",
                       "--ic", "hover:100", "--duration", "60") as fp:
        pilot = Pilot(fp.address, held_law((1.0, 0.0, 0.0, 1.0, 1.0, 1.0, -1.0, -1.0)))
        pilot.hello()
        pilot.serve(lambda: fp.proc.poll() is not None)
        pilot.close()
        code, err, data = fp.finish()
    assert code == EXIT_DIVERGED, err
    (line,) = [x for x in err.splitlines() if x.startswith("flight: error")]
    assert "physics diverged between t = " in line and "rad/s" in line and "last good state: height" in line
    assert data["exit_reason"] == "physics diverged" and 0 < data["sim_time_s"] < 60


@pytest.mark.sil
def test_realtime_counts_late_replies_and_applies_the_freshest():
    """A pilot one period behind: every reply arrives after its period ended."""
    applied = []
    with Flight(lockstep=False, speed=2.0, duration_s=1.0) as f:
        model = f.server.model
        real_set = model.set_controls
        model.set_controls = lambda u: (applied.append(tuple(u)), real_set(u))
        pilot = Pilot(f.server.address, lambda s: [0.5] * 4 + [0.0, s.time_usec * 1e-6, 0.0, 0.0],
                      lockstep=False)
        pilot.hello()
        previous = None
        end = time.monotonic() + 30
        while not f.done() and time.monotonic() < end:
            for msg in pilot.link.recv(timeout=0.05):
                if msg.get_msgId() != HIL_STATE_ID:
                    continue
                if previous is not None:  # answer the state before this one
                    pilot.link.send_raw(pilot.reply_bytes(previous), f.server.address)
                previous = StateSample.decode(msg)
        pilot.close()
    c = f.server.counters
    assert f.code == EXIT_OK and c.steps == 100
    assert c.accepted <= 5 and c.late >= 90 and c.missing >= 95
    ailerons = [u[5] for u in applied[1:]]
    assert ailerons == sorted(ailerons) and ailerons[-1] > 0.9  # the freshest late reply flies
