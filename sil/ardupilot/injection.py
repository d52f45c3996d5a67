"""Test signals injected on the physics side of ArduPilot's JSON link.

ArduPlane's SystemID runs only in its VTOL modes (QSTABILIZE, QHOVER,
QLOITER); in the transition and in fixed-wing flight a flight test must
excite the airframe from outside the firmware. The JSON backend does it
where the firmware's outputs meet the physics: a waveform is *added* to the
actuator commands derived from ArduPilot's PWM (:class:`sil.ardupilot.servos.
ServoMap`), each channel with its own gain (the surfaces, or the four lift
motors with the signs of ArduPilot's roll or pitch mixer factors), and the
sum, clipped to each channel's range, is what JSBSim flies. The firmware
sees only the airframe's response: its loops stay closed around it, as they
would in a real flight test with a signal injected at the servos.

The waveform comes as samples (a ``.npy`` file of float64, one per
``1 / rate_hz`` s) from whoever plans the test: the session writes the one
its planner made (qpsil's :mod:`sysid.signals`, the paper's sweep and
doublets), so the backend needs no signal code of its own.

Control: a UDP socket of its own on 127.0.0.1 (ephemeral port, in the
flight's port file as ``control``) takes one JSON object per datagram and
answers the sender with one:

==========================================  =================================================
request                                     reply
==========================================  =================================================
``{"op": "inject", "id": N, "path": P,      ``{"id": N, "ok": true, "t_start": s,
"rate_hz": R, "gains": {CH: g, ...},        "t_end": s}``: the waveform starts at the first
"delay_s": D}``                             physics step at or after now + D (simulated s)
``{"op": "stop", "id": N}``                 ``{"id": N, "ok": true}``: any injection ends now
``{"op": "status", "id": N}``               ``{"id": N, "ok": true, "t": s, "active": N|null}``
==========================================  =================================================

Anything else (not JSON, an unknown op, a bad channel name, a file that is
not a finite 1-D array) is answered ``{"ok": false, "error": "..."}`` and
changes nothing. One injection runs at a time; a new one replaces it.

Each physics step of an injection is logged with the frame (the flight
process's json tap: a third line after the servo frame and the state,
``{"inject": N, "value": v, "u": [8 applied commands]}``), so the log holds
the injected signal and the commands the airframe flew.
"""

from __future__ import annotations

import json
import math
import socket
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from kernel import channels

_LO, _HI = channels.LOWER, channels.UPPER  # each channel's range (motors 0..1, surfaces -1..1)
MAX_SAMPLES = 2_000_000  # an hour at 600 Hz: a bound on what a request may load


@dataclass(frozen=True)
class Injection:
    """One scheduled injection: ``samples`` every ``1/rate_hz`` s from
    ``t_start`` (simulated s), times ``gains`` per channel index."""

    ident: int
    samples: np.ndarray
    rate_hz: float
    gains: tuple[tuple[int, float], ...]
    t_start: float

    @property
    def t_end(self) -> float:
        return self.t_start + len(self.samples) / self.rate_hz

    def value(self, t: float) -> float | None:
        """The waveform at simulated time ``t`` (zero-order hold), None outside it."""
        k = int(math.floor((t - self.t_start) * self.rate_hz + 1e-9))
        if k < 0 or k >= len(self.samples):
            return None
        return float(self.samples[k])


class InjectionError(ValueError):
    """A control request that cannot be served (its reply says why)."""


