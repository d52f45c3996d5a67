"""The flight tests an ArduPilot session flies beyond the basic mission
(:class:`FlightTests`, a part of :class:`sil.ardupilot.session.ArduPilotSession`).

Three regimes, as qpsil's own autopilot flies them:

* **quad** (hover). Steps: QSTABILIZE, the stick at the demand (the session's
  ``_test``). Sweeps: ArduPilot's own SystemID in QHOVER (aux function 184
  by ``MAV_CMD_DO_AUX_FUNCTION``; ``SID_AXIS`` 10/11 = MIX_ROLL/MIX_PITCH for
  an ``output`` injection, the mixer, ``SID_MAGNITUDE`` its amplitude in
  mixer units; 1/2 = INPUT_ROLL/PITCH for a ``setpoint`` one, the
  magnitude in degrees; ``SID_T_REC`` the test's duration and
  ``SID_F_START_HZ``, ``SID_F_STOP_HZ``, ``SID_T_FADE_IN/OUT`` as set in the
  scenario's ``[params]``). Doublets: on the physics side (below), on the
  lift motors with ArduPilot's mixer factors.
* **transition** (held): ``transition`` with ``hold_airspeed_mps`` flies
  FBWA from the hover with the throttle stick on a slow airspeed loop
  until the airspeed holds; below ``AIRSPEED_MIN`` ArduPlane stays in its
  transition's airspeed wait (TRANSITION_AIRSPEED_WAIT: the lift motors
  hold the height, its fixed-wing angle loop drives both the surfaces' and
  the lift motors' rate loops). Tests fly with the throttle stick frozen.
* **fw**: after a full transition, CRUISE holds height and airspeed between
  tests; each test flies FBWA with the throttle stick at the throttle CRUISE
  had (the paper's fixed-wing sweeps hold the throttle).

In transition and fixed-wing flight (and for hover doublets) SystemID does
not run: sweeps and doublets are injected on the physics side of the JSON
link (:mod:`sil.ardupilot.injection`). The session asks its planner for the
samples (:class:`Planner`: ``waveform(index, step, regime, rate_hz)`` ->
``(samples, target)``, ``target`` ``"surface"`` (aileron or elevator, +-1 =
full travel) or ``"mixer"`` (the four lift motors with ArduPilot's roll or
pitch factors +-0.5, in ArduPilot's thrust units through its thrust curve at
hover)), writes them beside the log and has the flight process add them to
the commands from the PWM. Steps in transition and fixed-wing flight: FBWA,
the roll stick at ``demand / ROLL_LIMIT_DEG``, the pitch stick at ``demand /
PTCH_LIM_MAX_DEG`` (up) or ``PTCH_LIM_MIN_DEG`` (down).

Tuning programs ArduPilot documents, flown as a session hook
(``after_step``): :meth:`FlightTests.qautotune` (mode QAUTOTUNE from QLOITER,
``Q_AUTOTUNE_AXES``; on success it lands in QAUTOTUNE and disarms there,
which saves the gains) and :meth:`FlightTests.quiktune` (AP_Quicktune, aux
function 181: tune in QLOITER, then save).

Every test goes into the session metadata (``ardupilot_tests``): mode,
axis, signal, how it was flown, its window in simulated seconds.
"""

from __future__ import annotations

import asyncio
import json
import math
import socket
import time
from pathlib import Path
from typing import Any, Awaitable, Callable, Mapping, Protocol

import numpy as np

from kernel import channels
from kernel.dialect import mavlink
from sil.scenario import Step
from sil.supervisor import SessionFailed
from sil.wire.params import param_id_text

from .plane import MODES, STICK_TRIM, Sticks

