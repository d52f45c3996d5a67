"""A SIL rig for tests: the real flight process and the real autopilot
process as children, talking MAVLink over loopback UDP, plus a ground
station :class:`sil.wire.link.Link` that uploads missions and records telemetry.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from kernel.dialect import mavlink as M
from kernel.telemetry import CTRL_FIELDS, ctrl_index
from sil.mission import MissionItem, scenario_items
from sil.scenario import parse_scenario
from sil.wire.link import Link, format_endpoint, parse_endpoint

REPO = Path(__file__).resolve().parents[2]

_WATCH = (M.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY, M.MAVLINK_MSG_ID_STATUSTEXT, M.MAVLINK_MSG_ID_HEARTBEAT,
          M.MAVLINK_MSG_ID_COMMAND_ACK, M.MAVLINK_MSG_ID_MISSION_ACK, M.MAVLINK_MSG_ID_MISSION_REQUEST_INT,
          M.MAVLINK_MSG_ID_MISSION_ITEM_REACHED, M.MAVLINK_MSG_ID_MISSION_CURRENT,
          M.MAVLINK_MSG_ID_PARAM_VALUE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)


class TextJoiner:
    """Reassembles chunked STATUSTEXT (MAVLink 2: ``id`` != 0, ``chunk_seq``
    0, 1, ...; a chunk shorter than 50 characters ends the text)."""

    def __init__(self) -> None:
        self._parts: dict[int, list[str]] = {}

    def feed(self, msg) -> str | None:
        text = msg.text.decode(errors="replace") if isinstance(msg.text, bytes) else msg.text
        text = text.rstrip("\0")
        if not msg.id:
            return text
        parts = self._parts.setdefault(msg.id, [])
        parts.append(text)
        if len(text) < 50:
            del self._parts[msg.id]
            return "".join(parts)
        return None


class Expecting:
    """``expect(pred)``: the first message not yet expected that matches,
    from a backlog filled by ``_fetch(timeout)`` (so a reply that arrived in
    the same datagram as the one waited for is not lost)."""

    pending: list

    def _fetch(self, timeout: float) -> list:  # pragma: no cover - overridden
        raise NotImplementedError

    def expect(self, pred, timeout: float = 5.0):
        end = time.monotonic() + timeout
        while True:
            for i, m in enumerate(self.pending):
                if pred(m):
                    del self.pending[: i + 1]
                    return m
            self.pending.clear()
            if time.monotonic() >= end:
                return None
            self.pending += self._fetch(0.05)


def _wait_file(path: Path, proc: subprocess.Popen, timeout: float = 30.0) -> dict:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if proc.poll() is not None:
            raise RuntimeError(f"{path.name}: process exited with {proc.returncode}")
        try:
            return json.loads(path.read_text())
        except (FileNotFoundError, json.JSONDecodeError):
            time.sleep(0.02)
    raise TimeoutError(f"no port file {path}")


@dataclass
class Record:
    """Telemetry collected by the ground station."""

    ctrl: list[list[float]] = field(default_factory=list)
    ctrl_t: list[float] = field(default_factory=list)
    texts: list[tuple[float, int, str]] = field(default_factory=list)
    reached: list[tuple[float, int]] = field(default_factory=list)
    heartbeats: list = field(default_factory=list)
    other: list = field(default_factory=list)

    @property
    def t(self) -> float:
        return self.ctrl_t[-1] if self.ctrl_t else 0.0

    def arrays(self) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        a = np.array(self.ctrl)
        return np.array(self.ctrl_t), {n: a[:, i] for i, n in enumerate(CTRL_FIELDS)}


class SilRig(Expecting):
    """``python -m sil.flight`` + ``python -m autopilot`` in lockstep, paused at t = 0."""

    def __init__(self, tmp: Path, *, ic: str = "ground", params: dict | None = None,
                 flight_args: tuple[str, ...] = (), realtime_speed: float | None = None) -> None:
        self.dir = Path(tmp)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.params_path = self.dir / "params.json"
        if params:
            self.params_path.write_text(json.dumps(
                {"format": "qpsil-params", "version": 1, "params": params}))
        self.flight_log = open(self.dir / "flight.log", "w")
        self.ap_log = open(self.dir / "autopilot.log", "w")
        clock = ["--lockstep"] if realtime_speed is None else ["--realtime", "--speed", f"{realtime_speed:g}"]
        # the rig's ground station releases the paused flight, as the supervisor
        # may: the flight takes pause/continue from it (--control) and the autopilot
        self.gcs = Link("gcs", system_id=255, component_id=190, accept_ids=_WATCH)
        self.gcs.fast_decode(M.MAVLink_debug_float_array_message)
        self.flight = subprocess.Popen(
            [sys.executable, "-m", "sil.flight", "--bind", "udp:127.0.0.1:0", "--ic", ic, *clock,
             "--paused", "--control", format_endpoint(self.gcs.address), *flight_args,
             "--port-file", str(self.dir / "flight.ports"), "--stats", str(self.dir / "flight.stats.json")],
            stderr=self.flight_log, stdout=subprocess.DEVNULL, cwd=REPO)
        self.sim = _wait_file(self.dir / "flight.ports", self.flight)["sil"]
        self.flight_addr = parse_endpoint(self.sim)
        self.ap = subprocess.Popen(
            [sys.executable, "-m", "autopilot", "--sim", self.sim, "--gcs-bind", "udp:127.0.0.1:0",
             "--gcs-target", f"udp:127.0.0.1:{self.gcs.address[1]}", "--params", str(self.params_path),
             "--lockstep" if realtime_speed is None else "--realtime", "--port-file", str(self.dir / "ap.ports"), "--stats", str(self.dir / "ap.stats.json")],
            stderr=self.ap_log, stdout=subprocess.DEVNULL, cwd=REPO)
        self.ap_addr = parse_endpoint(_wait_file(self.dir / "ap.ports", self.ap)["gcs"])
        self.rec = Record()
        self.pending: list = []
        self.joiner = TextJoiner()
        self._i_mode = ctrl_index("mode")

    # -- ground station ------------------------------------------------------
    def poll(self, timeout: float = 0.05) -> list:
        out = []
        for msg in self.gcs.recv(timeout):
            kind = msg.get_type()
            if kind == "DEBUG_FLOAT_ARRAY":
                self.rec.ctrl.append(list(msg.data[: len(CTRL_FIELDS)]))
                self.rec.ctrl_t.append(msg.time_usec * 1e-6)
                continue
            if kind == "STATUSTEXT":
                text = self.joiner.feed(msg)
                if text is None:
                    continue
                msg.text = text
                self.rec.texts.append((self.rec.t, msg.severity, text))
            elif kind == "MISSION_ITEM_REACHED":
                self.rec.reached.append((self.rec.t, msg.seq))
            elif kind == "HEARTBEAT":
                self.rec.heartbeats.append(msg)
            out.append(msg)
        return out

    def _fetch(self, timeout: float) -> list:
        return self.poll(timeout)

    def command(self, cmd: int, *p: float, to=None, component: int = 1, timeout: float = 5.0):
        params = [float(x) for x in p] + [0.0] * (7 - len(p))
        self.gcs.send(M.MAVLink_command_long_message(1, component, cmd, 0, *params), to=to or self.ap_addr)
        ack = self.expect(lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd, timeout)
        if ack is None:
            raise TimeoutError(f"no COMMAND_ACK for {cmd}")
        return ack.result

    def upload(self, items: list[MissionItem]) -> int:
        self.gcs.send(M.MAVLink_mission_count_message(1, 1, len(items), 0), to=self.ap_addr)
        while True:
            msg = self.expect(lambda m: m.get_type() in ("MISSION_REQUEST_INT", "MISSION_ACK"), 5.0)
            if msg is None:
                raise TimeoutError("mission upload stalled")
            if msg.get_type() == "MISSION_ACK":
                return msg.type
            self.gcs.send(items[msg.seq].to_mavlink(msg.seq), to=self.ap_addr)

    def upload_scenario(self, toml: str) -> list[MissionItem]:
        items = scenario_items(parse_scenario(toml, "<test>"))
        assert self.upload(items) == M.MAV_MISSION_ACCEPTED
        return items

    def release(self) -> None:
        """Start the simulation (the flight was started paused)."""
        assert self.command(M.MAV_CMD_DO_PAUSE_CONTINUE, 1, to=self.flight_addr, component=25) == 0
        assert self.run_until(lambda r: bool(r.ctrl), 10.0), "no state reached the autopilot"

    def run_until(self, pred, wall_timeout: float = 120.0) -> bool:
        end = time.monotonic() + wall_timeout
        while time.monotonic() < end:
            self.poll(0.05)
            if pred(self.rec):
                return True
            if self.ap.poll() is not None:
                return pred(self.rec)
        return False

    def mode(self) -> int:
        return int(self.rec.ctrl[-1][self._i_mode]) if self.rec.ctrl else -1

    # -- end -------------------------------------------------------------------
    def stop(self) -> tuple[int, dict]:
        """SIGTERM the autopilot (then the flight); (exit code, stats)."""
        if self.ap.poll() is None:
            self.ap.terminate()
        code = self.ap.wait(10)
        if self.flight.poll() is None:
            self.flight.terminate()
            self.flight.wait(10)
        return code, self.ap_stats()

    def flight_stats(self) -> dict:
        try:
            return json.loads((self.dir / "flight.stats.json").read_text())
        except (OSError, json.JSONDecodeError):
            return {}

    def ap_stats(self) -> dict:
        try:
            return json.loads((self.dir / "ap.stats.json").read_text())
        except (OSError, json.JSONDecodeError):
            return {}

    def log_text(self) -> str:
        self.ap_log.flush()
        return (self.dir / "autopilot.log").read_text()

    def close(self) -> None:
        for p in (self.ap, self.flight):
            if p.poll() is None:
                p.kill()
                p.wait()
        self.gcs.close()
        self.flight_log.close()
        self.ap_log.close()

    def __enter__(self) -> "SilRig":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def window(t: np.ndarray, a: dict[str, np.ndarray], t0: float, t1: float) -> dict[str, np.ndarray]:
    sel = (t >= t0) & (t < t1)
    return {k: v[sel] for k, v in a.items()}


def step_metrics(t: np.ndarray, y: np.ndarray, y0: float, amp: float) -> dict[str, float]:
    """Overshoot %, rise time 10-90 % (s), peak time (s) of a step from ``y0`` by ``amp``."""
    yn = (y - y0) / amp
    i_peak = int(np.argmax(yn))

    def first(level: float) -> float:
        idx = np.nonzero(yn >= level)[0]
        return float(t[idx[0]]) if len(idx) else math.nan

    return {"overshoot_pct": 100.0 * (float(yn[i_peak]) - 1.0), "rise_s": first(0.9) - first(0.1),
            "peak_s": float(t[i_peak]), "final": float(np.mean(yn[-50:]))}