def parse_request(data: bytes, now_s: float) -> tuple[dict[str, Any], Injection | None, bool]:
    """(the request, an injection to start, whether to stop) of one datagram;
    InjectionError for anything unusable."""
    try:
        req = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, ValueError):
        raise InjectionError("not a JSON object") from None
    if not isinstance(req, dict):
        raise InjectionError("not a JSON object")
    op = req.get("op")
    if op == "stop":
        return req, None, True
    if op == "status":
        return req, None, False
    if op != "inject":
        raise InjectionError(f"unknown op {op!r} (inject, stop, status)")
    ident = req.get("id")
    if isinstance(ident, bool) or not isinstance(ident, int):
        raise InjectionError("inject needs an integer id")
    rate = req.get("rate_hz")
    delay = req.get("delay_s", 0.0)
    for name, v in (("rate_hz", rate), ("delay_s", delay)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
            raise InjectionError(f"inject: {name} must be a finite number >= 0, got {v!r}")
    if not rate:
        raise InjectionError("inject: rate_hz must be > 0")
    gains_in = req.get("gains")
    if not isinstance(gains_in, dict) or not gains_in:
        raise InjectionError("inject: gains must be an object {channel name: gain}")
    gains = []
    for name, g in gains_in.items():
        if name not in channels.NAMES:
            raise InjectionError(f"inject: unknown channel {name!r} (channels: {', '.join(channels.NAMES)})")
        if isinstance(g, bool) or not isinstance(g, (int, float)) or not math.isfinite(g):
            raise InjectionError(f"inject: gain of {name} must be a finite number, got {g!r}")
        gains.append((channels.NAMES.index(name), float(g)))
    path = req.get("path")
    if not isinstance(path, str):
        raise InjectionError("inject needs the path of the waveform (.npy)")
    try:
        samples = np.load(Path(path), allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise InjectionError(f"inject: cannot read {path}: {exc}") from None
    if samples.ndim != 1 or not 0 < len(samples) <= MAX_SAMPLES or not np.issubdtype(samples.dtype, np.number):
        raise InjectionError(f"inject: {path} must hold a 1-D numeric array of 1..{MAX_SAMPLES} samples")
    samples = samples.astype(float)
    if not np.isfinite(samples).all():
        raise InjectionError(f"inject: {path} holds non-finite samples")
    return req, Injection(ident, samples, float(rate), tuple(gains), now_s + float(delay)), False


class Injector:
    """The backend's injection state and its control socket (module doc)."""

    def __init__(self, host: str = "127.0.0.1") -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind((host, 0))
        sock.setblocking(False)
        self.sock = sock
        self.address = sock.getsockname()
        self.active: Injection | None = None
        self.requests = 0
        self.refused = 0
        self.steps = 0

    def poll(self, now_s: float) -> None:
        """Serve every pending control request (non-blocking)."""
        while True:
            try:
                data, addr = self.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            self.requests += 1
            reply: dict[str, Any]
            try:
                req, inj, stop = parse_request(data, now_s)
            except InjectionError as exc:
                self.refused += 1
                reply = {"ok": False, "error": str(exc)}
            else:
                reply = {"id": req.get("id"), "ok": True}
                if stop:
                    self.active = None
                elif inj is not None:
                    self.active = inj
                    reply.update(t_start=inj.t_start, t_end=inj.t_end)
                else:
                    reply.update(t=now_s, active=self.active.ident if self.active else None)
            try:
                self.sock.sendto(json.dumps(reply).encode(), addr)
            except OSError:
                pass

    def apply(self, u: list[float], t: float) -> bytes:
        """Add the active waveform at simulated time ``t`` to the commands
        ``u`` (in place, clipped to each channel's range); the log line for
        the step (b"" when nothing is injected)."""
        inj = self.active
        if inj is None:
            return b""
        v = inj.value(t)
        if v is None:
            if t >= inj.t_end:
                self.active = None
            return b""
        for c, g in inj.gains:
            x = u[c] + g * v
            u[c] = _LO[c] if x < _LO[c] else (_HI[c] if x > _HI[c] else x)
        self.steps += 1
        return ('{"inject":%d,"value":%.9g,"u":[%s]}\n' % (inj.ident, v, ",".join("%.9g" % x for x in u))).encode()

    def stats(self) -> dict[str, Any]:
        return {"requests": self.requests, "refused": self.refused, "steps": self.steps}

    def close(self) -> None:
        self.sock.close()


__all__ = ["Injection", "InjectionError", "Injector", "parse_request"]