MAV_CMD_DO_AUX_FUNCTION = 218  # ardupilotmega dialect (not in common)
AUX_SYSTEMID = 184  # RCx_OPTION / MAV_CMD_DO_AUX_FUNCTION: SystemID (ArduPlane's SystemID page)
AUX_QUICKTUNE = 181  # RCx_OPTION / MAV_CMD_DO_AUX_FUNCTION: QUICKTUNE (ArduPlane's VTOL QuickTune page)
SWITCH_LOW, SWITCH_MID, SWITCH_HIGH = 0, 1, 2  # MAV_CMD_DO_AUX_FUNCTION switch positions
#: SID_AXIS values (ArduPlane systemid.cpp) by (axis, injection).
SID_AXIS = {("roll", "setpoint"): 1, ("pitch", "setpoint"): 2, ("roll", "output"): 10, ("pitch", "output"): 11}
SID_PARAMS = ("SID_F_START_HZ", "SID_F_STOP_HZ", "SID_T_FADE_IN", "SID_T_FADE_OUT")
AUTOTUNE_AXES = {"roll": 1, "pitch": 2, "yaw": 4}
LEAD_IN_S = 1.0
DOUBLET_SETTLE_S = 1.0
FBWA_SETTLE_S = 3.0  # FBWA after CRUISE, before a test's lead-in
#: The airspeed loop of a held transition (throttle stick us, m/s, s), and when it is held.
HOLD_BASE_US, HOLD_KP_US, HOLD_KI_US, HOLD_I_BAND_MPS = 1450.0, 40.0, 15.0, 4.0
HOLD_MARGIN_MPS = 1.5
HOLD_TOL_MPS, HOLD_FOR_S = 0.5, 5.0
HOLD_TRACE = False


class Planner(Protocol):
    """Who plans the test signals of a session (qpsil's :mod:`qpsil.apcollect`)."""

    def waveform(self, index: int, step: Step, regime: str, rate_hz: float) -> tuple[np.ndarray, str] | None:
        """The samples (at ``rate_hz``) and target (``surface`` | ``mixer``) of a
        physics-side test, or None."""

    def systemid(self, index: int, step: Step) -> Mapping[str, float]:
        """SystemID's settings of a hover sweep (SID_F_START_HZ, SID_F_STOP_HZ,
        SID_T_FADE_IN, SID_T_FADE_OUT); those left out keep the vehicle's."""


def mixer_gains(axis: str, params: Mapping[str, float]) -> dict[str, float]:
    """Per-motor command per unit of ArduPilot's roll or pitch mixer input at
    hover: its factor (+-0.5, AP_MotorsMatrix quad X, the signs of
    :data:`kernel.channels.ROLL_SIGN`/``PITCH_SIGN``) times the slope of its
    thrust curve there (d command / d thrust, AP_Motors_Thrust_Linearization)."""
    smin, smax = float(params.get("Q_M_SPIN_MIN", 0.15)), float(params.get("Q_M_SPIN_MAX", 0.95))
    e = min(1.0, max(0.0, float(params.get("Q_M_THST_EXPO", 0.65))))
    hover = float(params.get("Q_M_THST_HOVER", 0.35))
    slope = 1.0 if e == 0.0 else 1.0 / math.sqrt((1.0 - e) ** 2 + 4.0 * e * hover)
    k = (smax - smin) * slope
    signs = channels.ROLL_SIGN if axis == "roll" else channels.PITCH_SIGN
    return {channels.NAMES[c]: 0.5 * s * k for c, s in zip(channels.MOTORS, signs)}


def injection_gains(axis: str, target: str, params: Mapping[str, float]) -> dict[str, float]:
    """Channel gains of a physics-side injection on ``target`` (module doc)."""
    if target == "surface":
        return {"aileron" if axis == "roll" else "elevator": 1.0}
    if target == "mixer":
        return mixer_gains(axis, params)
    raise ValueError(f"injection target {target!r}: surface or mixer")


class Control:
    """The flight process's injection control socket, from the session's side."""

    def __init__(self, address: tuple[str, int]) -> None:
        self.address = address
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.next_id = 1

    async def request(self, req: dict[str, Any], timeout_s: float = 5.0) -> dict[str, Any]:
        ident = self.next_id
        self.next_id += 1
        req = {**req, "id": ident}
        deadline = time.monotonic() + timeout_s
        resend = 0.0
        while time.monotonic() < deadline:
            if time.monotonic() >= resend:
                self.sock.sendto(json.dumps(req).encode(), self.address)
                resend = time.monotonic() + 1.0
            try:
                data, _ = self.sock.recvfrom(65536)
            except BlockingIOError:
                await asyncio.sleep(0.01)
                continue
            reply = json.loads(data)
            if reply.get("id") == ident or not reply.get("ok", True):
                if not reply.get("ok"):
                    raise SessionFailed(f"the flight process refused an injection: {reply.get('error')}")
                return reply
        raise SessionFailed(f"the flight process did not answer an injection request within {timeout_s:g} s")

    def close(self) -> None:
        self.sock.close()


