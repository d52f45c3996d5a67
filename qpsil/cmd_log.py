"""``qpsil log info|export|plot|recover FILE``: look inside a session log.

* ``info``: duration (simulated and wall), session metadata, topics and
  counts per link, flight modes flown and when, attitude tests run (axis,
  signal, injection, mode, time span, peak), message loss by MAVLink
  sequence per sender, and the logger's and autopilot's error counters.
* ``export --csv DIR``: one CSV per topic (arrays flattened to ``name_0``,
  ``name_1``...) plus ``ctrl.csv`` with the control record's named columns.
* ``plot [-o PNG]``: attitude against setpoint, actuators and mode over
  simulation time, flight modes shaded, tests marked.
* ``recover [-o OUT]``: rebuild a complete file from one cut short.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any


def register(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="log_action", metavar="ACTION", required=True)

    info = sub.add_parser("info", help="duration, topics, modes, tests, loss",
                          description="Summarise a session log.")
    info.add_argument("file", metavar="FILE", type=Path, help="session .mcap")
    info.add_argument("--params", action="store_true", help="also list every parameter at start")
    info.add_argument("--json", action="store_true", help="print the summary as JSON")
    info.set_defaults(_log_run=_info)

    export = sub.add_parser("export", help="write one CSV per topic",
                            description="Export a session log to CSV files.")
    export.add_argument("file", metavar="FILE", type=Path, help="session .mcap")
    export.add_argument("--csv", metavar="DIR", type=Path, required=True,
                        help="directory for the CSV files (created)")
    export.add_argument("--topic", action="append", metavar="TOPIC",
                        help="only this topic, e.g. mavlink/ATTITUDE (repeatable)")
    export.set_defaults(_log_run=_export)

    plot = sub.add_parser("plot", help="attitude vs setpoint, actuators, modes",
                          description="Plot a session log to a PNG.")
    plot.add_argument("file", metavar="FILE", type=Path, help="session .mcap")
    plot.add_argument("-o", "--output", metavar="PNG", type=Path,
                      help="image to write (default: beside FILE, .png)")
    plot.set_defaults(_log_run=_plot)

    rec = sub.add_parser("recover", help="rebuild a complete file from one cut short",
                         description="Recover the complete chunks of a log cut short by a "
                                     "crash into a new, indexed file beside it.")
    rec.add_argument("file", metavar="FILE", type=Path, help="damaged session .mcap")
    rec.add_argument("-o", "--output", metavar="OUT", type=Path,
                     help="file to write (default FILE with .recovered.mcap)")
    rec.add_argument("--force", action="store_true", help="rewrite even an intact file")
    rec.set_defaults(_log_run=_recover)


def run(args: argparse.Namespace) -> int:
    return int(args._log_run(args) or 0)


# ---------------------------------------------------------------------------
# info
# ---------------------------------------------------------------------------

def _mode_name(v: int) -> str:
    from kernel.telemetry import FlightMode

    try:
        return FlightMode(v).name
    except ValueError:
        return f"mode {v}"


def _enum_name(enum: Any, v: int) -> str:
    try:
        return enum(v).name.lower()
    except ValueError:
        return str(v)


def _role(sysid: int, compid: int) -> str:
    from sil.wire.ids import (
        AUTOPILOT_IDS,
        FLIGHT_IDS,
        GCS_COMPONENT,
        GCS_SYSTEM,
        GROUND_SYSID_MIN,
        LOGGER_COMPONENT,
        LOGGER_SYSTEM,
    )

    known = {AUTOPILOT_IDS: "autopilot", FLIGHT_IDS: "flight", (LOGGER_SYSTEM, LOGGER_COMPONENT): "logger",
             (GCS_SYSTEM, GCS_COMPONENT): "qpsil/gcs"}
    if (sysid, compid) in known:
        return known[(sysid, compid)]
    return "ground station" if sysid >= GROUND_SYSID_MIN else "vehicle"


def _flight_modes(reader: Any, t_ctrl: Any, ctrl: Any) -> tuple[list[Any], str]:
    """The flight modes flown (spans) and where they come from: the ctrl
    records' mode column, else the vehicle's HEARTBEAT ``custom_mode``
    (custom mode flag set; ground stations' heartbeats, by system id or
    type, left out)."""
    import numpy as np

    from kernel.dialect import mavlink
    from kernel.telemetry import ctrl_index
    from sil.log.format import topic_of
    from sil.wire.ids import GROUND_SYSID_MIN
    from sysid.segments import spans

    if t_ctrl.size:
        return spans(t_ctrl, ctrl[:, ctrl_index("mode")]), "ctrl records"
    hb = [(r.log_time_ns / 1e9, int(r.data["custom_mode"])) for r in reader.messages(topic_of("HEARTBEAT"))
          if r.data["_sysid"] < GROUND_SYSID_MIN and r.data["type"] != mavlink.MAV_TYPE_GCS
          and r.data["base_mode"] & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED]
    if not hb:
        return [], "none logged"
    return spans(np.array([h[0] for h in hb]), np.array([h[1] for h in hb])), "HEARTBEAT custom_mode"


def summarise(path: Path) -> dict[str, Any]:
    """Everything ``qpsil log info`` shows, as plain data."""
    from kernel.telemetry import Axis, FlightMode, Injection, Signal
    from sil.log.format import topic_of
    from sil.log.reader import LogReader
    from sil.log.records import SequenceTracker, raw_header
    from sil.wire.ids import GROUND_SYSID_MIN
    from sysid.segments import flight_tests

    from .aplog import mode_namer

    reader = LogReader(path)
    start_ns, end_ns = reader.time_range_ns()
    topic_of_channel = reader.channel_topics()
    sys_status_channels = {cid for cid, t in topic_of_channel.items() if t == topic_of("SYS_STATUS")}
    tracker = SequenceTracker()
    per_link: dict[str, dict[str, int]] = {}
    pub_lo, pub_hi = None, None
    sys_status: dict[str, Any] | None = None
    arrivals = []
    for _, pt, cid, data in reader.raw():
        pub_lo = pt if pub_lo is None or pt < pub_lo else pub_lo
        pub_hi = pt if pub_hi is None or pt > pub_hi else pub_hi
        ids = raw_header(data)
        topic = topic_of_channel[cid]
        counts = per_link.setdefault(topic, {})
        link = ids[0] if ids else "?"
        counts[link] = counts.get(link, 0) + 1
        if ids:
            arrivals.append((pt, ids))
        if cid in sys_status_channels:
            d = json.loads(data)
            if d["_sysid"] < GROUND_SYSID_MIN:
                sys_status = d
    # Sequence numbers count in the order frames arrived, which the logger
    # saw (its record, below); without it (a recovered log), by arrival time.
    arrivals.sort(key=lambda a: a[0])
    for _, ids in arrivals:
        tracker.add(*ids)
    t_ctrl, ctrl = reader.ctrl()
    mode_runs, mode_source = _flight_modes(reader, t_ctrl, ctrl)
    name_of = mode_namer(reader)
    sim_s = (end_ns - start_ns) / 1e9
    wall_s = (pub_hi - pub_lo) / 1e9 if pub_lo is not None else 0.0
    meta = reader.metadata()
    tests = []
    for ft in flight_tests(t_ctrl, ctrl):
        tests.append({
            "id": ft.test_id, "axis": _enum_name(Axis, ft.axis),
            "signal": _enum_name(Signal, ft.signal),
            "injection": _enum_name(Injection, ft.injection),
            "modes": [_mode_name(m) for m in ft.modes],
            "start_s": ft.start_s, "end_s": ft.end_s, "peak": ft.peak})
    logger_links = {}
    if "logger" in meta and "links" in meta["logger"]:
        try:
            logger_links = json.loads(meta["logger"]["links"])
        except ValueError:
            logger_links = {}
    return {
        "file": str(path),
        "bytes": path.stat().st_size,
        "messages": reader.message_count,
        "sim_start_s": start_ns / 1e9, "sim_end_s": end_ns / 1e9, "sim_duration_s": sim_s,
        "wall_duration_s": wall_s,
        "real_time_factor": sim_s / wall_s if wall_s > 0 else None,
        "metadata": meta,
        "topics": {t: {"count": n, "links": per_link.get(t, {})}
                   for t, n in reader.topics().items()},
        "control_steps": int(t_ctrl.size),
        "modes": [{"mode": name_of(m.value), "start_s": m.start_s, "end_s": m.end_s}
                  for m in mode_runs],
        "mode_source": mode_source,
        "tests": tests,
        "sequence": _logger_sequence(meta) or {f"{k[0]} {k[1]}/{k[2]}": {
            "role": _role(k[1], k[2]), "received": s.received, "lost": s.lost,
            "repeated": s.repeated, "reordered": s.reordered, "numbered": s.numbered}
            for k, s in tracker.stats().items()},
        "logger_links": logger_links,
        "sys_status": None if sys_status is None else {
            k: sys_status[k] for k in ("errors_comm", "drop_rate_comm", "errors_count1",
                                       "errors_count2", "errors_count3", "errors_count4")},
        "flight_modes": [m.name for m in FlightMode],
    }


def _logger_sequence(meta: dict[str, dict[str, str]]) -> dict[str, Any] | None:
    """The logger's own sequence accounting (in arrival order), with roles; None if absent."""
    try:
        seq = json.loads(meta["logger"]["sequence"])
        out = {}
        for key, v in seq.items():
            sysid, compid = (int(x) for x in key.split(" ")[1].split("/"))
            out[key] = {"role": _role(sysid, compid), **{k: v[k] for k in ("received", "lost", "repeated",
                                                                            "reordered", "numbered")}}
        return out
    except (KeyError, ValueError, IndexError, TypeError, AttributeError):
        return None


