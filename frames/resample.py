"""Vehicle signals at their own rates, resampled onto each frame's claimed time.

A signal (a logs CSV with a t_s column, or a bag's speed / IMU topic: frames.sources.base.Signal)
has samples at its own instants on its own clock. Each frame's value is the linear interpolation
(numpy.interp) between the two samples that bracket the frame's time t_frame_s; angles
(imu_*_deg) are interpolated unwrapped, so a yaw passing +-180 deg does not swing through 0. A
frame is flagged and skipped, with a reason, never extrapolated, when
  - its time is outside the signal's first to last sample, or
  - the bracketing samples lie farther than max_gap_s from it (a dropout in the log).
DEFAULT_MAX_GAP_S covers signals at 5 Hz and faster.

A time-series logs.csv: a header row with t_s (s, the vehicle's clock) and any of
SIGNAL_COLUMNS (logs.csv units: m/s, degrees in scenes.coordinates' convention), one row per
sample, any rate; other columns are ignored and named. Rows must go forward in t_s: a row at or
before the previous one is dropped and counted. A known clock offset: offset_s is added to every
t_s (camera-clock time of a log sample = t_s + offset_s). Today's one-row-per-frame logs.csv
(frame_id, t_frame_s, ...: frames.tables.LOG_COLUMNS) is read as before; logs_kind tells them apart.
A source's own speed / IMU stream on a clock a known amount off the camera's: its offset
(`--speed-offset S`, `--imu-offset S`: camera-clock time = the stream's stamp + S) is added the
same way (shifted), and the stream's clock in dataset.json says so.
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

import numpy as np

from .errors import DatasetError
from .sources.base import CLOCK_VEHICLE, Signal
from .tables import read_logs

SIGNAL_COLUMNS = ("speedometer_mps", "imu_yaw_deg", "imu_pitch_deg", "imu_roll_deg")
ANGLE_COLUMNS = ("imu_yaw_deg", "imu_pitch_deg", "imu_roll_deg")
DEFAULT_MAX_GAP_S = 0.2
PER_FRAME, TIME_SERIES = "per-frame", "time-series"


def logs_kind(path: Path) -> str:
    """PER_FRAME (a frame_id column, no t_s) or TIME_SERIES (a t_s column); DatasetError else."""
    path = Path(path)
    try:
        with open(path, newline="") as f:
            header = [h.strip() for h in next(csv.reader(f), [])]
    except (OSError, UnicodeDecodeError, csv.Error) as e:
        raise DatasetError(f"{path}: not a readable CSV file ({e})") from None
    if "t_s" in header:
        return TIME_SERIES
    if "frame_id" in header:
        return PER_FRAME
    raise DatasetError(
        f"{path}: header {','.join(header) or '(empty)'}: expected a t_s column (signals at "
        "their own rate) or frame_id, t_frame_s, ... (one row per frame)"
    )


def read_signal_log(path: Path, offset_s: float = 0.0) -> Signal:
    """A time-series logs CSV as a Signal on the vehicle clock shifted by offset_s (s).
    DatasetError names the file, line and column of what is wrong."""
    path = Path(path)
    try:
        rows = csv.reader(io.StringIO(path.read_text()))
        header = [h.strip() for h in next(rows, [])]
        columns = [c for c in SIGNAL_COLUMNS if c in header]
        if "t_s" not in header or not columns:
            raise DatasetError(
                f"{path}: header {','.join(header)}: expected t_s and at least one of "
                f"{', '.join(SIGNAL_COLUMNS)}"
            )
        wanted = ["t_s", *columns]
        idx = [header.index(c) for c in wanted]
        values, dropped, last = [], [], -math.inf
        for lineno, row in enumerate(rows, start=2):
            if not any(x.strip() for x in row):
                continue
            if len(row) != len(header):
                raise DatasetError(f"{path}:{lineno}: {len(row)} fields, expected {len(header)}")
            try:
                v = [float(row[i]) for i in idx]
            except ValueError:
                v = [math.nan]
            if not all(math.isfinite(x) for x in v):
                bad = next(c for c, i in zip(wanted, idx) if not _finite(row[i]))
                raise DatasetError(
                    f"{path}:{lineno}: column {bad} = {row[header.index(bad)]!r}: expected a "
                    "finite number"
                )
            if v[0] <= last:
                dropped.append(lineno)
                continue
            last = v[0]
            values.append(v)
    except (OSError, UnicodeDecodeError, csv.Error) as e:
        raise DatasetError(f"{path}: not a readable CSV file ({e})") from None
    if len(values) < 2:
        raise DatasetError(f"{path}: {len(values)} sample(s); expected at least 2 rows")
    data = np.asarray(values, dtype=np.float64)  # (N, 1 + len(columns))
    notes = []
    if dropped:
        notes.append(
            f"{path}: {len(dropped)} row(s) at or before the previous t_s dropped "
            f"(first: line {dropped[0]})"
        )
    ignored = [h for h in header if h not in wanted]
    if ignored:
        notes.append(f"{path}: column(s) {', '.join(ignored)} not used")
    return Signal(
        name=str(path),
        t_s=data[:, 0] + offset_s,
        clock=CLOCK_VEHICLE,
        columns={c: data[:, 1 + k] for k, c in enumerate(columns)},
        notes=tuple(notes),
    )


def _finite(text: str) -> bool:
    try:
        return math.isfinite(float(text))
    except ValueError:
        return False


def prepared(signal: Signal) -> Signal:
    """The signal with its angle columns unwrapped (deg), ready for interpolation; samples that
    do not go forward in time are a DatasetError (readers drop them first)."""
    t = np.asarray(signal.t_s, dtype=np.float64)
    if t.size < 1 or np.any(np.diff(t) <= 0) or not np.isfinite(t).all():
        raise DatasetError(f"{signal.name}: sample times are not finite and increasing")
    cols = {
        c: np.unwrap(np.asarray(v, dtype=np.float64), period=360.0)
        if c in ANGLE_COLUMNS
        else np.asarray(v, dtype=np.float64)
        for c, v in signal.columns.items()
    }
    return Signal(signal.name, t, signal.clock, cols, signal.notes)


def sample_at(signal: Signal, t: float, max_gap_s: float) -> tuple[dict | None, str]:
    """(columns at time t, "") or (None, reason): the linear interpolation between the samples
    bracketing t (signal prepared()), refused outside the samples or across a gap > max_gap_s."""
    ts = signal.t_s
    if not ts[0] <= t <= ts[-1]:
        return None, (
            f"t = {t:.6f} s is outside {signal.name} ({signal.clock}: {ts[0]:.6f} .. "
            f"{ts[-1]:.6f} s; no extrapolation)"
        )
    hi = int(np.searchsorted(ts, t, side="left"))
    lo = hi if ts[hi] == t else hi - 1
    gap = max(t - ts[lo], ts[hi] - t)
    if gap > max_gap_s:
        return None, (
            f"t = {t:.6f} s: the nearest samples of {signal.name} are {ts[hi] - ts[lo]:.3f} s "
            f"apart around it (more than --max-gap {max_gap_s:g} s from the frame)"
        )
    window = slice(lo, hi + 1)
    out = {}
    for c, v in signal.columns.items():
        x = float(np.interp(t, ts[window], v[window]))
        out[c] = wrap_deg(x) if c in ANGLE_COLUMNS else x
    return out, ""


def wrap_deg(x: float) -> float:
    """An angle in [-180, 180) deg."""
    return (x + 180.0) % 360.0 - 180.0


def coverage(signal: Signal) -> dict:
    """What a signal covers, for dataset.json and inspect: span, rate, largest gap (s, Hz)."""
    t = signal.t_s
    gaps = np.diff(t)
    return {
        "clock": signal.clock,
        "samples": int(t.size),
        "t_first_s": float(t[0]),
        "t_last_s": float(t[-1]),
        "rate_hz": float((t.size - 1) / (t[-1] - t[0])) if t.size > 1 else math.nan,
        "max_gap_s": float(gaps.max()) if gaps.size else math.nan,
    }


# The options that shift a source's signal stream onto the camera clock, by role.
OFFSET_OPTIONS = {"speed": "--speed-offset", "attitude": "--imu-offset"}


def shifted(signal: Signal, offset_s: float, option: str) -> Signal:
    """The signal with offset_s (s) added to every sample time (camera-clock time of a sample =
    its stamp + offset_s); its clock's name says so."""
    if not offset_s:
        return signal
    clock = f"{signal.clock} + {offset_s:g} s ({option})"
    return Signal(signal.name, signal.t_s + offset_s, clock, signal.columns, signal.notes)


