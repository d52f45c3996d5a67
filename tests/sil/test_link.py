"""The Link over real loopback UDP sockets."""

import socket

import pytest

from sil.errors import ConfigError, LinkError
from sil.link import Link, parse_endpoint
from sil.mavlink import mavlink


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
