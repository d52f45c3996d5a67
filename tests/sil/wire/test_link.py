"""The Link over real loopback UDP sockets."""

import socket

import pytest

from kernel.dialect import mavlink
from kernel.errors import ConfigError
from sil.wire.errors import LinkError
from sil.wire.link import Link, parse_endpoint


def _hb():
    return mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)


def test_round_trip_and_batching():
    with Link("a") as a, Link("b", peers=()) as b:
        a.peers.append(b.address)
        sys_msg = mavlink.MAVLink_system_time_message(123, 456)
        a.send(_hb(), sys_msg)
        msgs = b.recv(timeout=1.0)
        assert [m.get_type() for m in msgs] == ["HEARTBEAT", "SYSTEM_TIME"]
        assert msgs[1].time_unix_usec == 123
        assert msgs[0].get_srcSystem() == 1
        assert a.stats.tx_datagrams == 1 and a.stats.tx_msgs == 2
        assert b.stats.rx_msgs == 2 and b.stats.rx_bad == 0


def test_malformed_is_counted_and_dropped():
    with Link("a") as a, Link("b") as b:
        good = a.pack(_hb())
        raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        corrupt = bytearray(good)
        corrupt[-1] ^= 0xFF  # bad CRC
        for data in (b"\x00\x01garbage", bytes(corrupt), good[:7], b"junk" + good):
            raw.sendto(data, b.address)
        raw.close()
        got = []
        for _ in range(20):
            got += b.recv(timeout=0.2)
            if b.stats.rx_datagrams == 4:
                break
        assert [m.get_type() for m in got] == ["HEARTBEAT"]
        assert b.stats.rx_bad == 4
        assert b.stats.last_error


def test_unknown_message_id_is_counted():
    with Link("a") as a, Link("b") as b:
        frame = bytearray(a.pack(_hb()))
        frame[7] = 0xFF  # message id 0xFF.. not in the dialect
        frame[8] = 0xFF
        a.send_raw(bytes(frame), b.address)
        assert b.recv(timeout=1.0) == []
        assert b.stats.rx_unknown == 1


def test_learn_peers_and_tap():
    with Link("tap") as tap, Link("srv", learn_peers=True) as srv, Link("cli") as cli:
        srv.tap = tap.address
        srv.tap_rx = True
        cli.send(_hb(), to=srv.address)
        assert srv.recv(timeout=1.0)
        assert srv.peers == [cli.address]
        srv.send(_hb())
        assert cli.recv(timeout=1.0)
        tapped = []
        for _ in range(10):
            tapped += tap.recv(timeout=0.2)
            if len(tapped) == 2:
                break
        assert len(tapped) == 2  # one received, one sent


def test_port_in_use_is_one_clear_error():
    with Link("a") as a:
        with pytest.raises(LinkError, match="cannot bind udp:127.0.0.1"):
            Link("b", bind=a.address)


def test_parse_endpoint():
    assert parse_endpoint("udp:127.0.0.1:14550") == ("127.0.0.1", 14550)
    assert parse_endpoint("localhost:5") == ("localhost", 5)
    for bad in ("udp:127.0.0.1", "udp:host:port", "udp:h:70000"):
        with pytest.raises(ConfigError):
            parse_endpoint(bad)


def test_accept_ids_filters_before_decoding():
    with Link("a") as a, Link("b", accept_ids={mavlink.MAVLINK_MSG_ID_HEARTBEAT}) as b:
        a.send(_hb(), mavlink.MAVLink_system_time_message(1, 2), to=b.address)
        msgs = b.recv(timeout=1.0)
        assert [m.get_type() for m in msgs] == ["HEARTBEAT"]
        assert b.stats.rx_filtered == 1


# -- FrameCodec: the struct-level fast path must match pymavlink exactly ------

def _samples():
    """Messages covering reordered fields, arrays, strings and trailing zeros."""
    m = mavlink
    return [
        m.MAVLink_hil_state_quaternion_message(
            123456789, [0.9, 0.1, -0.2, 0.3], 0.1, -0.2, 0.3, 18587000, 1030856000, -12345,
            -1, 2, -3, 1500, 1600, -20, 30, -1000),
        m.MAVLink_hil_sensor_message(
            10000, 0.1, 0.2, -9.8, 0.01, 0.02, 0.03, 0.4, 0.0, -0.1, 1013.25, 0.5, 10.0,
            25.0, 0x1FFF, 0),
        m.MAVLink_hil_actuator_controls_message(
            20000, [0.5, 0.25, 1.0, 0.0, 0.7, -1.0, 0.1, -0.3] + [0.0] * 8, 128, 1),
        m.MAVLink_hil_actuator_controls_message(0, [0.0] * 16, 0, 0),  # all-zero payload
        m.MAVLink_statustext_message(6, b"hello", 0, 0),
        m.MAVLink_param_value_message(b"ROLL_KP", 1.5, 9, 120, 7),
        m.MAVLink_command_long_message(1, 25, 193, 0, 1.0, 0, 0, 0, 0, 0, -2.5),
        _hb(),
    ]