def _fmt_s(v: float) -> str:
    return f"{v:.3f}"


def _info(args: argparse.Namespace) -> int:
    info = summarise(args.file)
    if args.json:
        print(json.dumps(info, indent=1, default=str))
        return 0
    from rich.markup import escape
    from rich.table import Table

    from ._text import consoles

    con, _ = consoles()  # a pipe gets the same lines as a wide terminal
    rtf = info["real_time_factor"]
    con.print(f"[bold]{escape(info['file'])}[/]  {info['bytes'] / 1e6:.2f} MB, "
              f"{info['messages']} messages")
    con.print(f"simulated {info['sim_start_s']:.3f} .. {info['sim_end_s']:.3f} s "
              f"([bold]{info['sim_duration_s']:.3f} s[/]), recorded over "
              f"{info['wall_duration_s']:.3f} s wall"
              + (f" (real-time factor {rtf:.1f})" if rtf else "")
              + f", {info['control_steps']} control steps")
    meta = info["metadata"]
    session = meta.get("session", {})
    if session:
        t = Table(title="session", show_header=False, title_justify="left")
        t.add_column("key", style="cyan")
        t.add_column("value")
        params = None
        for k, v in sorted(session.items()):
            if k == "params":
                try:
                    params = json.loads(v)
                    v = f"{len(params)} parameters" + ("" if args.params else " (--params lists them)")
                except ValueError:
                    pass
            elif len(v) > 70 or "\n" in v:
                first = v.strip().splitlines()[0] if v.strip() else ""
                v = f"{first[:60]}... ({len(v)} chars)"
            t.add_row(escape(k), escape(v))
        con.print(t)
        if args.params and isinstance(params, dict):
            pt = Table(title="parameters at start", title_justify="left")
            pt.add_column("name", style="cyan")
            pt.add_column("value", justify="right")
            for k, v in sorted(params.items()):
                pt.add_row(escape(k), f"{v:g}" if isinstance(v, (int, float)) else escape(str(v)))
            con.print(pt)
    else:
        con.print("[yellow]no session metadata record[/] (recovered file without session.meta.json?)")
    if "recovery" in meta:
        r = meta["recovery"]
        con.print(f"[yellow]recovered file[/]: {r.get('messages')} messages from "
                  f"{escape(str(r.get('source')))}, {r.get('bad_chunks')} bad chunks, stopped: "
                  f"{escape(str(r.get('stopped')))}")

    t = Table(title="topics", title_justify="left")
    for col, just in (("topic", "left"), ("messages", "right"), ("sil", "right"),
                      ("gcs", "right"), ("rate /sim s", "right")):
        t.add_column(col, justify=just)  # type: ignore[arg-type]
    dur = info["sim_duration_s"]
    for topic, d in info["topics"].items():
        links = d["links"]
        t.add_row(escape(topic), str(d["count"]), str(links.get("sil", "")), str(links.get("gcs", "")),
                  f"{d['count'] / dur:.1f}" if dur > 0 else "")
    con.print(t)

    t = Table(title=f"flight modes (from {info['mode_source']})", title_justify="left")
    for col in ("mode", "from s", "to s", "duration s"):
        t.add_column(col, justify="left" if col == "mode" else "right")
    for m in info["modes"]:
        t.add_row(m["mode"], _fmt_s(m["start_s"]), _fmt_s(m["end_s"]),
                  _fmt_s(m["end_s"] - m["start_s"]))
    con.print(t if info["modes"] else "flight modes: none logged")

    if info["tests"]:
        t = Table(title="tests", title_justify="left")
        for col in ("#", "axis", "signal", "injection", "mode", "from s", "to s", "duration s",
                    "peak"):
            t.add_column(col, justify="right" if col in ("#", "from s", "to s", "duration s",
                                                         "peak") else "left")
        for x in info["tests"]:
            t.add_row(str(x["id"]), x["axis"], x["signal"], x["injection"],
                      " > ".join(x["modes"]), _fmt_s(x["start_s"]), _fmt_s(x["end_s"]),
                      _fmt_s(x["end_s"] - x["start_s"]), f"{x['peak']:.4g}")
        con.print(t)
    else:
        con.print("tests: none run")

    t = Table(title="message loss (MAVLink sequence gaps, links and logger together)",
              title_justify="left")
    for col in ("link", "sender", "received", "lost", "repeated", "reordered"):
        t.add_column(col, justify="left" if col in ("link", "sender") else "right")
    for key, s in info["sequence"].items():
        link, ids = key.split(" ")
        note = "" if s["numbered"] else " [yellow](seq never changes: loss unknown)[/]"
        t.add_row(link, f"{ids} {s['role']}{note}", str(s["received"]), str(s["lost"]),
                  str(s["repeated"]), str(s["reordered"]))
    con.print(t)

    errs = []
    for link, d in sorted(info["logger_links"].items()):
        errs.append(f"logger tap {link}: {d.get('rx_bad', 0)} bad frames, "
                    f"{d.get('rx_unknown', 0)} unknown ids, kernel drops "
                    f"{d.get('socket_drops') if d.get('socket_drops') is not None else 'n/a'}"
                    + (f" (last error: {escape(d['last_error'])})" if d.get("last_error") else ""))
    if info["sys_status"]:
        s = info["sys_status"]
        errs.append(f"autopilot SYS_STATUS (last): errors_comm {s['errors_comm']}, "
                    f"drop_rate_comm {s['drop_rate_comm']}")
    for line in errs or ["link error counters: none logged"]:
        con.print(line)
    drops = sum(d.get("socket_drops") or 0 for d in info["logger_links"].values())
    if drops:
        # A burst of more than 255 frames hides from sequence numbers: say so.
        con.print(f"[red]the logger's tap sockets overflowed: {drops} datagrams dropped[/] "
                  "(the loss table undercounts bursts longer than 255 frames)")
    return 0


