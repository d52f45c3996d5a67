"""MAVLink 2 signing on our Link, judged by pymavlink's own implementation
(a peer's signer and verifier we did not write) and over real UDP with
pymavlink's mavutil as the other end."""

from __future__ import annotations

import os
import time

import pytest

from kernel.dialect import mavlink as M
from kernel.errors import ConfigError
from sil.wire import signing
from sil.wire.link import Link
from sil.wire.signing import Signing, key_from_text, load_key, wall_timestamp, write_key

KEY = bytes(range(32))


def _hb():
    return M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)


def _pym(key: bytes | None, *, sign: bool = False, link_id: int = 0) -> M.MAVLink:
    mav = M.MAVLink(None, srcSystem=255, srcComponent=190)
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = sign
    mav.signing.link_id = link_id
    mav.signing.timestamp = wall_timestamp()
    return mav


def test_our_signed_frames_verify_in_pymavlink_both_codecs():
    with Link("a", system_id=1, component_id=1, signing=Signing(KEY, link_id=7)) as a:
        rx = _pym(KEY)
        slow = a.pack(_hb())
        fast = a.pack_fields(M.MAVLink_attitude_message, 10, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0)
        for data in (slow, fast):
            assert data[2] & 1 and len(data) == 12 + data[1] + 13
            msg = rx.decode(bytearray(data))
            assert msg._signed and msg._link_id == 7
        assert rx.signing.goodsig_count == 2 and rx.signing.badsig_count == 0
        # pymavlink holding another key refuses them
        with pytest.raises(M.MAVError, match="Invalid signature"):
            _pym(b"\x01" * 32).decode(bytearray(slow))


def test_pymavlink_signed_frames_pass_our_link_others_are_counted():
    with Link("rx", signing=Signing(KEY)) as rx, Link("tx") as tx:
        good = _hb().pack(_pym(KEY, sign=True, link_id=3))
        wrong = _hb().pack(_pym(os.urandom(32), sign=True))
        unsigned = _hb().pack(_pym(None))
        radio = M.MAVLink_radio_status_message(1, 2, 3, 4, 5, 6, 7).pack(_pym(None))
        for data in (good, wrong, unsigned, radio, good):  # the second `good` is a replay
            tx.send_raw(data, rx.address)
        got = []
        end = time.monotonic() + 2.0
        while len(got) < 2 and time.monotonic() < end:
            got += rx.recv(0.1)
        assert sorted(m.get_type() for m in got) == ["HEARTBEAT", "RADIO_STATUS"]
        s = rx.stats
        assert (s.rx_bad_signature, s.rx_unsigned, s.rx_replayed) == (1, 1, 1)
        assert rx.signing.stats.signed_ok == 1 and rx.signing.stats.unsigned_allowed == 1


def test_replay_window_and_streams():
    s = Signing(KEY, timestamp=wall_timestamp())
    old = _pym(KEY, sign=True)
    old.signing.timestamp = wall_timestamp() - 2 * signing.NEW_STREAM_WINDOW  # recorded 2 min ago
    data = _hb().pack(old)
    assert s.check(data, 0, len(data), 0) == signing.REPLAYED
    fresh = _pym(KEY, sign=True, link_id=1)
    a, b = _hb().pack(fresh), _hb().pack(fresh)
    assert s.check(a, 0, len(a), 0) == signing.OK
    assert s.check(a, 0, len(a), 0) == signing.REPLAYED  # the same frame again
    assert s.check(b, 0, len(b), 0) == signing.OK  # the next one of the stream


def test_a_forged_future_timestamp_does_not_lock_the_stream():
    s = Signing(KEY)
    mav = _pym(KEY, sign=True)
    forged = bytearray(_hb().pack(mav))
    forged[-12:-6] = (2**47).to_bytes(6, "little")  # far future, signature now wrong
    assert s.check(bytes(forged), 0, len(forged), 0) == signing.BAD
    real = _hb().pack(mav)
    assert s.check(real, 0, len(real), 0) == signing.OK


def test_mavutil_peer_over_udp(tmp_path):
    """pymavlink's mavutil, set up with the same passphrase MAVProxy would
    hash, talks to our signed link both ways; a mavutil without the key is
    not heard."""
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil

    key = key_from_text("swordfish42")
    with Link("ap", system_id=1, component_id=1, learn_peers=True, signing=Signing(key)) as ap:
        conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{ap.address[1]}", source_system=255,
                                          source_component=190, dialect="common")
        stranger = mavutil.mavlink_connection(f"udpout:127.0.0.1:{ap.address[1]}", source_system=255,
                                              source_component=191, dialect="common")
        try:
            conn.setup_signing(key, sign_outgoing=True)
            conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            stranger.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            got = []
            end = time.monotonic() + 3.0
            while not got and time.monotonic() < end:
                got = ap.recv(0.1)
            assert [(m.get_srcSystem(), m.get_srcComponent()) for m in got] == [(255, 190)]
            assert ap.stats.rx_unsigned == 1 and len(ap.peers) == 1  # only the key holder is learned
            ap.send(M.MAVLink_heartbeat_message(22, 0, 0, 0, 4, 3))
            m = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=3.0)
            assert m is not None and m.get_srcSystem() == 1
            assert conn.mav.signing.goodsig_count >= 1 and conn.mav.signing.badsig_count == 0
        finally:
            conn.close()
            stranger.close()


def test_key_files(tmp_path):
    p = write_key(tmp_path / "k", KEY)
    assert oct(p.stat().st_mode & 0o777) == "0o600" and load_key(p) == KEY
    phrase = tmp_path / "phrase"
    phrase.write_text("swordfish42\n")
    phrase.chmod(0o600)
    import hashlib

    assert load_key(phrase) == hashlib.sha256(b"swordfish42").digest()  # MAVProxy's passphrase_to_key
    raw = tmp_path / "raw"
    raw.write_bytes(b"\xff" * 32)
    raw.chmod(0o600)
    assert load_key(raw) == b"\xff" * 32
    open_ = tmp_path / "open"
    open_.write_text("swordfish42")
    open_.chmod(0o644)
    for path, words in ((open_, "readable by others"), (tmp_path / "missing", "cannot read"),
                        (tmp_path, "not a regular file")):
        with pytest.raises(ConfigError, match=words) as exc:
            load_key(path)
        assert str(exc.value).startswith("--signing-key ") and "\n" not in str(exc.value)
    empty = tmp_path / "empty"
    empty.write_text("\n")
    empty.chmod(0o600)
    with pytest.raises(ConfigError, match="empty"):
        load_key(empty)