class FlightTests:
    """Flight tests and tuning programs of an ArduPilot session (module doc).
    Mixed into :class:`sil.ardupilot.session.ArduPilotSession`, whose state
    (sticks, modes, messages, the metadata's ``tests``) it uses."""

    # the session's state these tests use and set
    regime: str
    control: Control | None
    planner: Planner | None
    throttle: float
    hold_stick: int | None
    hold_target: float
    hold_i: float
    rc: list[int]
    rc_echo: list[tuple[float, int, int]]
    mode: int | None
    armed: bool
    texts: list[tuple[float, str]]
    tests: list[dict[str, Any]]
    tuning_runs: list[dict[str, Any]]
    params: dict[str, float]
    sticks: Sticks
    sim_time: float
    sim_rate_hz: float
    airspeed: float
    height: float
    vz: float
    out: Path

    # -- what the session provides ---------------------------------------------
    async def _set_mode(self, name: str) -> None: ...  # noqa: E704
    async def _sim_sleep(self, seconds: float, what: str) -> None: ...  # noqa: E704
    async def _until(self, pred: Callable[[], bool], sim_timeout: float, what: str) -> None: ...  # noqa: E704
    async def _command(self, cmd: int, *params: float, tries: int = 5) -> int: ...  # noqa: E704
    async def _set_params(self, params: dict[str, float]) -> None: ...  # noqa: E704
    async def _test(self, step: Step, what: str) -> None: ...  # noqa: E704
    async def _reply(self, pred: Callable[[Any], bool], timeout_s: float) -> Any: ...  # noqa: E704
    def _send(self, msg: Any) -> None: ...  # noqa: E704
    def _last_text(self) -> str: ...  # noqa: E704

    # -- dispatch ----------------------------------------------------------------
    async def _flight_test(self, i: int, step: Step, what: str) -> None:
        """One ``test`` step in the current regime."""
        if step.signal == "step":
            if self.regime == "quad":
                await self._test(step, what)
            else:
                await self._fbwa_step(step, what)
        elif step.signal == "doublet" and step.injection == "setpoint":
            await self._stick_doublet(step, what)
        elif self.regime == "quad" and step.signal == "sweep":
            await self._systemid(i, step, what)
        else:
            await self._injected(i, step, what)

    # -- hover: ArduPilot's SystemID ---------------------------------------------
    async def _systemid(self, i: int, step: Step, what: str) -> None:
        axis, inj = step.axis or "roll", step.injection or "output"
        code = SID_AXIS[(axis, inj)]
        magnitude = float(step.amplitude or 0.0)
        if inj == "setpoint":
            magnitude = math.degrees(magnitude)
        duration = float(step.duration_s or 20.0)
        self.rc = [1500, 1500, 1500, 1500]
        if self.mode != MODES["QHOVER"]:
            await self._set_mode("QHOVER")
        await self._set_params({"SID_AXIS": float(code)})
        extra = dict(self.planner.systemid(i, step)) if self.planner is not None else {}
        await self._set_params({"SID_MAGNITUDE": magnitude, "SID_T_REC": duration, **extra})
        await self._sim_sleep(LEAD_IN_S, what)
        n = len(self.texts)
        result = await self._command(MAV_CMD_DO_AUX_FUNCTION, AUX_SYSTEMID, SWITCH_HIGH)
        if result != mavlink.MAV_RESULT_ACCEPTED:
            raise SessionFailed(f"{what}: ArduPilot refused SystemID (aux function {AUX_SYSTEMID}, "
                                f"MAV_RESULT {result}): {self._last_text()}")
        texts = self.texts
        await self._until(lambda: any(x.startswith("SystemID Starting") for _, x in texts[n:]), 5.0, what)
        t_start = next(t for t, x in texts[n:] if x.startswith("SystemID Starting"))
        await self._until(lambda: any(x == "SystemID stopped" for _, x in texts[n:]), duration + 10.0, what)
        t_end = next(t for t, x in texts[n:] if x == "SystemID stopped")
        await self._command(MAV_CMD_DO_AUX_FUNCTION, AUX_SYSTEMID, SWITCH_LOW)
        sid = {k: self.params.get(k) for k in SID_PARAMS}
        self.tests.append({"mode": "quad", "axis": axis, "signal": "sweep", "injection": inj,
                           "kind": "systemid", "sid_axis": code, "amplitude": float(step.amplitude or 0.0),
                           "sid_magnitude": magnitude, "sid_t_rec": duration, **{k.lower(): v for k, v in sid.items()},
                           "t_start": t_start, "t_end": t_end, "flight_mode": "QHOVER"})
        await self._set_mode("QLOITER")

    # -- any regime: the physics side ----------------------------------------------
    async def _injected(self, i: int, step: Step, what: str) -> None:
        if self.planner is None or self.control is None:
            raise SessionFailed(f"{what}: a {step.signal} here is injected on the physics side and needs a "
                                "waveform planner (qpsil autotune --autopilot ardupilot gives one)")
        axis = step.axis or "roll"
        rate = float(self.sim_rate_hz)
        planned = self.planner.waveform(i, step, self.regime, rate)
        if planned is None:
            raise SessionFailed(f"{what}: the waveform planner has no signal for it")
        samples, target = planned
        gains = injection_gains(axis, target, self.params)
        folder = Path(self.out) / "injections"
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / f"step{i + 1:02d}-{self.regime}-{axis}-{step.signal}.npy"
        np.save(path, np.asarray(samples, dtype=float), allow_pickle=False)
        flight_mode = await self._test_mode(what)
        reply = await self.control.request({"op": "inject", "path": str(path.resolve()), "rate_hz": rate,
                                            "gains": gains, "delay_s": LEAD_IN_S})
        t_start, t_end = float(reply["t_start"]), float(reply["t_end"])
        await self._until(lambda: self.sim_time >= t_end + 0.05, t_end - t_start + LEAD_IN_S + 10.0,
                          what)
        self.tests.append({"mode": self.regime, "axis": axis, "signal": step.signal,
                           "injection": "output", "kind": "physics", "target": target, "gains": gains,
                           "amplitude": float(np.max(np.abs(samples))), "waveform": str(path.name),
                           "inject_id": int(reply["id"]), "t_start": t_start, "t_end": t_end,
                           "flight_mode": flight_mode})
        await self._after_test()

    async def _test_mode(self, what: str) -> str:
        """Into the regime's test mode; its name. In forward flight the throttle
        stick is frozen where the regime's hold left it."""
        if self.regime == "quad":
            self.rc = [1500, 1500, 1500, 1500]
            if self.mode != MODES["QHOVER"]:
                await self._set_mode("QHOVER")
            return "QHOVER"
        stick = self._forward_throttle_stick()
        self.rc = [1500, 1500, stick, 1500]
        self.hold_stick = None  # the airspeed loop stops: the throttle is held
        if self.mode != MODES["FBWA"]:
            await self._set_mode("FBWA")
            # from CRUISE: FBWA levels the pitch to its own demand first
            await self._sim_sleep(FBWA_SETTLE_S, what)
        return "FBWA"

    def _forward_throttle_stick(self) -> int:
        if self.regime == "transition" and self.rc[2] > 1000:
            return int(self.rc[2])
        return int(round(1000 + 10.0 * self.throttle))  # VFR_HUD throttle %: THR_MAX 100, RC3 1000..2000

    async def _after_test(self) -> None:
        if self.regime == "quad":
            await self._set_mode("QLOITER")
        elif self.regime == "fw":
            self.rc = [1500, 1500, self.sticks.airspeed_pwm(self._cruise_mps), 1500]
            await self._set_mode("CRUISE")
        else:
            self.rc = [1500, 1500, self.rc[2], 1500]
            self.hold_stick = int(self.rc[2])

    @property
    def _cruise_mps(self) -> float:
        return float(self.params.get("AIRSPEED_CRUISE", 18.0))

    # -- forward flight: FBWA steps -------------------------------------------------
    async def _fbwa_step(self, step: Step, what: str) -> None:
        axis = step.axis or "roll"
        pwm, demand = self.sticks.fbwa_pwm(axis, float(step.amplitude or 0.0))
        ch = 0 if axis == "roll" else 1
        flight_mode = await self._test_mode(what)
        t_start = self.sim_time
        await self._sim_sleep(LEAD_IN_S, what)
        self.set_stick(ch, pwm)
        t_cmd = self.sim_time
        duration = float(step.duration_s or 6.0)
        await self._sim_sleep(duration - LEAD_IN_S, what)
        self.set_stick(ch, STICK_TRIM)
        t_end = self.sim_time
        echo = self.rc_echo
        onset = next((t for t, c1, c2 in echo if t >= t_cmd - 0.5 and (c1, c2)[ch] == pwm), None)
        self.tests.append({"mode": self.regime, "axis": axis, "signal": "step", "injection": "setpoint",
                           "amplitude_rad": demand, "requested_rad": step.amplitude, "stick_pwm": pwm,
                           "channel": ch + 1, "t_start": t_start, "t_command": t_cmd, "t_onset": onset,
                           "t_end": t_end, "flight_mode": flight_mode, "throttle_pwm": int(self.rc[2])})
        if onset is None:
            raise SessionFailed(f"{what}: ArduPilot's RC_CHANNELS never showed the step's stick ({pwm} us)")
        await self._after_test()

    async def _stick_doublet(self, step: Step, what: str) -> None:
        """A setpoint doublet by the stick (QSTABILIZE in hover, FBWA in forward
        flight): after the lead-in +demand for h, -demand for h, then centred
        for DOUBLET_SETTLE_S; h = (duration - lead-in - settle) / 2."""
        axis = step.axis or "roll"
        ch = 0 if axis == "roll" else 1
        amp = float(step.amplitude or 0.0)
        duration = float(step.duration_s or 6.0)
        half = (duration - LEAD_IN_S - DOUBLET_SETTLE_S) / 2.0
        if half <= 0:
            raise SessionFailed(f"{what}: a doublet needs duration_s > {LEAD_IN_S + DOUBLET_SETTLE_S:g} s")
        if self.regime == "quad":
            up, dn = self.sticks.angle_pwm(axis, amp), self.sticks.angle_pwm(axis, -amp)
            self.rc = [1500, 1500, 1500, 1500]
            await self._set_mode("QSTABILIZE")
            flight_mode = "QSTABILIZE"
        else:
            up, dn = self.sticks.fbwa_pwm(axis, amp), self.sticks.fbwa_pwm(axis, -amp)
            flight_mode = await self._test_mode(what)
        t_start = self.sim_time
        await self._sim_sleep(LEAD_IN_S, what)
        changes = []
        for pwm, demand in (up, dn, (STICK_TRIM, 0.0)):
            self.set_stick(ch, pwm)
            changes.append((self.sim_time, pwm, demand))
            await self._sim_sleep(half if pwm != STICK_TRIM else DOUBLET_SETTLE_S, what)
        t_end = self.sim_time
        onsets = []
        for t_cmd, pwm, demand in changes:
            onset = next((t for t, c1, c2 in self.rc_echo if t >= t_cmd - 0.5 and (c1, c2)[ch] == pwm), None)
            if onset is None:
                raise SessionFailed(f"{what}: ArduPilot's RC_CHANNELS never showed the doublet's stick ({pwm} us)")
            onsets.append([onset, demand])
        self.tests.append({"mode": self.regime, "axis": axis, "signal": "doublet", "injection": "setpoint",
                           "kind": "stick", "amplitude_rad": up[1], "half_period_s": half, "demands": onsets,
                           "t_start": t_start, "t_onset": onsets[0][0], "t_end": t_end, "flight_mode": flight_mode,
                           "throttle_pwm": int(self.rc[2])})
        if self.regime == "quad":
            await self._set_mode("QLOITER")
        else:
            await self._after_test()

    # -- the held transition ------------------------------------------------------------
    async def _held_transition(self, step: Step, what: str) -> None:
        """FBWA from the hover, the throttle stick on a slow airspeed loop until
        the airspeed has held within HOLD_TOL_MPS of the target for HOLD_FOR_S."""
        target = float(step.hold_airspeed_mps or 11.0)
        low = float(self.params.get("AIRSPEED_MIN", 14.0))
        if target >= low:
            raise SessionFailed(f"{what}: a held transition must stay below AIRSPEED_MIN ({low:g} m/s), where "
                                "ArduPlane holds its transition's airspeed wait")
        self.hold_target, self.hold_i = target, 0.0
        self.hold_stick = int(HOLD_BASE_US)
        self.rc = [1500, 1500, self.hold_stick, 1500]
        await self._set_mode("FBWA")
        self.regime = "transition"
        await self._hold_airspeed(step.timeout_s, what)

    async def _hold_airspeed(self, timeout: float, what: str, duration: float | None = None) -> None:
        """Run the airspeed loop until it holds (or for ``duration`` simulated s):
        throttle stick = base + P x error + I (the I only near the target),
        cut back whenever the airspeed nears AIRSPEED_MIN (above it ArduPlane
        would end its transition)."""
        t0 = self.sim_time
        held_since: float | None = None
        last = self.sim_time
        ceiling = float(self.params.get("AIRSPEED_MIN", 14.0)) - HOLD_MARGIN_MPS
        while True:
            await self._sim_sleep(0.1, what)
            now = self.sim_time
            err = self.hold_target - self.airspeed
            if abs(err) < HOLD_I_BAND_MPS:
                self.hold_i = min(400.0, max(-300.0, self.hold_i + HOLD_KI_US * err * (now - last)))
            last = now
            stick = HOLD_BASE_US + HOLD_KP_US * err + self.hold_i
            if self.airspeed > ceiling:
                stick = 1000.0
            self.hold_stick = int(round(min(1900.0, max(1000.0, stick))))
            self.set_stick(2, self.hold_stick)
            if HOLD_TRACE:
                print(f"hold t={now:.1f} v={self.airspeed:.2f} stick={self.hold_stick} i={self.hold_i:.0f}", flush=True)
            if duration is not None:
                if now - t0 >= duration:
                    return
                continue
            if abs(err) <= HOLD_TOL_MPS:
                held_since = now if held_since is None else held_since
                if now - held_since >= HOLD_FOR_S:
                    return
            else:
                held_since = None
            if now - t0 > timeout:
                raise SessionFailed(f"{what}: the airspeed did not hold at {self.hold_target:g} m/s within "
                                    f"{timeout:g} s (airspeed {self.airspeed:.1f} m/s, throttle stick "
                                    f"{self.hold_stick} us)")

    # -- tuning programs ArduPilot documents -----------------------------------------
    async def read_params(self, names: tuple[str, ...]) -> dict[str, float]:
        """The vehicle's current values of ``names`` (PARAM_REQUEST_READ each;
        a name it does not answer for is left out)."""
        out: dict[str, float] = {}
        for name in names:
            for _ in range(3):
                self._send(mavlink.MAVLink_param_request_read_message(1, 1, name.encode(), -1))
                echo = await self._reply(lambda m, n=name: m.get_type() == "PARAM_VALUE"
                                         and param_id_text(m.param_id) == n, 1.0)
                if echo is not None:
                    out[name] = float(echo.param_value)
                    break
        return out

    async def qautotune(self, axes: tuple[str, ...], timeout_s: float = 1500.0,
                        watch: tuple[str, ...] = ()) -> dict[str, Any]:
        """QAUTOTUNE on ``axes`` from QLOITER (ArduPlane's QAUTOTUNE page: mode
        22, ``Q_AUTOTUNE_AXES``; entered from QLOITER it holds position). On
        "AutoTune: Success" it descends in QAUTOTUNE (throttle stick low), and
        disarms there once landed, which saves the tuned gains. Returns what
        happened: result text, simulated seconds in QAUTOTUNE, its messages."""
        what = f"QAUTOTUNE {','.join(axes)}"
        bits = sum(AUTOTUNE_AXES[a] for a in axes)
        await self._set_params({"Q_AUTOTUNE_AXES": float(bits)})

        async def save(n: int) -> bool:
            self.rc = [1500, 1500, 1100, 1500]
            await self._until(lambda: self.height < 0.3 and abs(self.vz) < 0.2, 120.0,
                              f"{what}: landing in QAUTOTUNE")
            await self._sim_sleep(2.0, what)
            await self._command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196)  # force: landed, saves
            await self._until(lambda: not self.armed, 10.0, f"{what}: disarm")
            await self._sim_sleep(1.0, what)
            return any("Saved" in x or "saved" in x for _, x in self.texts[n:])

        return await self._fly_tuner("qautotune", axes, what, lambda: self._set_mode("QAUTOTUNE"),
                                     lambda x: x == "AutoTune: Success" or "Failed" in x, "AutoTune: Success",
                                     save, timeout_s, watch)

    async def quiktune(self, axes: tuple[str, ...], timeout_s: float = 900.0,
                       watch: tuple[str, ...] = ()) -> dict[str, Any]:
        """QUIKTUNE (AP_Quicktune, ArduPlane's VTOL QuickTune page): QWIK_ENABLE 1,
        QWIK_AXES, in QLOITER aux function 181 at its middle position tunes,
        at high saves. Returns the result text, simulated seconds, messages."""
        what = f"QUIKTUNE {','.join(axes)}"
        bits = sum(AUTOTUNE_AXES[a] for a in axes)
        await self._set_params({"QWIK_ENABLE": 1.0})
        await self._set_params({"QWIK_AXES": float(bits)})

        async def save(n: int) -> bool:
            await self._command(MAV_CMD_DO_AUX_FUNCTION, AUX_QUICKTUNE, SWITCH_HIGH)
            await self._until(lambda: any(x == "Quicktune: Saved" for _, x in self.texts[n:]), 10.0,
                              f"{what}: save")
            return True

        return await self._fly_tuner(
            "quiktune", axes, what, lambda: self._command(MAV_CMD_DO_AUX_FUNCTION, AUX_QUICKTUNE, SWITCH_MID),
            lambda x: x == "Quicktune: DONE" or "ABORT" in x or "aborted" in x or x == "Quicktune: Reverted",
            "Quicktune: DONE", save, timeout_s, watch)

    async def _fly_tuner(self, method: str, axes: tuple[str, ...], what: str,
                         start: Callable[[], Awaitable[Any]], verdict: Callable[[str], bool], ok_text: str,
                         save: Callable[[int], Awaitable[bool]], timeout_s: float,
                         watch: tuple[str, ...]) -> dict[str, Any]:
        """One of the firmware's own tuners, from a level QLOITER: ``start()`` it,
        wait for the STATUSTEXT ``verdict`` picks, on ``ok_text`` ``save`` (given
        the index of the first message since the start: whether it saved).
        Returns the record (also kept in :attr:`tuning_runs`): result text,
        simulated seconds tuning, its messages, ``watch`` before and after."""
        before = await self.read_params(watch)
        self.rc = [1500, 1500, 1500, 1500]
        if self.mode != MODES["QLOITER"]:
            await self._set_mode("QLOITER")
        await self._sim_sleep(2.0, what)
        n = len(self.texts)
        texts = self.texts
        t0 = self.sim_time
        await start()

        def finished() -> str | None:
            return next((x for _, x in texts[n:] if verdict(x)), None)

        try:
            await self._until(lambda: finished() is not None, timeout_s, what)
        except SessionFailed as exc:
            failed = {"result": f"not finished: {exc}", "ok": False, "tune_s": self.sim_time - t0,
                      "messages": [x for _, x in texts[n:]]}
            self.tuning_runs.append({"method": method, "axes": list(axes), **failed})
            return failed
        result = finished() or ""
        t_done = self.sim_time
        out: dict[str, Any] = {"result": result, "ok": result == ok_text, "tune_s": t_done - t0,
                               "t_start": t0, "t_end": t_done}
        if out["ok"]:
            out["saved"] = await save(n)
        out["messages"] = [x for _, x in texts[n:]]
        out["params_before"], out["params_after"] = before, await self.read_params(watch)
        self.tuning_runs.append({"method": method, "axes": list(axes), **out})
        return out


__all__ = ["FlightTests", "Control", "mixer_gains", "injection_gains", "SID_AXIS", "AUX_SYSTEMID",
           "AUX_QUICKTUNE"]
