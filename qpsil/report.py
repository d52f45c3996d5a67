"""The autotune report: ``DIR/report.md`` and a self-contained
``DIR/report.html`` (figures embedded as base64 PNG).

It leads with the answer: the result flown in the SIL (tuned against the
baseline gains, per mode and axis, beside the paper's improvements) and the
step figures, then the gains and what was pushed, then how they were found
(tuning, identification, the collected data), the stage times and the
commands that regenerate every number.

Everything is read from the files the stages left in ``DIR``
(``collect/summary.json``, ``sysid.md``/``sysid.json``, ``tune.json``,
``gains.toml``, ``validate/validation.json``, the figures), never from
memory, so the report can be rebuilt, and each number traced to the command
that regenerates it (listed at the end).

The report is a list of sections (:data:`SECTIONS`): each is a function of
a :class:`Context` returning Markdown lines (none to leave it out), so a new
section is one function and one entry.
"""

from __future__ import annotations

import base64
import html
import json
import re
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Mapping

from tuner.baselines import PAPER_DE

from . import __version__, report_tuning
from ._text import number

if TYPE_CHECKING:
    from .autotune import AutotuneOptions

METRIC_LABEL = {"overshoot_pct": "overshoot %", "rise_time": "rise time s", "peak_time": "peak time s",
                "settling_time": "settling time s"}