# ---------------------------------------------------------------------------
# export
# ---------------------------------------------------------------------------

def _csv_name(topic: str) -> str:
    from sil.log.format import TOPIC_PREFIX

    name = topic[len(TOPIC_PREFIX):] if topic.startswith(TOPIC_PREFIX) else topic
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name) + ".csv"


def _flat(data: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested objects (the JSON link's ``imu``) as ``imu_gyro`` columns."""
    out: dict[str, Any] = {}
    for k, v in data.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}_"))
        else:
            out[prefix + k] = v
    return out


def _columns(data: dict[str, Any]) -> list[tuple[str, int | None]]:
    cols: list[tuple[str, int | None]] = []
    for k, v in data.items():
        if isinstance(v, list):
            cols += [(k, i) for i in range(len(v))]
        else:
            cols.append((k, None))
    return cols


def _cell(v: Any) -> Any:
    return repr(v) if isinstance(v, float) else v


def _export(args: argparse.Namespace) -> int:
    import csv

    import numpy as np
    from rich.table import Table

    from kernel.files import out_dir
    from kernel.telemetry import CTRL_FIELDS
    from sil.log.reader import LogReader

    reader = LogReader(args.file)
    out: Path = out_dir(args.csv, what="--csv")
    files: dict[str, Any] = {}
    rows: dict[str, int] = {}
    try:
        for rec in reader.messages(args.topic):
            entry = files.get(rec.topic)
            if entry is None:
                path = out / _csv_name(rec.topic)
                fh = open(path, "w", newline="")
                cols = _columns(_flat(rec.data))
                w = csv.writer(fh)
                w.writerow(["log_time_s", "publish_time_s",
                            *(k if i is None else f"{k}_{i}" for k, i in cols)])
                entry = files[rec.topic] = (fh, w, cols, path)
                rows[rec.topic] = 0
            _, w, cols, _ = entry
            d = _flat(rec.data)
            cells = []
            for k, i in cols:
                v = d.get(k, "")
                cells.append(_cell(v if i is None else (v[i] if isinstance(v, list)
                                                         and i < len(v) else "")))
            w.writerow([f"{rec.log_time_ns / 1e9:.9f}", f"{rec.publish_time_ns / 1e9:.9f}",
                        *cells])
            rows[rec.topic] += 1
    finally:
        for fh, *_ in files.values():
            fh.close()
    written = [(str(e[3]), rows[t]) for t, e in sorted(files.items())]
    if args.topic is None or "mavlink/DEBUG_FLOAT_ARRAY" in args.topic:
        t_s, data = reader.ctrl()
        if t_s.size:
            path = out / "ctrl.csv"
            np.savetxt(path, np.column_stack([t_s, data]), delimiter=",", fmt="%.9g",
                       header=",".join(["t_s", *CTRL_FIELDS]), comments="")
            written.append((str(path), int(t_s.size)))
    t = Table(title=f"exported {args.file}", title_justify="left")
    t.add_column("file")
    t.add_column("rows", justify="right")
    for name, n in written:
        t.add_row(name, str(n))
    from ._text import consoles

    consoles()[0].print(t)
    return 0


# ---------------------------------------------------------------------------
# plot
# ---------------------------------------------------------------------------

_MODE_COLOURS = {
    "DISARMED": "#9e9e9e", "TAKEOFF": "#8bc34a", "HOVER": "#4caf50", "TRANSITION": "#ff9800",
    "CRUISE": "#2196f3", "BACK_TRANSITION": "#9c27b0", "LAND": "#795548", "FAILSAFE": "#f44336",
}


def _euler(quaternions: Any) -> Any:
    """Roll, pitch, yaw (rad, arrays) of body-to-NED quaternions w, x, y, z
    (one per row), by the messages' own conversion."""
    import numpy as np

    from kernel.state import quaternion_to_euler

    return np.array([quaternion_to_euler(*map(float, q)) for q in quaternions]).reshape(-1, 3).T


def _plot(args: argparse.Namespace) -> int:
    import numpy as np

    from kernel import channels
    from kernel.telemetry import Axis, Signal, ctrl_index
    from sil.log.errors import LogError
    from sil.log.format import topic_of
    from sil.log.reader import LogReader
    from sysid.segments import flight_tests

    from .aplog import actuators, attitude, is_ardupilot, mode_namer

    reader = LogReader(args.file)
    t_c, ctrl = reader.ctrl()
    act_t, act = [], []
    for rec in reader.messages(topic_of("HIL_ACTUATOR_CONTROLS")):
        act_t.append(rec.log_time_ns / 1e9)
        act.append(rec.data["controls"][:channels.N_CHANNELS])
    att: dict[str, Any] = {}
    modes, _ = _flight_modes(reader, t_c, ctrl)
    name_of = mode_namer(reader)
    if not t_c.size and is_ardupilot(reader):  # ArduPilot's own attitude, target and outputs
        att = attitude(reader)
        act_t, act = actuators(reader)
    elif t_c.size:
        for name in ("roll", "pitch", "yaw", "roll_sp", "pitch_sp", "yaw_sp"):
            att[name] = ctrl[:, ctrl_index(name)]
        att["t"] = att["t_sp"] = t_c
    else:
        states = [(r.log_time_ns / 1e9, r.data["attitude_quaternion"])
                  for r in reader.messages(topic_of("HIL_STATE_QUATERNION"))]
        targets = [(r.log_time_ns / 1e9, r.data["q"])
                   for r in reader.messages(topic_of("ATTITUDE_TARGET"))]
        if states:
            att["t"] = np.array([s[0] for s in states])
            att["roll"], att["pitch"], att["yaw"] = _euler(s[1] for s in states)
        if targets:
            att["t_sp"] = np.array([s[0] for s in targets])
            att["roll_sp"], att["pitch_sp"], att["yaw_sp"] = _euler(s[1] for s in targets)
    if not att and not act:
        raise LogError(f"{args.file}: nothing to plot (no ctrl, HIL_STATE_QUATERNION or "
                       "HIL_ACTUATOR_CONTROLS messages)")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    fig, axes = plt.subplots(6, 1, sharex=True, figsize=(13, 13),
                             gridspec_kw={"height_ratios": [2, 2, 2, 2, 2, 1]},
                             constrained_layout=True)
    for ax, axis in zip(axes[:3], ("roll", "pitch", "yaw")):
        if axis in att:
            ax.plot(att["t"], np.degrees(att[axis]), lw=1.0, label=axis)
        if axis + "_sp" in att:
            ax.plot(att["t_sp"], np.degrees(att[axis + "_sp"]), lw=1.0, ls="--",
                    label=f"{axis} setpoint")
        ax.set_ylabel(f"{axis} (deg)")
        ax.legend(loc="upper right", fontsize=8)
        ax.grid(alpha=0.3)
    if act:
        a = np.array(act)
        ta = np.array(act_t)
        for ch in (*channels.MOTORS, channels.PUSHER):
            axes[3].plot(ta, a[:, ch], lw=0.8, label=channels.NAMES[ch])
        for ch in channels.SURFACES:
            axes[4].plot(ta, a[:, ch], lw=0.8, label=channels.NAMES[ch])
    axes[3].set_ylabel("rotors, pusher (0..1)")
    axes[4].set_ylabel("surfaces (-1..1)")
    for ax in axes[3:5]:
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="upper right", fontsize=8, ncol=5)
        else:
            ax.text(0.5, 0.5, "no HIL_ACTUATOR_CONTROLS logged", transform=ax.transAxes,
                    ha="center", va="center", color="0.5")
        ax.grid(alpha=0.3)
    mode_names = [name_of(m.value) for m in modes]
    seen = []
    for m, name in zip(modes, mode_names):
        colour = _MODE_COLOURS.get(name, "#607d8b")
        for ax in axes:
            ax.axvspan(m.start_s, m.end_s, color=colour, alpha=0.12, lw=0)
        if name not in seen:
            seen.append(name)
    if modes:
        t_m = [m.start_s for m in modes] + [modes[-1].end_s]
        v_m = [m.value for m in modes] + [modes[-1].value]
        axes[5].step(t_m, v_m, where="post", color="k", lw=1.0)
        vals = sorted({m.value for m in modes})
        axes[5].set_yticks(vals, [name_of(v) for v in vals], fontsize=8)
    axes[5].set_ylabel("mode")
    axes[5].set_xlabel("simulation time (s)")
    for ft in flight_tests(t_c, ctrl):
        for ax in axes[:5]:
            ax.axvline(ft.start_s, color="k", lw=0.6, ls=":")
            ax.axvline(ft.end_s, color="k", lw=0.6, ls=":")
        label = f"{_enum_name(Axis, ft.axis)} {_enum_name(Signal, ft.signal)}"
        axes[0].annotate(label, (ft.start_s, 1.0), xycoords=("data", "axes fraction"),
                         fontsize=7, va="bottom", rotation=30)
    if seen:
        fig.legend(handles=[Patch(color=_MODE_COLOURS.get(n, "#607d8b"), alpha=0.35, label=n)
                            for n in seen], loc="outside lower center", ncol=len(seen),
                   fontsize=8)
    scenario = reader.metadata().get("session", {}).get("scenario_name", "")
    fig.suptitle(f"{args.file.name}" + (f" - {scenario}" if scenario else ""))
    from kernel.files import out_file

    out = out_file(args.output or args.file.with_suffix(".png"), what="-o")
    fig.savefig(out, dpi=110)
    plt.close(fig)
    print(f"wrote {out}")
    return 0


# ---------------------------------------------------------------------------
# recover
# ---------------------------------------------------------------------------

def _recover(args: argparse.Namespace) -> int:
    from sil.log.errors import LogError
    from sil.log.reader import LogReader
    from sil.log.recover import recover

    if not args.force:
        try:
            reader = LogReader(args.file)
        except LogError:
            pass  # damaged: what recover is for
        else:
            print(f"{args.file} is complete ({reader.message_count} messages); nothing to "
                  "recover (--force rewrites it anyway)")
            return 0
    if args.output is not None:
        from kernel.files import out_file

        out_file(args.output, what="-o")
    result = recover(args.file, args.output)
    if result.messages == 0:
        raise LogError(f"{args.file}: no complete chunk to recover ({result.stopped}); "
                       f"wrote an empty {result.path}")
    bad = f", {result.bad_chunks} damaged chunks skipped" if result.bad_chunks else ""
    end = result.end_time_ns / 1e9
    print(f"recovered {result.messages} messages in {result.chunks} chunks, up to "
          f"t = {end:.3f} s{bad} ({result.stopped}) -> {result.path}")
    return 0