@pytest.mark.parametrize("msg", _samples(), ids=lambda m: m.get_type())
def test_frame_codec_matches_pymavlink(msg):
    with Link("a", component_id=25) as a:
        args = [getattr(msg, n) for n in msg.fieldnames]
        fast = a.pack_fields(type(msg), *args)
        a.mav.seq = 0  # both frames carry the same sequence number
        assert fast == a.pack(msg)
        ref = a.mav.decode(bytearray(fast))
        got = a.codec(type(msg)).decode(fast)
        assert got == ref  # type, crc, seq, ids and every field (NaN as text)
        assert got.get_header().msgId == ref.get_header().msgId
        assert got.get_srcComponent() == 25


def test_fast_decode_over_udp_and_bad_frames_counted():
    with Link("a") as a, Link("b") as b:
        b.fast_decode(mavlink.MAVLink_hil_actuator_controls_message,
                      mavlink.MAVLink_hil_state_quaternion_message)
        samples = _samples()
        frames = [a.pack(m) for m in samples]
        a.send_raw(b"".join(frames), b.address, msgs=len(frames))
        corrupt = bytearray(frames[2])
        corrupt[12] ^= 0x55  # payload byte: CRC no longer matches
        a.send_raw(bytes(corrupt), b.address)
        got = []
        for _ in range(20):
            got += b.recv(timeout=0.2)
            if b.stats.rx_datagrams == 2:
                break
        assert got == [a.mav.decode(bytearray(f)) for f in frames]
        assert b.stats.rx_bad == 1 and "CRC" in b.stats.last_error
        assert a.stats.tx_msgs == len(frames)


def test_unknown_ids_counted_as_unknown_even_when_filtered():
    with Link("a") as a, Link("b", accept_ids={mavlink.MAVLINK_MSG_ID_HEARTBEAT}) as b:
        frame = bytearray(a.pack(_hb()))
        frame[7] = frame[8] = 0xFF
        a.send_raw(bytes(frame), b.address)
        assert b.recv(timeout=1.0) == []
        assert b.stats.rx_unknown == 1 and b.stats.rx_filtered == 0


def test_host_names_resolve_once():
    with Link("a", peers=[("localhost", 9)], tap=("localhost", 10)) as a:
        assert a.peers == [("127.0.0.1", 9)] and a.tap == ("127.0.0.1", 10)
    with pytest.raises(LinkError, match="cannot resolve host 'no-such-host.invalid'"):
        Link("b", peers=[("no-such-host.invalid", 9)])


def test_sequence_numbers_advance_per_frame():
    with Link("a") as a, Link("b") as b:
        a.send(_hb(), _hb(), to=b.address)
        a.send_raw(a.pack_fields(type(_hb()), *[getattr(_hb(), n) for n in _hb().fieldnames]), b.address)
        seqs = []
        for _ in range(10):
            seqs += [m.get_seq() for m in b.recv(timeout=0.2)]
            if len(seqs) == 3:
                break
        assert seqs == [0, 1, 2]


def test_learned_peers_expire_and_make_room():
    """Ground stations that went away stop getting telemetry; a full table
    lets a new one in (the longest silent goes), the given peers stay."""
    from sil.wire import link as link_mod

    fixed = ("127.0.0.1", 9)
    with Link("srv", learn_peers=True, peers=[fixed], peer_idle_s=60.0) as srv:
        clients = [Link(f"c{i}") for i in range(link_mod._MAX_LEARNED + 2)]
        try:
            for c in clients:
                c.send(_hb(), to=srv.address)
                got = srv.recv(timeout=1.0)
                assert got
            learned = [p for p in srv.peers if p != fixed]
            assert fixed in srv.peers and len(learned) == link_mod._MAX_LEARNED
            assert clients[-1].address in learned and clients[0].address not in learned  # the oldest made room
            clients[1].send(_hb(), to=srv.address)  # heard again: stays
            assert srv.recv(timeout=1.0)
            import time as _time

            gone = srv.expire_peers(_time.monotonic() + 61.0)
            assert fixed in srv.peers and srv.peers == [fixed] and len(gone) == link_mod._MAX_LEARNED
        finally:
            for c in clients:
                c.close()
