"""The control law flying the real JSBSim quadplane in-process (no sockets).

For fast, deterministic tests of the whole law; the SIL tests
(``test_flight_sil.py``) fly the same law in its own process over UDP.
States cross a real MAVLink encode/decode, so they carry the wire's
quantisation exactly as in the SIL.
"""

from __future__ import annotations

import numpy as np

from autopilot.config import build_config
from autopilot.control import Autopilot
from autopilot.mission import MissionRunner
from kernel.telemetry import CTRL_FIELDS, FlightMode
from sil.fdm import FlightModel, InitialCondition, Wind
from sil.sensors import SensorModel, SensorSpec
from sil.wire.messages import SensorSample, StateSample


class InProcessFlight:
    def __init__(self, params: dict | None = None, ic: InitialCondition = InitialCondition("ground"),
                 wind: Wind = Wind(), rate_hz: float = 100.0, physics_hz: float = 400.0,
                 sensors: SensorSpec | None = None, seed: int = 0) -> None:
        self.model = FlightModel(physics_rate_hz=physics_hz)
        self.model.reset(ic, wind, seed)
        # with a sensor spec, HIL_SENSOR readings go to the law (its estimator, AHRS_SRC 1)
        self.sensors = None if sensors is None else SensorModel(
            sensors, np.random.default_rng(seed), dt=1.0 / rate_hz)
        self.ap = Autopilot(build_config(params or {}), 1.0 / rate_hz)
        self.runner = MissionRunner(self.ap)
        self.rate_hz = rate_hz
        self.substeps = int(round(physics_hz / rate_hz))
        self.k = 0
        self.ctrl: list[list[float]] = []
        self.truth: list[tuple[float, ...]] = []
        self.events: list[tuple[float, int, str]] = []
        self.outbox: list = []

    def step(self) -> None:
        s = self.model.state()
        t_us = round(self.k * 1e6 / self.rate_hz)
        sample = StateSample.decode(StateSample.from_vehicle_state(s, t_us).encode())
        reading = None
        if self.sensors is not None:
            reading = SensorSample.decode(SensorSample(*self.sensors.fields(s, t_us)).encode())
        u = self.ap.step(sample) if reading is None else self.ap.step(sample, reading)
        self.runner.step(self.ap.nav.t)
        controls = list(u) if self.ap.modes.armed else [0.0] * 5 + list(u[5:])
        self.model.set_controls(controls)
        self.model.run(self.substeps)
        self.k += 1
        self.ctrl.append(list(self.ap.ctrl[: len(CTRL_FIELDS)]))
        self.truth.append((s.north_m, s.east_m, s.alt_agl_m, s.vn, s.ve))
        for sev, text in self.ap.modes.events:
            self.events.append((sample.time_s, sev, text))
        self.ap.modes.events.clear()
        self.outbox += self.runner.outbox
        self.runner.outbox.clear()

    def run(self, seconds: float, until=None) -> bool:
        for _ in range(int(round(seconds * self.rate_hz))):
            self.step()
            if until is not None and until(self):
                return True
        return until is None

    def command(self, cmd: int, *p: float):
        params = tuple(float(x) for x in (list(p) + [0.0] * (7 - len(p))))
        return self.ap.command(cmd, params)

    @property
    def mode(self) -> FlightMode:
        return self.ap.modes.mode

    def series(self, start: int = 0) -> dict[str, np.ndarray]:
        a = np.array(self.ctrl[start:])
        return {name: a[:, i] for i, name in enumerate(CTRL_FIELDS)}
