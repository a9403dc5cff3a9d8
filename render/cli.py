"""``v2v render-dataset``: render a dataset from a preset or config file, with overrides."""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path

from effects.base import EffectError
from frames.errors import DatasetError
from scenes.config import ConfigError, ReadoutOverrunWarning, apply_overrides, load_config
from scenes.presets import preset


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="v2v render-dataset",
        description=(
            "Render rolling-shutter EXR frames, sensor logs and ground truth "
            "(layout: docs/dataset-layout.md). Rerunning on the same --out completes it."
        ),
    )
    p.add_argument(
        "--preset",
        default="paper",
        help="starting config (default: paper; others: paper-sweep, realistic, small)",
    )
    p.add_argument("--config", type=Path, help="a JSON config file used instead of the preset")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a config value, e.g. --set shutter.readout_s=0.016 "
        "--set sweep.n_frames=36 (repeatable; VALUE is JSON or a string)",
    )
    p.add_argument("--out", type=Path, help="dataset folder (default: data/<name>)")
    p.add_argument("--scheduler", help="address of a Dask scheduler to spread frames over")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--print-config", action="store_true", help="print the resolved config and exit")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.config:
            try:
                raw = json.loads(args.config.read_text())
            except (OSError, json.JSONDecodeError) as e:
                raise ConfigError(f"{args.config}: cannot read a JSON config ({e})") from None
        else:
            raw = preset(args.preset)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", ReadoutOverrunWarning)
            cfg = load_config(apply_overrides(raw, args.overrides))
        for w in caught:
            bar = "!" * 78
            print(f"{bar}\nWARNING: {w.message}\n{bar}", file=sys.stderr)
        if args.print_config:
            print(json.dumps(cfg.to_dict(), indent=1))
            return 0
        out = args.out or Path("data") / cfg.name
        # The renderer (numpy, Mitsuba) only after the arguments are parsed: --help stays instant.
        from .dataset import render_dataset

        report = render_dataset(
            cfg,
            out,
            quiet=args.quiet,
            scheduler=args.scheduler,
            notes=[str(w.message) for w in caught],
        )
    except (ConfigError, DatasetError, KeyError) as e:
        msg = e.args[0] if isinstance(e, KeyError) and e.args else e
        print(f"v2v render-dataset: error: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(
            "v2v render-dataset: interrupted; finished frames are kept, rerun the same "
            "command to complete the dataset",
            file=sys.stderr,
        )
        return 130
    except OSError as e:  # disk full or unwritable --out while writing the dataset's files
        print(f"v2v render-dataset: error: {e}", file=sys.stderr)
        return 2
    except Exception as e:
        if isinstance(e, EffectError):
            print(f"v2v render-dataset: error: {e}", file=sys.stderr)
            return 2
        raise
    n_total = len(report.rendered) + len(report.skipped) + len(report.failed)
    print(
        f"{out}: {n_total} frames ({len(report.rendered)} rendered now, "
        f"{len(report.skipped)} already complete, {len(report.failed)} failed) in "
        f"{report.seconds:.1f} s; log: {out / 'render.log'}"
    )
    for fid, why in report.failed.items():
        print(f"  FAILED {fid}: {why}", file=sys.stderr)
    return 1 if report.failed else 0
