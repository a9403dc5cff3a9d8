"""The pipeline from Python (notebooks, scripts): the same stages as the ``v2v`` command, with
results as tidy pandas DataFrames (estimate.tables, diagnose.tables) instead of printed text.

    import v2v
    root = v2v.render_dataset("data/small", preset="small", overrides=["sweep.n_frames=4"])
    ev = v2v.evaluate(root)                      # ev.estimates: one row per frame x method
    dg = v2v.diagnose(root, model="paper")       # dg.residuals, dg.ranking, dg.ladder
    v2v.report(dg.out)                           # the report redrawn from diagnosis.json alone
    v2v.parameters("paper")                      # every effect parameter of a model, one row each

Every function writes what its command writes (the dataset folder, results/...), so a notebook
and the command line see the same files. Each function imports its stage when called, on
purpose: ``import v2v`` stays cheap (no numpy, pandas, Mitsuba or OpenCV until a stage runs).
Errors are the stages' own: DatasetError (frames), ConfigError (scenes.config), EffectError
(effects.base), ModelError (diagnose.model_spec).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path


@dataclass
class Evaluation:
    """What ``evaluate`` found: summary.json's content, the tidy tables, the results folder."""

    summary: dict
    frames: object  # pandas.DataFrame, one row per frame
    lamps: object  # one row per frame x lamp
    estimates: object  # one row per frame x method
    out: Path

    def rms_by_method(self):
        """RMS position error per method over usable frames with truth, metres (a Series)."""
        e = self.estimates.merge(self.frames[["frame_id", "usable"]], on="frame_id")
        e = e[e["usable"] & e["err_m"].notna()]
        return (
            e.groupby("method")["err_m"]
            .apply(lambda x: float((x**2).mean() ** 0.5))
            .rename("rms_err_m")
        )


@dataclass
class Diagnosis:
    """What ``diagnose`` found: diagnosis.json's content, the tidy tables, the report folder."""

    result: dict
    residuals: object  # pandas.DataFrame, one row per frame x lamp
    frames: object  # one row per frame
    ranking: object  # one row per candidate effect x fitted parameter
    ladder: object  # one row per ladder step
    ladder_strata: object  # one row per ladder step x stratum
    out: Path
    attributed: list = field(default_factory=list)  # the effects found missing

    @property
    def report(self) -> Path:
        return self.out / "report.html"


def render_dataset(
    out, preset: str = "small", overrides=(), *, config: dict | None = None, quiet: bool = True
) -> Path:
    """Render (or complete) a dataset into folder ``out``; returns its path.

    preset: a name from scenes.presets (paper, paper-sweep, realistic, small); config: a config
    dict used instead of it. overrides: "key=value" strings as ``--set`` takes them. Raises
    ConfigError for a bad config, DatasetError when ``out`` holds another config's dataset or
    when frames failed (named in the message).
    """
    from frames.errors import DatasetError
    from render.dataset import render_dataset as _render
    from scenes.config import apply_overrides, load_config
    from scenes.presets import preset as _preset

    cfg = load_config(
        apply_overrides(config if config is not None else _preset(preset), list(overrides))
    )
    report = _render(cfg, Path(out), quiet=quiet)
    if report.failed:
        raise DatasetError(
            f"{out}: {len(report.failed)} frame(s) failed: "
            + "; ".join(f"{k}: {v}" for k, v in report.failed.items())
        )
    return Path(out)


def open_dataset(root):
    """frames.dataset.open_dataset: the dataset's info, frame paths, logs and truth tables."""
    from frames.dataset import open_dataset as _open

    return _open(Path(root))


def read_frame(path):
    """frames.exr.read_frame: header (FrameMeta) and pixels (rgb: (H, W, 3) linear radiance,
    W m^-2 sr^-1; layers: lamp_mask, row_start_s)."""
    from frames.exr import read_frame as _read

    return _read(Path(path))


