"""Property: no well-formed frame of any message the autopilot handles, with
any field values from anyone, makes its handlers raise, and strangers
change nothing.

Each example builds a real :class:`autopilot.process.AutopilotProcess` (real
links on loopback, the real parameter store and file), brings it to a
drawn flight phase with valid states and trusted commands, then feeds it a
drawn sequence of frames: each is packed as a peer would send it, decoded
by the process's own link (split, CRC, fast codec or pymavlink) and handed
to the process's own SIL or ground handler, interleaved with valid states
and the wall-clock tasks. Deterministic (derandomized), no deadline.
"""

from __future__ import annotations

import math
import time

import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from autopilot.process import AutopilotProcess
from autopilot.processconfig import ProcessConfig
from kernel.dialect import mavlink as M
from kernel.telemetry import FlightMode
from sil.wire.link import Link
from sil.wire.messages import StateSample

from .mavgen import COMMANDS, by_id, float32s, frame, messages, senders

GCS_TYPES = by_id(M.MAVLINK_MSG_ID_HEARTBEAT, M.MAVLINK_MSG_ID_COMMAND_LONG, M.MAVLINK_MSG_ID_COMMAND_INT,
                  M.MAVLINK_MSG_ID_SET_MODE, M.MAVLINK_MSG_ID_PARAM_REQUEST_LIST,
                  M.MAVLINK_MSG_ID_PARAM_REQUEST_READ, M.MAVLINK_MSG_ID_PARAM_SET, M.MAVLINK_MSG_ID_MISSION_COUNT,
                  M.MAVLINK_MSG_ID_MISSION_ITEM_INT, M.MAVLINK_MSG_ID_MISSION_ITEM,
                  M.MAVLINK_MSG_ID_MISSION_REQUEST_LIST, M.MAVLINK_MSG_ID_MISSION_REQUEST_INT,
                  M.MAVLINK_MSG_ID_MISSION_REQUEST, M.MAVLINK_MSG_ID_MISSION_CLEAR_ALL,
                  M.MAVLINK_MSG_ID_MISSION_ACK, M.MAVLINK_MSG_ID_MISSION_SET_CURRENT)
SIL_TYPES = by_id(M.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, M.MAVLINK_MSG_ID_HIL_SENSOR, M.MAVLINK_MSG_ID_HEARTBEAT,
                  M.MAVLINK_MSG_ID_COMMAND_ACK)
