"""``qpsil autotune --autopilot ardupilot``: the paper's pipeline on
ArduPilot's own loops, transition included.

Stages (resumable, :mod:`qpsil.pipeline`), all under ``DIR``:

1. **collect**: the training flight on ArduPlane SITL (SystemID chirps and
   stick doublets in hover, physics-side sweeps and stick doublets in the
   held transition and in cruise: :mod:`qpsil.apcollect`) -> ``collect/``;
2. **heldout**: the held-out flight (other signals, seed + 1) -> ``heldout/``;
3. **sysid**: ARX, two-stage ARX and RBF-NNARX of the rate response per
   mode and axis, chosen on the training flight, judged on the held-out
   one (:mod:`qpsil.apidentify`) -> ``model.json``, ``sysid.json``;
4. **tune**: DE over ArduPilot's gains on qpsil's model of its loops
   (:mod:`tuner.aptune`): hover first, then the fixed-wing gains on the
   cruise and the held-transition plants together -> ``gains.toml``
   (ArduPilot's names in ``[params]``), ``tune.json``;
5. **validate**: two step flights, stock gains and the tuned set pushed
   before take-off (:func:`qpsil.push.push_gains`, ArduPilot profile:
   documented ranges, all or nothing, verified), 0.2 rad steps in QSTABILIZE,
   in the held transition and in cruise (FBWA); each step beside qpsil's
   model of it; the model checked against the stock flight (rise and
   overshoot); where a loop's steps did not fly better than stock, that
   loop's parameters backed off toward stock by bisection in probe flights
   and the result flown again (:mod:`qpsil.apbackoff`; ``--no-refine``:
   not) -> ``validate/``, ``refined.toml`` (when it backed off);
6. **compare**: QAUTOTUNE and QUIKTUNE as ArduPilot documents them, each
   in its own flight, the parameters they saved read back, then flown on
   the same hover steps -> ``compare/``;
7. **report** -> ``report.md``, ``report.html``.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

from kernel import gainsfile
from kernel.errors import ConfigError
from kernel.files import write_text_atomic
from kernel.testpoints import TRANSITION_HOLD_MPS

from . import __version__
from .apcollect import AXES, MODES, CollectOptions
from .pipeline import Pipeline, Stage, StageRecord

STAGES = ("collect", "heldout", "sysid", "tune", "validate", "compare", "report")
COMPARE = ("qautotune", "quiktune")
#: QAUTOTUNE's one parameter change for this airframe (docs/ardupilot.md: with
#: the default 0.075 it stops "Rate D Gain Determination Failed").
QAUTOTUNE_AGGR = 0.1


@dataclass(frozen=True)
class ApAutotuneOptions:
    """What ``qpsil autotune --autopilot ardupilot`` does (validated once)."""

    out_dir: Path
    modes: tuple[str, ...] = MODES
    axes: tuple[str, ...] = AXES
    seed: int = 0
    sweep_s: float = 15.0
    hold_airspeed_mps: float = TRANSITION_HOLD_MPS
    compare: tuple[str, ...] = COMPARE
    qautotune_aggr: float = QAUTOTUNE_AGGR
    population: int = 30
    generations: int = 60
    horizon_s: float = 3.0
    ardupilot_bin: Path | None = None
    force: bool | tuple[str, ...] = False
    #: back off in flight where the model's set does not fly better (qpsil.apbackoff); --no-refine: off
    refine: bool = True

    def __post_init__(self) -> None:
        CollectOptions(self.modes, self.axes, self.sweep_s, self.hold_airspeed_mps, self.seed)  # validates
        for name, allowed in (("modes", MODES), ("axes", AXES)):
            v = tuple(dict.fromkeys(getattr(self, name)))
            object.__setattr__(self, name, tuple(x for x in allowed if x in v))
        bad = [c for c in self.compare if c not in COMPARE]
        if bad:
            raise ConfigError(f"--compare: {bad[0]!r} is not one of {', '.join(COMPARE)} (or none)")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f"--seed must be an integer >= 0, got {self.seed!r}")
        if not 0.05 <= self.qautotune_aggr <= 0.2:
            raise ConfigError(f"--qautotune-aggr must be 0.05..0.2 (Q_AUTOTUNE_AGGR), got {self.qautotune_aggr!r}")
        if self.population < 5 or self.generations < 1:
            raise ConfigError("--population must be >= 5 and --generations >= 1")
        if not isinstance(self.force, bool):
            bad = [s for s in self.force if s not in STAGES]
            if bad:
                raise ConfigError(f"--force: unknown stage {bad[0]!r} (stages: {', '.join(STAGES)})")

    @property
    def collect_options(self) -> CollectOptions:
        return CollectOptions(self.modes, self.axes, self.sweep_s, self.hold_airspeed_mps, self.seed)

    def settings(self) -> dict[str, Any]:
        return {"modes": self.modes, "axes": self.axes, "seed": self.seed, "sweep_s": self.sweep_s,
                "hold_airspeed_mps": self.hold_airspeed_mps, "horizon_s": self.horizon_s}


def _write_json(path: Path, data: Any) -> None:
    write_text_atomic(path, json.dumps(data, indent=1, allow_nan=False, default=_json_default) + "\n")


def _json_default(x: Any) -> Any:
    if hasattr(x, "tolist"):
        return x.tolist()
    raise TypeError(f"{type(x).__name__} is not JSON")


def clean(x: Any) -> Any:
    """JSON-safe: non-finite floats become None (``inf`` settling: never settled)."""
    if isinstance(x, Mapping):
        return {str(k): clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [clean(v) for v in x]
    if hasattr(x, "tolist"):
        return clean(x.tolist())
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def tests_time(summary: Mapping[str, Any], modes: tuple[str, ...] = ("quad",)) -> float:
    """Simulated seconds a flight spent in its flight tests of ``modes``
    (each test from its lead-in to its end)."""
    total = 0.0
    for t in summary.get("ardupilot_tests", []):
        if t.get("mode") in modes:
            start = t.get("t_start", t.get("t_onset"))
            lead = 1.0 if t.get("kind") in ("systemid", "physics") else 0.0
            if start is not None and t.get("t_end") is not None:
                total += float(t["t_end"]) - float(start) + lead
    return total


@dataclass
class ApAutotune:
    """One run; :meth:`run` executes the stages in order (module doc)."""

    opts: ApAutotuneOptions
    on_stage_start: Callable[[str], None] | None = None
    on_stage_done: Callable[[StageRecord], None] | None = None
    progress: Callable[[str, float, float, str], None] | None = None
    records: dict[str, StageRecord] = field(default_factory=dict)

    @property
    def out(self) -> Path:
        return self.opts.out_dir

    def path(self, *parts: str) -> Path:
        return self.out.joinpath(*parts)

    def _p(self, stage: str, done: float, total: float, label: str = "") -> None:
        if self.progress:
            self.progress(stage, done, total, label)

    def _status(self, stage: str) -> Callable[[str, Mapping[str, Any]], None]:
        def status(name: str, s: Mapping[str, Any]) -> None:
            self._p(stage, s["step"], s["steps"], f"{name}: {s['label']} (t = {s['sim_time']:.0f} s, x{s['rtf']:.1f})")
        return status

    # -- stages ---------------------------------------------------------------------------------------------------
    def _fly_collect(self, held_out: bool) -> tuple[str, dict[str, Any]]:
        from .apcollect import plan
        from .apflights import fly

        name = "heldout" if held_out else "collect"
        text, planner = plan(self.opts.collect_options, held_out=held_out)
        res = fly(name, text, self.path(name), seed=self.opts.seed + (1 if held_out else 0),
                  ardupilot_bin=self.opts.ardupilot_bin, planner=planner, status=self._status(name))
        summary = json.loads((self.path(name) / "summary.json").read_text())
        hover = tests_time(summary)
        n = len(summary.get("ardupilot_tests", []))
        return (f"{res.sim_time_s:.0f} s simulated in {res.wall_time_s:.1f} s (x{res.real_time_factor:.1f}), {n} tests"
                f" ({hover:.0f} s of them in hover)",
                {"sim_time_s": res.sim_time_s, "wall_time_s": res.wall_time_s, "tests": n, "hover_tests_s": hover})

    def _sysid(self) -> tuple[str, dict[str, Any]]:
        from tuner import aploops

        from . import apdata, apidentify
        from .pipeline import file_digest

        train = apdata.read(self.path("collect", "session.mcap"))
        held = apdata.read(self.path("heldout", "session.mcap"))
        results, rows = [], []
        pairs = [(m, a) for m in self.opts.modes for a in self.opts.axes]
        for i, (mode, axis) in enumerate(pairs):
            self._p("sysid", i, len(pairs), f"{mode}/{axis}")
            sp = aploops.spec(mode, axis)
            res = apidentify.identify(sp, apidentify.tests_of(train, modes=(mode,), axes=(axis,)),
                                      apidentify.tests_of(held, modes=(mode,), axes=(axis,)), seed=self.opts.seed)
            results.append(res)
            for c in res["candidates"]:
                rows.append({"key": sp.key, "candidate": c.name, "chosen": c is res["chosen"],
                             "inputs": list(c.model.input_names) if c.model is not None else list(sp.rate_inputs),
                             "output": ", ".join(c.model.output_names) if c.model is not None else sp.rate,
                             **clean(c.scores)})
        logs = {"collect/session.mcap": file_digest(self.path("collect", "session.mcap")),
                "heldout/session.mcap": file_digest(self.path("heldout", "session.mcap"))}
        apidentify.save(self.path("model.json"), results, logs,
                        {"autopilot": "ardupilot", "tool": f"qpsil {__version__} autotune --autopilot ardupilot",
                         "chosen": {r["spec"].key: r["chosen"].name for r in results}})
        drift = {r["spec"].key: clean(r["drift_scores"]) for r in results if r["drift"] is not None}
        _write_json(self.path("sysid.json"), {"rows": rows, "drift": drift})
        worst = min((r["chosen"].scores.get("closed_loop_r2") or -math.inf) for r in results)
        chosen = ", ".join(f"{r['spec'].key} {r['chosen'].name}" for r in results)
        return f"chosen {chosen}; worst held-out closed-loop R2 {worst:.3f}", {"worst_r2": worst}

    def _models(self) -> dict[str, dict[str, Any]]:
        from sysid import modelfile

        mf = modelfile.load(self.path("model.json"))
        out = {}
        for mode in self.opts.modes:
            for axis in self.opts.axes:
                key = f"{mode}/{axis}"
                out[key] = {"rate": mf.model(key), "drift": mf.model(f"{key}/drift") if f"{key}/drift" in mf.entries
                            else None}
        return out

    def _tune(self) -> tuple[str, dict[str, Any]]:
        from . import apdata, apidentify
        from .aptuning import tune_all

        train = apdata.read(self.path("collect", "session.mcap"))
        airspeed = {m: [t.airspeed for t in apidentify.tests_of(train, modes=(m,))] for m in self.opts.modes}
        result = tune_all(self._models(), dict(train.params), self.opts, airspeed,
                          progress=lambda label, g, n: self._p("tune", g, n, label))
        gains = result["params"]
        provenance = {"tool": f"qpsil {__version__} autotune --autopilot ardupilot", "profile": "ardupilot",
                      "seed": self.opts.seed, "step_duration_s": self.opts.horizon_s,
                      "model_sha256": _digest(self.path("model.json"))}
        write_text_atomic(self.path("gains.toml"), gainsfile.dumps((), provenance, gains))
        gainsfile.load(self.path("gains.toml"))  # what push will read
        _write_json(self.path("tune.json"), clean(result["json"]))
        return (f"{len(gains)} parameters; predicted cost {result['summary']}",
                {"parameters": len(gains)})

    def _validate(self) -> tuple[str, dict[str, Any]]:
        from .aptuning import validate

        data = validate(self, self._models())
        _write_json(self.path("validate", "validation.json"), clean(data))
        better = data["improved"]
        back = ""
        if data.get("backoff"):
            groups = data["backoff"]["groups"]
            back = ("; backed off in flight " + ", ".join(f"{k} to {g['lam']:g} of the way" for k, g in groups.items())
                    + f" ({len(data['backoff']['probes'])} probe flights, refined.toml)")
        return (f"pushed {len(data['pushed'])} parameters (verified){back}; tuned better than stock on "
                f"{better} of {len(data['axes'])} mode/axes; model check {'passed' if data['check']['ok'] else 'FAILED'}",
                {"improved": better})

    def _compare(self) -> tuple[str, dict[str, Any]]:
        from .apcompare import compare

        data = compare(self)
        _write_json(self.path("compare", "compare.json"), clean(data))
        parts = [f"{r['method']} {'done' if r['ok'] else 'failed'} in {r['tune_s']:.0f} s" for r in data["methods"]]
        return "; ".join(parts) or "nothing compared", {}

    def _report(self) -> tuple[str, dict[str, Any]]:
        from .apreport import _joined, write_report

        _write_json(self.path("modelcheck.json"), clean(self._model_at_gains()))
        joined = _joined(self.out)
        if joined is not None:  # the comparison table's numbers, for benchmarks and scripts
            _write_json(self.path("comparison.json"), clean(joined))
        md, html = write_report(self.out, self.records)
        return f"{md} and {html}", {}

    def _model_at_gains(self) -> dict[str, Any]:
        """The model check (:func:`qpsil.aptuning.model_check`) at gains other
        than the stock ones: every step the tuned flight and ArduPilot's
        tuners' step flights flew, replayed by the model with the gains that
        flew (the issue's check is on stock gains; this shows how far the
        model holds where DE and ArduPilot's tuners put the gains)."""
        from .apflights import flown_steps
        from .aptuning import model_check

        if not self.path("model.json").exists():
            return {"sets": []}
        models = self._models()
        sets = []
        for name, log in (("qpsil", ("validate", "tuned")), ("qpsil model's set", ("validate", "model")),
                          ("qautotune", ("compare", "qautotune", "steps")), ("quiktune", ("compare", "quiktune", "steps"))):
            path = self.path(*log, "session.mcap")
            if not path.exists():
                continue
            steps, _ = flown_steps(path, horizon_s=self.opts.horizon_s, models=models)
            sets.append({"gains": name, "steps": [{**model_check(st.metrics, st.predicted),
                                                   "key": f"{st.mode}/{st.axis}",
                                                   "settling_flown": st.metrics["settling_time"],
                                                   "settling_model": (st.predicted or {}).get("settling_time")}
                                                  for st in steps]})
        return {"sets": sets}

    # -- the run --------------------------------------------------------------------------------------------------
    def stages(self) -> list[Stage]:
        o = self.opts
        base = {"qpsil": __version__, **o.settings()}
        # each stage's fingerprint hashes the code that makes its output: a
        # flight does not rerun (minutes of firmware) for a change of the tuner
        fly_code = _source_digest("sil", "sysid/signals.py", "kernel", "qpsil/apcollect.py", "qpsil/apflights.py")
        model_code = _source_digest("sysid", "kernel", "tuner/aploops.py", "tuner/apcopter.py", "tuner/apfixedwing.py",
                                    "tuner/apfilters.py", "tuner/errors.py", "qpsil/apdata.py", "qpsil/apidentify.py")
        tune_code = _source_digest("tuner", "kernel", "qpsil/aptuning.py", "qpsil/apautotune.py")
        validate_code = _source_digest("qpsil/aptuning.py", "qpsil/apbackoff.py", "tuner/aptune.py",
                                       "tuner/paramranges.py", "qpsil/push.py")
        flights = {"ardupilot": str(o.ardupilot_bin or "")}

        def files(*names: str) -> list[Path]:
            return [self.path(n) for n in names]

        def out(*names: str) -> Callable[[], list[Path]]:
            return lambda: files(*names)

        stages = [
            Stage("collect", lambda: ({**base, "code": fly_code, **flights}, []), lambda: self._fly_collect(False),
                  out("collect/session.mcap")),
            Stage("heldout", lambda: ({**base, "code": fly_code, **flights}, []), lambda: self._fly_collect(True),
                  out("heldout/session.mcap")),
            Stage("sysid", lambda: ({**base, "code": model_code},
                                    files("collect/session.mcap", "heldout/session.mcap")),
                  self._sysid, out("model.json", "sysid.json")),
            Stage("tune", lambda: ({**base, "code": tune_code, "de": [o.population, o.generations]},
                                   files("model.json")),
                  self._tune, out("gains.toml", "tune.json")),
            Stage("validate", lambda: ({**base, "code": fly_code + model_code + validate_code, "refine": o.refine,
                                        **flights},
                                       files("gains.toml", "model.json")),
                  # refined.toml when it backed off: recorded as an output then, so a lost one reruns the stage
                  self._validate, lambda: files("validate/validation.json", *(
                      ["refined.toml"] if self.path("refined.toml").exists() else []))),
        ]
        if o.compare and "quad" in o.modes:
            # ArduPilot's tuners fly on their own: nothing of qpsil's tune is an input
            stages.append(Stage("compare", lambda: ({"qpsil": __version__, "axes": o.axes, "seed": o.seed,
                                                     "horizon_s": o.horizon_s,
                                                     "code": fly_code + _source_digest("qpsil/apcompare.py"),
                                                     "compare": o.compare, "aggr": o.qautotune_aggr, **flights}, []),
                                self._compare, out("compare/compare.json")))
        report_code = _source_digest("qpsil/apreport.py", "qpsil/report.py", "qpsil/apcomparison.py",
                                     "qpsil/aptuning.py", "qpsil/apflights.py") + model_code
        stages.append(Stage("report", lambda: ({**base, "code": report_code},
                                               [p for p in files("model.json", "sysid.json", "tune.json",
                                                                 "validate/validation.json", "compare/compare.json")
                                                if p.exists()]),
                            self._report, out("report.md", "report.html")))
        return stages

    def run(self) -> dict[str, StageRecord]:
        self.out.mkdir(parents=True, exist_ok=True)
        pipe = Pipeline(self.out, force=self.opts.force, on_start=self.on_stage_start, on_done=self._done)
        t0 = time.perf_counter()
        for stage in self.stages():
            pipe.run(stage)
        self.total_s = time.perf_counter() - t0
        timing = {n: {"seconds": r.seconds, "skipped": r.skipped, "summary": r.summary} for n, r in self.records.items()}
        _write_json(self.path("timing.json"), {"total_s": self.total_s, "stages": timing})
        return self.records

    def _done(self, rec: StageRecord) -> None:
        self.records[rec.name] = rec
        if self.on_stage_done:
            self.on_stage_done(rec)


_ROOT = Path(__file__).resolve().parent.parent


def _source_digest(*parts: str) -> str:
    """sha256 of the Python sources under ``parts`` (packages or files, from the repository root)."""
    import hashlib

    h = hashlib.sha256()
    for part in parts:
        path = _ROOT / part
        for f in sorted(path.rglob("*.py")) if path.is_dir() else [path]:
            h.update(f.relative_to(_ROOT).as_posix().encode())
            h.update(f.read_bytes())
    return h.hexdigest()


def _digest(path: Path) -> str:
    from .pipeline import file_digest

    return file_digest(path)


__all__ = ["ApAutotuneOptions", "ApAutotune", "STAGES", "COMPARE", "QAUTOTUNE_AGGR", "tests_time", "clean"]