def signal_plan(source, roles, logs, logs_offset_s, attitude_deg, stream_offsets_s=None):
    """column -> provider for SIGNAL_COLUMNS: a prepared Signal, or a constant; and the per-frame
    log table when logs is one row per frame. stream_offsets_s: role ("speed", "attitude") ->
    s added to that source stream's times (OFFSET_OPTIONS). One DatasetError lists the columns
    nobody gives; another an offset for a stream that is not imported."""
    offsets = {r: float(v) for r, v in (stream_offsets_s or {}).items() if v}
    if unknown := sorted(set(offsets) - set(OFFSET_OPTIONS)):
        raise DatasetError(f"stream offset for {', '.join(unknown)}: expected speed or attitude")
    if logs is not None and logs_kind(logs) == PER_FRAME:
        _unused_offsets(offsets, f"{logs} is one row per frame")
        return {}, read_logs(Path(logs))
    plan = {}
    if logs is not None:
        sig = prepared(read_signal_log(Path(logs), logs_offset_s))
        plan.update({c: sig for c in sig.columns})
    used = set()
    for role in ("speed", "attitude"):
        if roles.get(role) and not all(
            c in plan for c in SIGNAL_COLUMNS if (c == "speedometer_mps") == (role == "speed")
        ):
            raw = source.signal(roles[role])
            sig = prepared(shifted(raw, offsets.get(role, 0.0), OFFSET_OPTIONS[role]))
            plan.update({c: sig for c in sig.columns if c in SIGNAL_COLUMNS and c not in plan})
            used.add(role)
    _unused_offsets({r: v for r, v in offsets.items() if r not in used}, "", roles, logs)
    if attitude_deg is not None:
        for c, v in zip(SIGNAL_COLUMNS[1:], attitude_deg):
            plan.setdefault(c, float(v))
    missing = [c for c in SIGNAL_COLUMNS if c not in plan]
    if missing:
        hint = {
            "speedometer_mps": "a --logs CSV with t_s and speedometer_mps, or --speed-topic",
            "imu": "--logs columns imu_yaw_deg/imu_pitch_deg/imu_roll_deg, --imu-topic, or a "
            "fixed mount attitude --attitude YAW,PITCH,ROLL (deg)",
        }
        raise DatasetError(
            "no vehicle signal for "
            + "; ".join(
                f"{c} ({hint['speedometer_mps' if c == 'speedometer_mps' else 'imu']})"
                for c in missing
            )
        )
    return plan, None


