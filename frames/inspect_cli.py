"""``v2v inspect SOURCE [--logs logs.csv] [--image-topic T ...] [--json]``: what a recording holds.

Every stream of the source (frames/sources: a folder of images, a ROS bag, a video) with its
kind, type, encoding, message count, rate, time span and clock, its largest gap between
messages, and where a stream has both header stamps and receive times their difference
(latency: median, jitter: 1.4826 x MAD); then which stream `v2v import` would take for images,
speed, attitude and reference (the same --image-topic, --speed-topic, --imu-topic, --gnss-topic
choose), and with --logs how a logs CSV covers the recording (rate, span, largest gap).
Nothing is decoded beyond what the reader needs to count and time the messages.

Exit status: 0, or 2 for a source that cannot be read (one line saying why).
"""

from __future__ import annotations

import argparse
import json
import math
import sys

from .errors import DatasetError
from .import_cli import add_topic_options, topics_of

# The roles shown, and what import falls back on when the source has no such stream.
_WITHOUT = {
    "images": "nothing to import",
    "camera_info": "camera.json gives the intrinsics",
    "speed": "--logs (speedometer_mps) needed",
    "attitude": "--logs (imu_*_deg) or --attitude needed",
    "reference": "--truth or --gnss/--vehicle, or none (diagnose fits the motion)",
}


def inspect_source(path, topics: dict | None = None, logs=None, logs_offset_s: float = 0.0):
    """{"source", "kind", "streams": [StreamInfo as dict + rate_hz], "takes": {role: name},
    "notes": [...], "logs": coverage or None}. DatasetError for an unreadable source."""
    import dataclasses

    from .gnss_fix import fix_topics
    from .odometry_ref import odometry_pair
    from .resample import TIME_SERIES, coverage, logs_kind, read_signal_log
    from .sources import choose_streams, open_source

    source = open_source(path)
    streams = source.streams()
    takes, notes = choose_streams(streams, topics)
    if sum(s.kind == "gnss" for s in streams) == 2:  # both vehicles' fixes (frames/gnss_fix.py)
        try:
            ego, target = fix_topics(streams, None)
        except DatasetError:
            pass
        else:
            takes["reference"] = f"{ego} (ego) + {target} (target), with --vehicle vehicle.json"
            notes = [n for n in notes if not n.startswith("reference: ")]
    elif not takes.get("reference"):  # both cars' odometry (frames/odometry_ref.py)
        try:
            ego, target = odometry_pair(streams, None)
        except DatasetError:
            pass
        else:
            takes["reference"] = (
                f"{ego} (ego) + {target} (target) if both are in one world frame, with "
                "--vehicle vehicle.json"
            )
    rows = [{**dataclasses.asdict(s), "rate_hz": s.rate_hz} for s in streams]
    out = {"source": str(path), "kind": source.kind, "streams": rows, "takes": takes}
    out["notes"], out["logs"] = notes, None
    if logs is not None:
        if logs_kind(logs) == TIME_SERIES:
            sig = read_signal_log(logs, logs_offset_s)
            out["logs"] = {"path": str(logs), "columns": list(sig.columns), **coverage(sig)}
            notes.extend(sig.notes)
        else:
            out["logs"] = {"path": str(logs), "columns": "one row per frame"}
    return out


def _num(v, fmt: str = ".3f") -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, fmt)


def _logs_give(logs: dict, role: str) -> bool:
    """Whether the logs CSV carries the signal of a role (speed, attitude)."""
    cols = logs["columns"]
    if isinstance(cols, str):  # one row per frame: every signal column
        return role in ("speed", "attitude")
    want = {
        "speed": ("speedometer_mps",),
        "attitude": ("imu_yaw_deg", "imu_pitch_deg", "imu_roll_deg"),
    }
    return any(c in cols for c in want.get(role, ()))


def format_inspection(d: dict) -> str:
    """The human-readable listing of inspect_source's result."""
    head = ("stream", "kind", "type", "encoding", "count", "rate Hz", "first s", "last s")
    head += ("max gap s", "latency ms", "jitter ms", "clock")
    table = [head]
    for s in d["streams"]:
        table.append(
            (
                s["name"],
                s["kind"],
                s["type"],
                s["encoding"] or "-",
                str(s["count"]),
                _num(s["rate_hz"], ".2f"),
                _num(s["t_first_s"], ".6f"),
                _num(s["t_last_s"], ".6f"),
                _num(s["max_gap_s"], ".4f"),
                _num(s["latency_s"] * 1e3 if math.isfinite(s["latency_s"]) else math.nan, ".3f"),
                _num(s["latency_jitter_s"] * 1e3, ".3f"),
                s["clock"] or "-",
            )
        )
    widths = [max(len(r[i]) for r in table) for i in range(len(head))]
    lines = [f"{d['source']} ({d['kind']})", ""]
    lines += ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in table]
    for s in d["streams"]:
        lines += [f"  {s['name']}: {n}" for n in s["notes"]]
    lines += ["", "import would take:"]
    for role, name in d["takes"].items():
        if not name and d["logs"] and _logs_give(d["logs"], role):
            name = f"(from --logs {d['logs']['path']})"
        lines.append(f"  {role:12s} {name or '(none: ' + _WITHOUT[role] + ')'}")
    if d["logs"]:
        lg = d["logs"]
        if isinstance(lg["columns"], str):
            lines.append(f"  {'signals':12s} {lg['path']} ({lg['columns']})")
        else:
            lines.append(
                f"  {'signals':12s} {lg['path']}: {', '.join(lg['columns'])}; {lg['samples']} "
                f"samples at {_num(lg['rate_hz'], '.1f')} Hz, {lg['t_first_s']:.6f} .. "
                f"{lg['t_last_s']:.6f} s ({lg['clock']}), largest gap {lg['max_gap_s']:.4f} s"
            )
    lines += [f"note: {n}" for n in d["notes"]]
    return "\n".join(lines) + "\n"


def _json_safe(x):
    """NaN -> null (strict JSON), through dicts and lists."""
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_safe(v) for v in x]
    return None if isinstance(x, float) and not math.isfinite(x) else x


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        prog="v2v inspect",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("source", help="folder of images, ROS bag, or video file")
    ap.add_argument("--logs", default=None, help="a logs CSV to show beside the source")
    ap.add_argument("--logs-offset", type=float, default=0.0, help="s added to the logs' t_s")
    ap.add_argument("--json", action="store_true", help="the listing as JSON on stdout")
    add_topic_options(ap)
    a = ap.parse_args(argv)
    try:
        d = inspect_source(a.source, topics_of(a), a.logs, a.logs_offset)
    except DatasetError as e:
        print(f"v2v inspect: {e}", file=sys.stderr)
        return 2
    if a.json:
        print(json.dumps(_json_safe(d), indent=1, default=str))
    else:
        sys.stdout.write(format_inspection(d))
    return 0