def _load(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None


@dataclass
class Context:
    """What every section reads: the run folder, its options and stage
    records, and the stages' files (loaded once)."""

    out: Path
    opts: AutotuneOptions
    records: Mapping[str, Any]
    collect: dict[str, Any] = field(default_factory=dict)
    tune: dict[str, Any] = field(default_factory=dict)
    validation: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def load(cls, out: Path, opts: AutotuneOptions, records: Mapping[str, Any]) -> "Context":
        return cls(out, opts, records, _load(out / "collect" / "summary.json") or {},
                   _load(out / "tune.json") or {}, _load(out / "validate" / "validation.json") or {})


# -- Markdown helpers ---------------------------------------------------------------

_NUMERIC = re.compile(r"^[+-]?(\d+(\.\d*)?|\.\d+)([eE][+-]?\d+)?( ?%)?$")
_BLANK = {"-", "never", "n/a", ""}


def _is_number_cell(text: str) -> bool:
    t = text.strip().strip("`*")
    return t in _BLANK or bool(_NUMERIC.match(t)) or all(
        _NUMERIC.match(p.strip()) or p.strip() in _BLANK for p in t.split("/"))


def _table(header: list[str], rows: list[list[str]]) -> str:
    """A Markdown table: columns of numbers right-aligned, text left-aligned."""
    numeric = [bool(rows) and all(_is_number_cell(r[i]) for r in rows) and
               not all(r[i].strip() in _BLANK for r in rows) for i in range(len(header))]
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---:" if n else ":---" for n in numeric) + "|"]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(out)


def align_tables(md: str) -> str:
    """Every Markdown table of ``md`` (sysid.md's, say) re-aligned as
    :func:`_table` aligns: numbers right, text left."""
    lines = md.split("\n")
    i = 0
    while i < len(lines):
        if lines[i].startswith("|") and i + 1 < len(lines) and re.fullmatch(r"\|(\s*:?-+:?\s*\|)+", lines[i + 1]):
            j = i + 2
            while j < len(lines) and lines[j].startswith("|"):
                j += 1
            cells = [[c.strip() for c in row.strip().strip("|").split("|")] for row in lines[i:j]]
            header, rows = cells[0], [r for r in cells[2:] if len(r) == len(cells[0])]
            if len(rows) == j - i - 2:
                lines[i:j] = _table(header, rows).split("\n")
            i = j
        else:
            i += 1
    return "\n".join(lines)


def _pid(gains: Mapping[str, Any], spec: str) -> str:
    """kp / ki / kd of a gains record."""
    return " / ".join(number(gains.get(k), spec) for k in ("kp", "ki", "kd"))


def _figures(out: Path, stage: str) -> list[str]:
    """Every PNG of ``out/figures/stage``, captioned with its name."""
    lines = []
    for path in sorted((out / "figures" / stage).glob("*.png")):
        caption = path.stem.replace("_", " ").replace("-", " ")
        lines += [f"![{caption}]({path.relative_to(out).as_posix()})", ""]
    return lines


def _bounds(b: Any) -> str:
    """``[lo, hi]`` of a DE bound as the provenance records it (a pair, else as given)."""
    if isinstance(b, (list, tuple)) and len(b) == 2:
        return f"[{b[0]:g}, {b[1]:g}]"
    return f"[{b}]"


# -- sections -------------------------------------------------------------------------


def _title(c: Context) -> list[str]:
    o = c.opts
    return ["# qpsil autotune report", "",
            f"qpsil {__version__}; modes {','.join(o.modes)}; axes {','.join(o.axes)}; seed {o.seed}; "
            f"generated {time.strftime('%Y-%m-%d %H:%M:%S')}. Reproduces the study of Pairan, Shamsudin and "
            "Yaakub (RBF-NNARX identification with constant-trace training, DE tuning of the attitude PIDs, "
            "0.2 rad step validation) on the bundled JSBSim quadplane in qpsil's SIL.", ""]


def _result(c: Context) -> list[str]:
    from . import report_tuning

    lines = ["## Result: tuned against baseline gains, flown in the SIL", ""]
    if not c.validation:
        return lines + ["No validation flights in this folder (the validate stage did not run).", ""]
    lines += report_tuning.result_table(c)
    figures = _figures(c.out, "validate")
    if figures:
        lines += ["### Step responses", ""] + figures
    return lines + report_tuning.predictions(c)


def _gains(c: Context) -> list[str]:
    results = c.tune.get("results", [])
    lines: list[str] = []
    if results:
        rows = []
        for r in results:
            by = {m["method"]: m for m in r["methods"]}
            paper = PAPER_DE.get(r["axis"])
            rows.append([f"{r['mode']}/{r['axis']}", _pid(by.get("manual", {}).get("gains") or {}, ".3g"),
                         _pid(by.get("de", {}).get("gains") or {}, ".3f"),
                         f"{paper.kp} / {paper.ki} / {paper.kd}" if paper else "-", r["model"]["key"]])
        lines += ["## Gains", "",
                  _table(["mode/axis", "manual (Table 7)", "DE (qpsil)", "DE (paper, Table 7)", "model"], rows), "",
                  "kp / ki / kd in normalised command per rad, per rad s, per rad/s. The paper's gains act on "
                  "X-Plane's control inputs, qpsil's on its own normalised commands (docs/autopilot.md), so the "
                  "two DE columns compare in kind, not in value.", ""]
    flights = c.validation.get("flights", [])
    if flights:
        names = [f["name"] for f in flights]
        params = sorted({k for f in flights for k in f.get("pushed", {})})
        rows = [[f"`{p}`"] + [number(f.get("pushed", {}).get(p), ".6g") for f in flights] for p in params]
        lines += ["## Push", "",
                  f"Written with PARAM_SET and verified by the echoed PARAM_VALUE before each validation "
                  f"session was released ({', '.join(names)}): {len(params)} parameters.", "",
                  _table(["parameter"] + [f"{n} session" for n in names], rows), ""]
    return lines


def _tuning(c: Context) -> list[str]:
    tune = c.tune
    prov = tune.get("provenance", {})
    results = tune.get("results", [])
    if not (prov or results):
        return []
    lines = ["## Tuning (Tables 5-7)", ""]
    if prov:
        lines += [f"DE ({prov.get('de_strategy')}, population {prov.get('de_population')}, "
                  f"{prov.get('de_generations')} generations, F {prov.get('de_mutation')}, "
                  f"CR {prov.get('de_recombination')}, "
                  + ("bounds from the plant's margins per mode/axis (the table above), "
                     if prov.get("bounds") == "plant" else
                     f"bounds kp {_bounds(prov.get('de_kp_bounds'))}, ki {_bounds(prov.get('de_ki_bounds'))}, "
                     f"kd {_bounds(prov.get('de_kd_bounds'))}, ")
                  + f"seed {prov.get('seed')}) on the identified models, cost: {prov.get('cost')} "
                  f"({prov.get('cost_weights')}; robustness: {prov.get('cost_robustness', 'none')}; margins: "
                  f"{prov.get('cost_margin', 'none')}), "
                  f"step {prov.get('step_amplitude_rad')} rad over {prov.get('step_duration_s')} s.", ""]
    if results:
        rows, notes = [], []
        for r in results:
            for m in r["methods"]:
                g = m.get("gains")
                met = m.get("metrics") or {}
                mark = ""
                if not g and m.get("note"):
                    notes.append(m["note"])
                    mark = f"note {len(notes)}"
                rows.append([f"{r['mode']}/{r['axis']}", m["method"], "-" if not g else _pid(g, ".3f"),
                             number(m.get("cost"), ".3f"), number(met.get("overshoot_pct"), ".1f"),
                             number(met.get("rise_time"), ".3f", none="never"), number(met.get("peak_time"), ".3f"),
                             number(met.get("settling_time"), ".3f", none="never") if met else "-", mark])
        lines += ["Methods compared on the same model and cost (predicted 0.2 rad step):", "",
                  _table(["mode/axis", "method", "kp / ki / kd", "cost", "overshoot %", "rise s", "peak s",
                          "settling s", "why no gains"], rows), ""]
        if notes:
            lines += [f"{k}. {n}" for k, n in enumerate(notes, 1)] + [""]
    return lines + _figures(c.out, "tune")


def _identification(c: Context) -> list[str]:
    # first the held-out flight, then the training flight's table
    lines = ["## System identification (Table 4)", ""]
    held_md = c.out / "heldout.md"
    if held_md.exists():
        lines += ["### On a held-out flight (another seed: other air, sensor errors and airframe)", "",
                  align_tables(held_md.read_text().strip()), "", "### On the training flight's doublets", ""]
    sysid_md = c.out / "sysid.md"
    if sysid_md.exists():
        lines += [align_tables(sysid_md.read_text().strip()), ""]
    figures = _figures(c.out, "sysid")
    if len(lines) == 2 and not figures:
        return []
    return lines + figures


def _collection(c: Context) -> list[str]:
    summ = c.collect
    if not summ:
        return []
    lines = ["## Data collection", "",
             f"`collect/collect.toml` flown in lockstep: {summ.get('sim_time_s', 0):.0f} s simulated in "
             f"{summ.get('wall_time_s', 0):.1f} s (real-time factor {summ.get('real_time_factor', 0):.1f}); "
             f"log `collect/session.mcap`. Frequency sweeps (Eq. 17-20, Table 2 amplitudes, on the controller "
             f"output) are the training data, doublets the validation data.", ""]
    steps = [s for s in summ.get("steps", []) if s["step"].startswith("test")]
    if steps:
        lines += [_table(["test", "from s", "to s"],
                         [[s["step"], f"{s['start_s']:.1f}", f"{s['end_s']:.1f}"] for s in steps]), ""]
    return lines


def _stages(c: Context) -> list[str]:
    rows = []
    for name, rec in c.records.items():
        skipped = getattr(rec, "skipped", False)
        rows.append([name, f"{getattr(rec, 'seconds', 0.0):.1f}", "earlier run" if skipped else "this run",
                     getattr(rec, "summary", "")])
    if not rows:
        return []
    return ["## Stages", "", _table(["stage", "time s", "made by", "result"], rows), "",
            "A stage skipped because its inputs were unchanged shows the time of the run that made it; "
            "`timing.json` has the whole run including this report.", ""]


def _regenerate(c: Context) -> list[str]:
    # the commands write the files autotune wrote, byte for byte (timings
    # aside), so the selection goes in only where it is not everything
    opts, seed = c.opts, c.opts.seed
    pick = "".join(f" --{flag} {','.join(chosen)}" for flag, chosen in
                   (("mode", opts.mode_filter), ("axis", opts.axis_filter)) if chosen)
    return ["## Regenerating every number", "",
            "Run in this folder; each command rewrites the files of its stage, and the two that fly "
            "write to a new folder:", "", "```sh",
            f"qpsil run collect/collect.toml --seed {seed} --sensors {opts.sensors} --no-telemetry --gcs 0 "
            "--out collect-again   # the flight data again (deterministic)",
            "qpsil log info collect/session.mcap   # what was flown",
            f"qpsil sysid collect/session.mcap -o model.json --seed {seed}{pick} --figures figures/sysid "
            "--report sysid.md   # Table 4",
            f"qpsil run heldout/heldout.toml --seed {opts.validation_seed} --sensors {opts.sensors} --no-telemetry "
            "--gcs 0 --out heldout-again   # the held-out flight again",
            f"qpsil sysid collect/session.mcap -o model-check.json --seed {seed}{pick} "
            "--validate-on heldout/session.mcap   # the held-out table",
            f"qpsil tune model.json -o gains.toml --seed {seed}{pick} --steps collect/session.mcap --json tune.json "
            "--plots figures/tune   # gains, methods, bounds, margins",
            f"qpsil validate gains.toml --out validate --methods ziegler-nichols,arx --seed {seed} "
            f"--turbulence {opts.turbulence} --reanalyse   # the validation tables, from its logs",
            f"qpsil validate gains.toml --out validate-again --methods ziegler-nichols,arx --seed {seed} "
            f"--turbulence {opts.turbulence} --sensors {opts.sensors}   # or fly it again",
            "```", "",
            "Timing columns (training, prediction, stage times) are measurements of this machine and vary "
            "from run to run; every other number is a deterministic function of the logs and the seed.", ""]


Section = Callable[[Context], list[str]]
#: The report's sections in order: the answer first, how it was found after.
SECTIONS: list[Section] = [_title, _result, report_tuning.targets, report_tuning.methods_flown, _gains,
                           report_tuning.bounds_margins, _tuning, _identification, _collection, _stages, _regenerate]


def build_markdown(out: Path, opts: AutotuneOptions, records: Mapping[str, Any],
                   sections: list[Section] | None = None) -> str:
    ctx = Context.load(out, opts, records)
    lines: list[str] = []
    for section in sections or SECTIONS:
        lines += section(ctx)
    return "\n".join(lines)


_STYLE = (
    "body{font-family:system-ui,sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;color:#222;"
    "line-height:1.45}"
    "h2{margin-top:2em;border-bottom:1px solid #ddd;padding-bottom:.2em}"
    # a wide table scrolls sideways instead of wrapping its numbers
    "table{border-collapse:collapse;margin:1em 0;font-size:90%;display:block;overflow-x:auto;max-width:100%}"
    "td,th{border:1px solid #ccc;padding:3px 8px;vertical-align:top}"
    "th{background:#f2f2f2;white-space:nowrap}"
    # numbers never wrap; a text column wraps only when it is the last one (a note, a verdict)
    "td{white-space:nowrap;font-variant-numeric:tabular-nums}td:last-child[style*='left']{white-space:normal}"
    "img{max-width:100%}.caption{color:#666;font-size:85%}"
    "pre{background:#f6f6f6;padding:1em;overflow-x:auto}code{background:#f6f6f6}"
)


def markdown_to_html(md: str, base: Path) -> str:
    """The report's Markdown as one self-contained HTML page (markdown-it-py,
    CommonMark with tables; raw HTML escaped), figures embedded as base64
    PNG from paths relative to ``base``."""
    from markdown_it import MarkdownIt

    parser = MarkdownIt("commonmark", {"html": False}).enable("table")

    def image(renderer: Any, tokens: Any, idx: int, options: Any, env: Any) -> str:
        tok = tokens[idx]
        src = str(tok.attrGet("src") or "")
        alt = html.escape(tok.content)
        try:
            data = base64.b64encode((base / src).read_bytes()).decode()
        except OSError:
            return f"(missing figure {html.escape(src)})"
        return (f'<img alt="{alt}" src="data:image/png;base64,{data}"><br>'
                f'<span class="caption">{alt}</span>')

    parser.add_render_rule("image", image)
    return ("<!DOCTYPE html><html><head><meta charset='utf-8'><title>qpsil autotune report</title>"
            f"<style>{_STYLE}</style></head><body>\n" + parser.render(md) + "</body></html>\n")


def write_report(out: Path, opts: AutotuneOptions, records: Mapping[str, Any]) -> tuple[Path, Path]:
    md = build_markdown(out, opts, records)
    md_path = out / "report.md"
    html_path = out / "report.html"
    md_path.write_text(md)
    html_path.write_text(markdown_to_html(md, out))
    return md_path, html_path