def _unused_offsets(offsets: dict, why: str, roles=None, logs=None) -> None:
    """DatasetError for offsets of streams that are not imported (they would do nothing)."""
    if not offsets:
        return
    said = []
    for role, v in offsets.items():
        reason = why or (
            f"the {role} comes from {logs}" if logs is not None and roles.get(role) else ""
        )
        reason = reason or f"the source has no {role} stream taken"
        said.append(f"{OFFSET_OPTIONS[role]} {v:g}: no {role} stream is imported ({reason})")
    raise DatasetError("; ".join(said))


def signals_at(plan: dict, t: float, max_gap_s: float) -> tuple[dict | None, str]:
    """SIGNAL_COLUMNS at time t from their providers, or (None, why not)."""
    row, done = {}, {}
    for c, p in plan.items():
        if not hasattr(p, "t_s"):
            row[c] = p
            continue
        if id(p) not in done:
            done[id(p)] = sample_at(p, t, max_gap_s)
        values, why = done[id(p)]
        if values is None:
            return None, why
        row[c] = values[c]
    return row, ""


def signal_clocks(frame_clock: str, plan: dict, logs, logs_offset_s: float) -> dict:
    """dataset.json "clocks": which clock each stream's times are on."""
    out = {"frames": frame_clock}
    for c, p in plan.items():
        if not hasattr(p, "t_s"):
            out[c] = "constant (--attitude)"
        elif logs is not None and p.name == str(logs):
            out[c] = f"{p.clock} ({logs} t_s + {logs_offset_s:g} s)"
        else:
            out[c] = f"{p.clock} ({p.name})"
    return out
