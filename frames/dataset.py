"""A dataset folder: where each file lives and how to open one (docs/dataset-layout.md).

<dataset>/dataset.json   what the dataset is: lamps, camera, config used (optional keys)
<dataset>/frames/*.exr   one EXR per frame, named <frame_id>.exr
<dataset>/logs.csv       the estimating vehicle's sensor logs, one row per frame
<dataset>/truth.csv      ground truth per frame (absent for real data)
<dataset>/truth.json     continuous ground truth: trajectories, render-side effects
<dataset>/checksums.sha256  sha256 of each finished frame (``sha256sum -c`` format)
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from .errors import DatasetError
from .tables import read_logs, read_truth

DATASET_SCHEMA = "v2v-dataset/1"
DATASET_JSON = "dataset.json"
FRAMES_DIR = "frames"
LOGS_CSV = "logs.csv"
TRUTH_CSV = "truth.csv"
TRUTH_JSON = "truth.json"
CHECKSUMS = "checksums.sha256"

# What an estimator assumes when a real camera's dataset.json does not say (the paper's lamps).
DEFAULT_LAMPS = {"separation_m": 1.0, "diameter_m": 0.10, "height_m": 0.8}


def frame_path(root: Path, frame_id: str) -> Path:
    return Path(root) / FRAMES_DIR / f"{frame_id}.exr"


@dataclass
class Dataset:
    root: Path
    info: dict  # dataset.json (or {} for a bare folder)
    frame_paths: dict  # frame_id -> Path, sorted by id
    logs: dict  # column -> array (tables.LOG_COLUMNS)
    truth: dict | None = None  # column -> array, or None without ground truth
    notes: list = field(default_factory=list)  # what was assumed while opening
    # frame_id -> first row, per table, built at the first lookup (a search per lookup made
    # every per-frame loop quadratic in the frames): {table name: (its frame_id array, index)}
    _rows: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def name(self) -> str:
        return self.info.get("name") or self.root.name

    @property
    def lamps(self) -> dict:
        return {**DEFAULT_LAMPS, **self.info.get("lamps", {})}

    def log_row(self, frame_id: str) -> dict | None:
        """The sensor-log row of a frame as a dict, or None if the log has no such row."""
        return self._row("logs", self.logs, frame_id)

    def truth_row(self, frame_id: str) -> dict | None:
        return None if self.truth is None else self._row("truth", self.truth, frame_id)

    def _row(self, name: str, table: dict, frame_id: str) -> dict | None:
        """The table's first row of frame_id as a dict, or None."""
        ids = table["frame_id"]
        built = self._rows.get(name)
        if built is None or built[0] is not ids:  # (a table replaced since: index it again)
            index = {}
            for i, f in enumerate(ids.tolist() if hasattr(ids, "tolist") else ids):
                index.setdefault(f, i)
            built = self._rows[name] = (ids, index)
        i = built[1].get(frame_id)
        if i is None:
            return None
        return {k: (v[i].item() if hasattr(v[i], "item") else v[i]) for k, v in table.items()}


def open_dataset(root: Path) -> Dataset:
    """Open a dataset folder. Requires frames/ and logs.csv; dataset.json and truth are optional.

    Raises DatasetError naming the file for a missing folder, an unreadable dataset.json,
    logs.csv or truth.csv. Frames themselves are read later, one by one (frames.exr).
    """
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"{root}: no such dataset folder (make render-dataset writes one)")
    notes = []
    info = {}
    jpath = root / DATASET_JSON
    if jpath.exists():
        try:
            info = json.loads(jpath.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise DatasetError(f"{jpath}: not valid JSON ({e})") from None
        if not isinstance(info, dict):
            raise DatasetError(f"{jpath}: expected a JSON object")
        lamps = info.get("lamps", {})
        if not isinstance(lamps, dict) or not all(
            isinstance(lamps.get(k, 1.0), (int, float)) and lamps.get(k, 1.0) > 0
            for k in DEFAULT_LAMPS
        ):
            raise DatasetError(
                f"{jpath}: 'lamps' must map separation_m, diameter_m, height_m to "
                f"positive numbers; got {lamps!r}"
            )
        per_track = lamps.get("per_track", {})
        bad = [
            k
            for k, v in (per_track.items() if isinstance(per_track, dict) else [("", None)])
            if not isinstance(v, dict)
            or not all(
                (k2 in DEFAULT_LAMPS and isinstance(x, (int, float)) and x > 0)
                or (k2 == "target" and isinstance(x, str) and x)
                for k2, x in v.items()
            )
        ]
        if bad:
            raise DatasetError(
                f"{jpath}: 'lamps.per_track' must map track ids to separation_m, diameter_m, "
                f'height_m as positive numbers (and optionally a "target" name); track(s) '
                f"{bad} are not: {per_track!r}"
            )
    else:
        notes.append(f"{jpath} not found: assuming the paper's lamps {DEFAULT_LAMPS}")
    fdir = root / FRAMES_DIR
    if not fdir.is_dir():
        raise DatasetError(f"{fdir}: no frames folder")
    frame_paths = {
        p.stem: p for p in sorted(fdir.iterdir()) if p.is_file() and not p.name.startswith(".tmp-")
    }
    non_exr = [p.name for p in frame_paths.values() if p.suffix.lower() != ".exr"]
    if non_exr:
        notes.append(
            f"{fdir}: {len(non_exr)} file(s) without the .exr suffix are read as frames "
            f"and will be reported if unreadable: {', '.join(non_exr[:5])}"
        )
    logs = read_logs(root / LOGS_CSV)
    truth = read_truth(root / TRUTH_CSV) if (root / TRUTH_CSV).exists() else None
    if truth is None:
        notes.append(f"{root / TRUTH_CSV} not found: positions are estimated but not scored")
    return Dataset(
        root=root, info=info, frame_paths=frame_paths, logs=logs, truth=truth, notes=notes
    )
