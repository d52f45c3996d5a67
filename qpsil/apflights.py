"""Flying ArduPilot sessions for the autotune pipeline, and measuring their
steps: one session (:func:`fly`), the step flights of a parameter set
(:func:`steps_scenario`, a push hook through the one route,
:func:`qpsil.push.push_gains`, or for a set that is not a gains file,
:func:`qpsil.push.push`), and the metrics of each flown step beside qpsil's
model of it (:func:`flown_steps`).

A step's response is the JSBSim truth of the attitude (what the airframe
did) at the firmware's loop rate, from the onset ArduPilot's RC_CHANNELS
showed, minus its mean over the last half second of the level lead-in;
its amplitude the demand as flown. The metrics are
:func:`tuner.stepmetrics.step_metrics` over the horizon (overshoot, rise,
peak, 2 % settling, steady error), as for qpsil's own autopilot.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from kernel import gainsfile
from tuner import aploops
from tuner.stepmetrics import step_metrics

from . import apdata, apidentify
from .errors import AppError

SHAPING_OFF: Mapping[str, float] = MappingProxyType({"Q_A_RATE_FF_ENAB": 0.0})


class FlightError(AppError):
    """An ArduPilot flight of the pipeline failed (names it, why, and its logs)."""


def fly(name: str, scenario_text: str, out_dir: Path, *, seed: int = 0, ardupilot_bin: Path | None = None,
        extra_params: Mapping[str, float] | None = None, planner: Any = None,
        before_release: Callable[[Mapping[str, str]], Any] | None = None,
        after_step: Mapping[int, Callable[[Any], Any]] | None = None,
        status: Callable[[str, Mapping[str, Any]], None] | None = None) -> Any:
    """Fly one ArduPilot session; its SessionResult (FlightError if it failed)."""
    from sil.ardupilot.session import ArduPilotSession
    from sil.scenario import parse_scenario
    from sil.supervisor import SessionConfig, run_cancellable

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"{name}.toml"
    path.write_text(scenario_text)
    for stale in ("session.mcap", "summary.json"):
        (out_dir / stale).unlink(missing_ok=True)
    scenario = parse_scenario(scenario_text, str(path))
    cfg = SessionConfig(scenario=scenario, out_dir=out_dir, seed=seed, gcs_targets=(), live=False,
                        autopilot="ardupilot", ardupilot_bin=ardupilot_bin, extra_params=dict(extra_params or {}))
    kw: dict[str, Any] = {"planner": planner, "after_step": after_step, "before_release": before_release}
    if status is not None:
        kw["status"] = lambda s: status(name, s)
    session = ArduPilotSession(cfg, **kw)
    try:
        res = run_cancellable(session.run)
    except asyncio.CancelledError:
        raise FlightError(f"the {name} flight was interrupted; its logs are in {out_dir}") from None
    if not res.ok:
        raise FlightError(f"the {name} flight failed: {res.reason} (logs in {out_dir})")
    return res


def steps_scenario(steps: Sequence[tuple[str, str]], *, seed: int = 0, amplitude: float = 0.2,
                   horizon_s: float = 3.0) -> str:
    """The step flight of ``steps`` ((mode, axis)): qpsil's validation
    scenario (:func:`qpsil.validation.validation_scenario`), which ArduPilot
    sessions fly in QSTABILIZE (hover) and FBWA (held transition, cruise)."""
    from .validation import validation_scenario

    return validation_scenario(list(steps), amplitude=amplitude, horizon_s=horizon_s, seed=seed)


def push_gains_hook(gains: gainsfile.GainsFile, pushed: dict[str, float]) -> Callable[[Mapping[str, str]], None]:
    """Push a gains file to the session's second MAVLink port with the
    ArduPilot profile (documented ranges, all or nothing, verified)."""
    from .paramclient import ParamClient
    from .push import push_gains

    def hook(ports: Mapping[str, str]) -> None:
        with ParamClient.connect(to=ports["gcs"]) as client:
            result = push_gains(client, gains, "ardupilot")
        if not result.ok:
            raise FlightError(f"pushing {gains.path or 'the gains'} to ArduPilot failed: {result.message}")
        pushed.update({c.name: float(c.final if c.final is not None else c.requested) for c in result.changes})

    return hook


def push_params_hook(values: Mapping[str, float], pushed: dict[str, float]) -> Callable[[Mapping[str, str]], None]:
    """Push a parameter set that is not a gains file (the set another tuner
    saved) as it is: all or nothing, verified (:func:`qpsil.push.push`)."""
    from .paramclient import ParamClient
    from .push import push

    def hook(ports: Mapping[str, str]) -> None:
        if not values:
            return
        with ParamClient.connect(to=ports["gcs"]) as client:
            result = push(client, dict(values))
        if not result.ok:
            raise FlightError(f"pushing the parameter set to ArduPilot failed: {result.message}")
        pushed.update({c.name: float(c.final if c.final is not None else c.requested) for c in result.changes})

    return hook


@dataclass(frozen=True, eq=False)
class FlownStep:
    """One flown step: where, the metrics, the response, and qpsil's model of it."""

    mode: str
    axis: str
    amplitude: float
    t: np.ndarray
    y: np.ndarray
    metrics: Mapping[str, float]
    predicted: Mapping[str, float] | None
    y_model: np.ndarray | None

    @property
    def label(self) -> str:
        return f"{self.mode}/{self.axis}"


def _metrics(t: np.ndarray, y: np.ndarray, amplitude: float) -> dict[str, float]:
    m = step_metrics(t, y, amplitude).as_dict()
    return {k: m[k] for k in ("overshoot_pct", "rise_time", "peak_time", "settling_time", "steady_state_error",
                              "itae")}


def flown_steps(log: Path, *, horizon_s: float = 3.0, models: Mapping[str, Mapping[str, Any]] | None = None
                ) -> tuple[list[FlownStep], dict[str, float]]:
    """The steps of an ArduPilot session log and the parameters it flew;
    with ``models`` (key -> {"rate": model, "drift": model | None}), each
    step's replay by qpsil's model of ArduPilot's loop with those parameters."""
    flight = apdata.read(log)
    out = []
    for test in apidentify.tests_of(flight, kinds=("step",)):
        onset = int(np.argmax(test.setpoint != 0))
        n = int(round(horizon_s / (test.t[1] - test.t[0])))
        seg = slice(onset, onset + n)
        t = test.t[seg] - test.t[onset]
        if len(t) < n - 1:
            continue
        amp = float(test.setpoint[-1])
        y = test.signals[test.axis][seg]
        pred = y_model = None
        key = f"{test.mode}/{test.axis}"
        if models is not None and key in models:
            sp = aploops.spec(test.mode, test.axis)
            res = apidentify.replay(sp, models[key]["rate"], test, drift=models[key].get("drift"))
            y_model = res.attitude[0][seg]
            pred = _metrics(t, y_model, amp) if not res.diverged[0] else None
        out.append(FlownStep(test.mode, test.axis, amp, t, y, _metrics(t, y, amp), pred, y_model))
    return out, dict(flight.params)


__all__ = ["fly", "steps_scenario", "push_gains_hook", "push_params_hook", "flown_steps", "FlownStep",
           "FlightError", "SHAPING_OFF"]
