"""Property: no well-formed frame of any message the flight process handles,
with any field values from any address, makes its handlers raise; only the
supervisor's address pauses or releases it, only the autopilot's actuators
fly.

One real :class:`sil.flight.FlightServer` (the JSBSim quadplane, its real
link) per test; each frame is packed as a peer would send it, decoded by
the server's own link and handed to :meth:`FlightServer.dispatch`.
"""

from __future__ import annotations

import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from kernel.dialect import mavlink as M
from sil.flight import FlightServer
from sil.flightconfig import FlightConfig
from sil.wire.link import Link

from .mavgen import by_id, frame, messages, senders

TYPES = by_id(M.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS, M.MAVLINK_MSG_ID_HEARTBEAT,
              M.MAVLINK_MSG_ID_COMMAND_LONG, M.MAVLINK_MSG_ID_PING)
FUZZ = settings(max_examples=200, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])

AUTOPILOT = ("127.0.0.1", 45001)
SUPERVISOR = ("127.0.0.1", 45002)
STRANGER = ("127.0.0.1", 45003)
anyone = st.sampled_from([AUTOPILOT, SUPERVISOR, STRANGER])


@pytest.fixture(scope="module")
def server():
    cfg = FlightConfig(autopilot=AUTOPILOT, control=SUPERVISOR, paused=True)
    with FlightServer(cfg) as s:
        # replies go to addresses nobody reads: a sink keeps the kernel quiet
        with Link("sink") as sink:
            s.gcs = []
            yield s, sink


def feed(s: FlightServer, msg, src, addr) -> None:
    for m in s.link.decode_datagram(frame(msg, src)):
        s.dispatch(m, addr)


@FUZZ
@given(script=st.lists(st.tuples(st.one_of(*[messages(c) for c in TYPES]), senders(), anyone),
                       min_size=1, max_size=25))
def test_no_frame_makes_the_flight_raise(server, script):
    s, _ = server
    for msg, src, addr in script:
        s._sent_usec = max(s._sent_usec, 0)
        feed(s, msg, src, addr)
    assert all(math.isfinite(u) for u in s._held)  # a bad channel never reaches the model
    s.stats()


@FUZZ
@given(script=st.lists(st.tuples(st.one_of(*[messages(c) for c in TYPES]), senders()), min_size=1, max_size=25))
def test_strangers_neither_pause_nor_fly_it(server, script):
    s, _ = server
    paused, held, applied = s.paused, s._held, s._applied_usec
    for msg, src in script:
        feed(s, msg, src, STRANGER)
    assert (s.paused, s._held, s._applied_usec) == (paused, held, applied)