def evaluate(
    dataset,
    out=None,
    *,
    saturation_level: float | None = None,
    window: int = 7,
    plots: bool = False,
) -> Evaluation:
    """Detect, estimate and score every frame (``v2v evaluate``); returns an Evaluation.
    Writes out (default results/<dataset name>/): frames.csv, summary.json, *.parquet; the
    tables returned are those Parquet files read back."""
    import pandas as pd
    from estimate.evaluate import evaluate as _evaluate

    summary, out = _evaluate(
        Path(dataset),
        None if out is None else Path(out),
        saturation_level=saturation_level,
        window=window,
        plots=plots,
    )
    t = {n: pd.read_parquet(Path(out) / f"{n}.parquet") for n in ("frames", "lamps", "estimates")}
    return Evaluation(summary=summary, out=Path(out).resolve(), **t)


def diagnose(
    dataset,
    model: str = "paper",
    out=None,
    *,
    add=(),
    null_runs: int = 4,
    images: int = 0,
    rank: bool | None = None,
) -> Diagnosis:
    """Compare a model with a dataset (``v2v diagnose``): rank the missing effects, run the
    ladder (model, then each effect of ``add`` -- names or "name:param=value" -- or, without
    ``add``, the chosen effects). rank: rank too when ``add`` is given (default: only without
    ``add``, as on the command line). images: worst frames re-rendered at image level for the
    report (0 by default here: it costs a render each). Writes the report folder (default
    results/diagnose/<dataset name>) and returns a Diagnosis."""
    from diagnose.pipeline import run
    from diagnose.tables import diagnosis_tables

    result = run(str(dataset), model, out, list(add), null_runs, images, quiet=True, rank=rank)
    result = json.loads(json.dumps(result, default=float))  # as diagnosis.json holds it
    out = Path(out) if out is not None else Path("results") / "diagnose" / Path(dataset).name
    out = out.resolve()
    t = diagnosis_tables(result)
    return Diagnosis(
        result=result,
        out=out,
        attributed=result["summary"]["verdict"]["attributed"],
        frames=t["diagnose_frames"],
        **{k: t[k] for k in ("residuals", "ranking", "ladder", "ladder_strata")},
    )


def report(out, dataset=None, *, images: int | None = None) -> Path:
    """``v2v report``: redraw the report in ``out`` (a diagnose folder) from its diagnosis.json
    and the dataset it names (or ``dataset``), fitting nothing; returns report.html's path.
    images: worst frames re-rendered (default: as diagnosis.json says, else 2)."""
    from .redraw import rebuild

    return rebuild(Path(out), dataset, images)


def ladder(dataset, model: str = "paper", add=(), *, out=None, null_runs: int = 4):
    """The ladder alone: position and centroid errors for the model, then with each effect of
    ``add`` added in turn (fitted values unless given), one row per step (a DataFrame)."""
    return diagnose(dataset, model, out, add=add, null_runs=null_runs).ladder


def parameters(model_or_effects="paper"):
    """Every parameter of a model's effects as a DataFrame, one row each (effects.base.traverse):
    effect, parameter, value, unit, lo, hi, role ("fitted" by diagnose or "held"), doc.

    model_or_effects: a model's name or path (models/, as ``--model`` takes it), a model dict
    {"effects": [...]}, or a list of effects (effects.base.Effect objects or their
    {"name", "params"} dicts, e.g. a ladder step's "effects" in diagnosis.json). Raises
    ModelError for a model that cannot be read, EffectError for an unknown effect."""
    import pandas as pd
    from diagnose.model_spec import load_model
    from effects.base import Effect, traverse
    from effects.loading import load_effect

    spec = model_or_effects
    if isinstance(spec, (str, Path)):
        spec = load_model(str(spec))
    if isinstance(spec, dict):
        spec = spec.get("effects", [])
    effects = [e if isinstance(e, Effect) else load_effect(dict(e)) for e in spec]
    return pd.DataFrame(traverse(effects), columns=PARAMETER_COLUMNS)


# effects.base.traverse's row keys, the columns of parameters()' DataFrame.
PARAMETER_COLUMNS = ["effect", "parameter", "value", "unit", "lo", "hi", "role", "doc"]


def show(frame, out) -> Path:
    """``v2v show``: write a frame's annotated preview PNG to ``out``, the lamps marked where
    ``evaluate``'s detector (estimate.detect.detect_lamps) finds them; returns the path."""
    from estimate.detect import detect_lamps
    from .preview import show_frame

    return Path(show_frame(Path(frame), Path(out), detect_lamps)["out"])
