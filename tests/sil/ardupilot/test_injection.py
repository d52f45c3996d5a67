"""Physics-side test signals: the control requests, the arithmetic, and the
real flight process adding a waveform to ArduPilot's commands over UDP,
logged through the json tap."""

import json
import socket

import numpy as np
import pytest

from kernel import channels
from sil.ardupilot.flighttests import injection_gains, mixer_gains
from sil.ardupilot.injection import Injection, InjectionError, Injector, parse_request
from sil.log.jsonlink import INJECTION_TOPIC, SERVO_TOPIC, STATE_TOPIC, JsonLinkEncoder
from sil.wire.apjson import format_state, pack_servo
from tests.sil.ardupilot.test_backend import DISARMED, RATE, ask, backend  # noqa: F401  (the fixture)


def request(tmp_path, samples, **kw):
    path = tmp_path / f"w{len(list(tmp_path.glob('w*.npy')))}.npy"
    np.save(path, np.asarray(samples, dtype=float))
    req = {"op": "inject", "id": 1, "path": str(path), "rate_hz": 100.0, "gains": {"aileron": 1.0}}
    req.update(kw)
    return json.dumps(req).encode()


def test_requests_are_checked_before_anything_changes(tmp_path):
    req, inj, stop = parse_request(request(tmp_path, [0.1, 0.2, -0.3], delay_s=0.5), now_s=10.0)
    assert not stop and inj.t_start == 10.5 and inj.t_end == pytest.approx(10.53)
    assert (inj.value(10.49), inj.value(10.5), inj.value(10.515), inj.value(10.53)) == (None, 0.1, 0.2, None)
    assert parse_request(b'{"op": "stop", "id": 2}', 0.0)[2] is True
    for data, match in ((b"\xff", "JSON"), (b"[1]", "JSON"), (b'{"op": "fly"}', "unknown op"),
                        (request(tmp_path, [1.0], gains={"flaps": 1.0}), "unknown channel"),
                        (request(tmp_path, [1.0], rate_hz=0), "rate_hz"),
                        (request(tmp_path, [1.0], gains={"aileron": float("nan")}).replace(b"NaN", b'"x"'), "gain"),
                        (request(tmp_path, [np.nan]), "non-finite"),
                        (request(tmp_path, [[1.0, 2.0]]), "1-D"),
                        (json.dumps({"op": "inject", "id": 1, "path": str(tmp_path / "none.npy"), "rate_hz": 1,
                                     "gains": {"aileron": 1}}).encode(), "cannot read")):
        with pytest.raises(InjectionError, match=match):
            parse_request(data, 0.0)


def test_apply_adds_each_gain_and_clips_to_the_channel_range():
    inj = Injector()
    try:
        inj.active = Injection(3, np.array([0.5, -0.5]), 10.0, ((channels.AILERON, 1.0), (channels.MOTOR_FR, -1.0)),
                               0.0)
        u = [0.7, 0.7, 0.7, 0.7, 0.5, 0.8, 0.0, 0.0]
        line = inj.apply(u, 0.05)
        assert u[channels.AILERON] == 1.0 and u[channels.MOTOR_FR] == pytest.approx(0.2)  # clipped; minus gain
        got = json.loads(line)
        assert got["inject"] == 3 and got["value"] == 0.5 and got["u"] == pytest.approx(u)
        assert inj.apply([0.0] * 8, 0.2) == b"" and inj.active is None  # past its end: done
    finally:
        inj.close()


def test_mixer_gains_follow_ardupilots_factors_and_thrust_curve():
    p = {"Q_M_SPIN_MIN": 0.15, "Q_M_SPIN_MAX": 0.95, "Q_M_THST_EXPO": 0.7, "Q_M_THST_HOVER": 0.54}
    g = mixer_gains("roll", p)
    slope = 0.8 / np.sqrt(0.3 ** 2 + 4 * 0.7 * 0.54)
    assert g["motor_rl"] == g["motor_fl"] == pytest.approx(0.5 * slope) and g["motor_fr"] == -g["motor_fl"]
    gp = mixer_gains("pitch", p)
    assert gp["motor_fr"] > 0 and gp["motor_fl"] > 0 and gp["motor_rl"] < 0 and gp["motor_rr"] < 0
    assert injection_gains("pitch", "surface", p) == {"elevator": 1.0}
    with pytest.raises(ValueError):
        injection_gains("roll", "rudder", p)


def test_the_tap_logs_the_injected_signal_and_the_commands_flown():
    enc = JsonLinkEncoder()
    reply = format_state(0.5, (0, 0, 0), (0, 0, -9.8), (0, 0, -0.14), (0, 0, 0), (1, 0, 0, 0), 0.0)
    line = b'{"inject":4,"value":0.25,"u":[0,0,0,0,0,0.25,0,0]}\n'
    enc.datagram(pack_servo(1, DISARMED) + reply)
    recs = enc.datagram(pack_servo(2, DISARMED) + reply + line)
    assert [r.codec.topic for r in recs] == [SERVO_TOPIC, INJECTION_TOPIC, STATE_TOPIC]
    d = json.loads(recs[1].data)
    assert d["inject"] == 4 and d["u"][5] == 0.25 and recs[1].time_ns == recs[0].time_ns == 500_000_000
    assert enc.datagram(pack_servo(3, DISARMED) + reply + b"junk\n")[0].codec.topic == SERVO_TOPIC
    assert enc.bad == 1


@pytest.mark.sil
def test_the_flight_process_flies_the_injection_over_its_control_socket(backend, tmp_path):  # noqa: F811
    proc, sock, addr, stats, tap = backend
    ports = json.loads((tmp_path / "ports.json").read_text())
    control = ports["control"].split(":")[1:]
    ctl = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    ctl.settimeout(2.0)
    hover = [1700] * 4 + [1000, 1500, 1500, 1500]
    ask(sock, addr, pack_servo(0, DISARMED, frame_rate=RATE))  # ArduPilot drives its outputs: live
    for n in range(1, 3):
        ask(sock, addr, pack_servo(n, hover, frame_rate=RATE))
    ctl.sendto(b'{"op": "fly"}', (control[0], int(control[1])))
    refused = json.loads(ctl.recv(4096))
    assert refused["ok"] is False and "unknown op" in refused["error"]
    ctl.sendto(request(tmp_path, np.full(60, 0.5), rate_hz=RATE, delay_s=0.0), (control[0], int(control[1])))
    n, reply = 3, None
    while reply is None:  # the socket is polled every few frames
        ask(sock, addr, pack_servo(n, hover, frame_rate=RATE))
        n += 1
        try:
            reply = json.loads(ctl.recv(4096, socket.MSG_DONTWAIT))
        except BlockingIOError:
            pass
    assert reply["ok"] and reply["id"] == 1 and reply["t_end"] - reply["t_start"] == pytest.approx(0.1)
    lines = []
    tap.settimeout(0.5)
    for _ in range(80):
        ask(sock, addr, pack_servo(n, hover, frame_rate=RATE))
        n += 1
    try:
        while True:
            d = tap.recv(4096)
            if b'"inject"' in d:
                lines.append(json.loads(d[d.index(b'{"inject"'):].split(b"\n")[0]))
    except socket.timeout:
        pass
    assert 50 <= len(lines) <= 60 and all(x["value"] == 0.5 and x["u"][channels.AILERON] == 0.5 for x in lines)
    ctl.close()
