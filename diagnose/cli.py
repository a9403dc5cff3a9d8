"""``v2v diagnose``: compare a model with a dataset, rank the missing effects, show the ladder.

  v2v diagnose --dataset DIR --model NAME|PATH [--out DIR] [--add EFFECT[:p=v,...]] ...
      [--rank] [--null-runs N] [--images N] [--noise-floors measured|constant] [--quiet]
      [--information-share S] [--scheduler ADDRESS] [--rank-leftover]
  v2v diagnose --params [--model NAME|PATH]

Without --add it ranks every library effect the model lacks and walks the ladder of those it
selects. With --add it walks the ladder of the effects given, in that order: each step fits
the added effect on the model so far, then refits all added effects together; values given as
EFFECT:p=v stay fixed. --add skips the ranking unless --rank is given. Progress goes to stderr.

A model is a JSON file {"name", "effects": [{"name", "params", "file"?}]} in models/ (by name) or
at a path. Writes OUT/report.html, OUT/*.png, OUT/diagnosis.json (ranking, fitted values and
errors, per-frame residuals with context, the ladder, every parameter of the final model).
--params lists every effect's parameters, one line each (the model's effects at its values,
then the rest of the library at its defaults: value, unit, range, fitted or held) and exits.
"""

from __future__ import annotations

import argparse
import sys


def count_arg(text: str) -> int:
    """argparse type: a whole number >= 0."""
    try:
        n = int(text)
    except ValueError:
        n = -1
    if n < 0:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 0, got {text!r}")
    return n


def share_arg(text: str) -> float:
    """argparse type: a share 0 < s <= 1."""
    try:
        s = float(text)
    except ValueError:
        s = -1.0
    if not 0.0 < s <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a share 0 < S <= 1, got {text!r}")
    return s


def main(argv=None) -> int:
    # The module docstring without its reStructuredText markup is the command's description.
    ap = argparse.ArgumentParser(
        prog="v2v diagnose",
        description=__doc__.replace("``", ""),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument(
        "--dataset",
        metavar="DIR",
        help="dataset folder to diagnose (docs/dataset-layout.md), with truth.json "
        "(rendered) or a sampled reference in truth.csv (real recordings)",
    )
    ap.add_argument("--model", default="paper", help="name in models/ or a path (default paper)")
    ap.add_argument(
        "--out", default=None, help="report folder (default results/diagnose/<dataset>)"
    )
    ap.add_argument(
        "--add",
        action="append",
        default=[],
        help="EFFECT or EFFECT:param=value,...: re-evaluate with it added (fitted values "
        "when none are given); repeat for a ladder",
    )
    ap.add_argument(
        "--rank",
        action="store_true",
        help="rank the library's effects too when --add is given (always without --add)",
    )
    ap.add_argument(
        "--quiet", action="store_true", help="no progress on stderr, no summary on stdout"
    )
    ap.add_argument(
        "--null-runs",
        type=count_arg,
        default=4,
        metavar="N",
        help="noise-only simulations for calibrating p-values (>= 0, default 4)",
    )
    ap.add_argument(
        "--images",
        type=count_arg,
        default=2,
        metavar="N",
        help="worst frames rendered at image level (>= 0, default 2)",
    )
    ap.add_argument(
        "--noise-floors",
        choices=("measured", "constant"),
        default="measured",
        help="the residuals' noise floors: measured on the dataset (default; "
        "diagnose/noise.py) or the constants calibrated on 360 x 240 renders",
    )
    ap.add_argument(
        "--information-share",
        type=share_arg,
        default=0.95,
        metavar="S",
        help="from 240 frames on, rank on the frames keeping this share of every candidate "
        "parameter's Fisher information and confirm the chosen effects on all frames "
        "(default 0.95; 1: rank on all frames; diagnose/subsample.py)",
    )
    ap.add_argument(
        "--rank-leftover",
        action="store_true",
        help="rank the rest once more where the chosen effects already bring the model to the "
        "declared noise level (a table of what comes next; nothing is chosen there, so by "
        "default that round is skipped)",
    )
    ap.add_argument(
        "--scheduler",
        help="address of a Dask scheduler the candidate fits and noise-only runs go to",
    )
    ap.add_argument(
        "--params",
        action="store_true",
        help="list every effect's parameters (name, value, unit, range, fitted or "
        "held), the model's first, and exit",
    )
    ap.add_argument(
        "--cross-validate",
        action="store_true",
        help="fit the chosen effects on half of the tracks (alternately; one track: half its "
        "time) and predict the other half: prediction vs fit chi2/dof, parameter differences "
        "in sigmas, effects significant in one half only; a periodic fit must reproduce",
    )
    a = ap.parse_args(argv)
    if not a.params and a.dataset is None:
        ap.error("the following arguments are required: --dataset")
    # (after the arguments: `v2v diagnose --help` and a usage error stay instant)
    from effects.base import EffectError
    from .model_spec import AddError, ModelError, load_model, parse_adds
    from effects.threads import worker_threads

    from .parallel import WorkersError, workers
    from .text import parameters_text

    if a.params:
        try:
            print(parameters_text(load_model(a.model)))
        except (ModelError, EffectError) as e:
            print(f"v2v diagnose: error: {e}", file=sys.stderr)
            return 2
        return 0
    try:  # bad --add values, models and worker counts fail before any heavy import or work
        parse_adds(a.add, [e.get("name") for e in load_model(a.model)["effects"]])
        workers()
        worker_threads()  # (a bad $V2V_THREADS: one line here, not a worker's traceback)
    except (AddError, ModelError, EffectError, WorkersError, ValueError) as e:
        print(f"v2v diagnose: error: {e}", file=sys.stderr)
        return 2
    from frames.errors import DatasetError
    from scenes.config import ConfigError

    from .pipeline import run

    try:
        run(
            a.dataset,
            a.model,
            a.out,
            a.add,
            a.null_runs,
            a.images,
            quiet=a.quiet,
            rank=True if a.rank or not a.add else False,
            noise_floors=a.noise_floors,
            cross_validate=a.cross_validate,
            information_share=a.information_share,
            scheduler=a.scheduler,
            rank_leftover=a.rank_leftover,
        )
    except (AddError, ModelError, DatasetError, EffectError, ConfigError) as e:
        print(f"v2v diagnose: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