PHASES = ("ground", "armed", "hover", "cruise")
FUZZ = settings(max_examples=150, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

gcs_frames = st.tuples(st.just("gcs"), st.one_of(*[messages(c) for c in GCS_TYPES]), senders())
sil_frames = st.tuples(st.just("sil"), st.one_of(*[messages(c) for c in SIL_TYPES]), senders())
steps = st.one_of(gcs_frames, sil_frames, st.just(("state", None, None)), st.just(("tick", None, None)))


def state(t_us: int, phase: str) -> StateSample:
    alt = {"ground": 0.15, "armed": 0.15, "hover": 20.0, "cruise": 40.0}[phase]
    speed = 20.0 if phase == "cruise" else 0.0
    return StateSample(t_us, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.8587, 103.0856, alt, speed, 0.0, 0.0,
                       speed, speed, 0.0, 0.0, -9.80665)


class Harness:
    """One autopilot process driven through its own handlers."""

    def __init__(self, tmp, sink: Link) -> None:
        self.sink = sink
        cfg = ProcessConfig(sim=sink.address, gcs_bind=("127.0.0.1", 0), gcs_targets=(sink.address,),
                            params_path=tmp / "params.json")
        self.proc = AutopilotProcess(cfg)
        self.t_us = 0
        self.peer = ("127.0.0.1", 40000)  # a ground station's address (nothing is read from it)
        self.stranger = ("127.0.0.1", 40001)

    def close(self) -> None:
        self.proc.close()

    def sil(self, msg, src, addr=None) -> None:
        data = frame(msg, src)
        msgs = self.proc.sil.decode_datagram(data)
        self.proc._on_sil([(m, addr or self.proc._flight) for m in msgs])

    def gcs(self, msg, src, addr=None) -> None:
        data = frame(msg, src)
        msgs = self.proc.gcs.decode_datagram(data)
        self.proc._on_gcs([(m, addr or self.peer) for m in msgs])

    def state(self, phase: str) -> None:
        self.t_us += 10_000
        self.sil(state(self.t_us, phase).encode(), (1, 25))

    def command(self, cmd: int, *p: float) -> None:
        p = tuple(p) + (0.0,) * (7 - len(p))
        self.gcs(M.MAVLink_command_long_message(1, 1, cmd, 0, *p), (255, 190))

    def to_phase(self, phase: str) -> None:
        for _ in range(3):
            self.state(phase)
        if phase != "ground":
            self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
        for _ in range(3):
            self.state(phase)
        modes = self.proc.ap.modes
        want = {"ground": FlightMode.DISARMED, "armed": FlightMode.HOVER, "hover": FlightMode.HOVER,
                "cruise": FlightMode.CRUISE}[phase]
        assert modes.mode == want, (phase, modes.mode)


@pytest.fixture(scope="module")
def sink():
    with Link("sink") as link:
        yield link


@pytest.fixture(scope="module")
def tmp(tmp_path_factory):
    return tmp_path_factory.mktemp("fuzz-ap")


def _drain(link: Link) -> None:
    while link.recv(0.0):
        pass


@FUZZ
@given(phase=st.sampled_from(PHASES), script=st.lists(steps, min_size=1, max_size=25))
def test_no_frame_makes_the_autopilot_raise(sink, tmp, phase, script):
    h = Harness(tmp, sink)
    try:
        h.to_phase(phase)
        for kind, msg, src in script:
            if kind == "gcs":
                h.gcs(msg, src)
            elif kind == "sil":
                h.sil(msg, src)
            elif kind == "state":
                h.state(phase)
            else:
                h.proc._wall_tasks(time.monotonic())
                h.proc.params.tick(time.monotonic())
        assert h.proc.exit_code is None
        h.proc.stats()  # the report is built from whatever arrived
    finally:
        h.close()
        _drain(sink)


strangers = st.tuples(st.one_of(*[messages(c) for c in GCS_TYPES]),
                      st.tuples(st.integers(0, 254), st.integers(0, 255)))


@FUZZ
@given(phase=st.sampled_from(PHASES), script=st.lists(strangers, min_size=1, max_size=20))
def test_strangers_change_nothing(sink, tmp, phase, script):
    """Without a key, ground-link senders outside the allow-list (255) neither
    arm, disarm, switch mode, write a parameter nor replace the mission;
    their messages are answered or ignored, and the flight goes on."""
    h = Harness(tmp, sink)
    try:
        h.to_phase(phase)
        ap = h.proc.ap
        before = (ap.modes.mode, ap.modes.armed, h.proc.store.values(), list(h.proc.missions.items),
                  h.proc.runner.running)
        for msg, src in script:
            h.gcs(msg, src, h.stranger)
            h.state(phase)
        after = (ap.modes.mode, ap.modes.armed, h.proc.store.values(), list(h.proc.missions.items),
                 h.proc.runner.running)
        assert after == before
    finally:
        h.close()
        _drain(sink)


@FUZZ
@given(phase=st.sampled_from(PHASES), script=st.lists(st.tuples(st.one_of(*[messages(c) for c in SIL_TYPES]),
                                                                senders()), min_size=1, max_size=20))
def test_spoofed_sil_messages_are_not_taken(sink, tmp, phase, script):
    """Frames on the SIL port from anywhere but the flight's address never
    reach the control law (no failsafe, no new step) and are counted."""
    h = Harness(tmp, sink)
    try:
        h.to_phase(phase)
        ap = h.proc.ap
        steps_before, mode, armed = h.proc.counters.steps, ap.modes.mode, ap.modes.armed
        for msg, src in script:
            h.sil(msg, src, h.stranger)
        assert (h.proc.counters.steps, ap.modes.mode, ap.modes.armed) == (steps_before, mode, armed)
        assert h.proc.counters.foreign_sil == len(script)
        assert math.isfinite(ap.nav.roll)
    finally:
        h.close()
        _drain(sink)


items = st.lists(st.tuples(st.sampled_from(COMMANDS), st.sampled_from([0, 2, 3, 6]),
                           st.lists(float32s(), min_size=4, max_size=4), st.integers(-(2**31), 2**31 - 1),
                           st.integers(-(2**31), 2**31 - 1), float32s()), min_size=1, max_size=6)


@FUZZ
@given(phase=st.sampled_from(PHASES), mission=items, n_steps=st.integers(1, 60))
def test_any_uploaded_mission_runs_without_raising(sink, tmp, phase, mission, n_steps):
    """A trusted ground station's mission of any items (accepted or refused
    at upload), started and flown for a while: nothing raises."""
    h = Harness(tmp, sink)
    try:
        h.to_phase(phase)
        h.gcs(M.MAVLink_mission_count_message(1, 1, len(mission), 0), (255, 190))
        for seq, (cmd, frame_, p, x, y, z) in enumerate(mission):
            h.gcs(M.MAVLink_mission_item_int_message(1, 1, seq, frame_, cmd, 0, 1, *p, x, y, z, 0), (255, 190))
        h.command(M.MAV_CMD_MISSION_START, 0, len(mission) - 1)
        started = h.proc.runner.running or h.proc.runner.pending_start is not None
        event("mission started" if started else "mission refused")
        for _ in range(n_steps):
            h.state(phase)
        assert h.proc.exit_code is None
    finally:
        h.close()
        _drain(sink)
