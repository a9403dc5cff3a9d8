"""``v2v verify --dataset DIR`` (or ``v2v verify DIR``): the command over frames.verify's checks.

Exit status: 0 clean (warnings allowed), 1 problems found, 2 the folder is not a dataset.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="v2v verify",
        description=(
            "Check a dataset: every frame present once, readable, matching its checksum and header, "
            "logs and truth complete. Exit 0 clean, 1 problems, 2 not a dataset."
        ),
    )
    # --dataset DIR as in every other stage; the positional form is kept for existing scripts.
    p.add_argument("dataset", type=Path, nargs="?", help="dataset folder (same as --dataset)")
    p.add_argument(
        "--dataset",
        type=Path,
        dest="dataset_opt",
        metavar="DIR",
        help="dataset folder (docs/dataset-layout.md)",
    )
    p.add_argument(
        "--headers-only",
        action="store_true",
        help="read headers and checksums only, not pixels (faster)",
    )
    p.add_argument("--quiet", action="store_true", help="print only the problems")
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if (args.dataset is None) == (args.dataset_opt is None):
        parser.error("give the dataset folder once: --dataset DIR (or as the only argument)")
    args.dataset = args.dataset or args.dataset_opt
    from .verify import NotADataset, verify_dataset  # (after parsing: --help without numpy)

    try:
        report = verify_dataset(args.dataset, read_pixels=not args.headers_only)
    except NotADataset as e:
        print(f"v2v verify: error: {e}", file=sys.stderr)
        return 2
    if args.quiet:
        for p in report.problems:
            print(p)
    else:
        print(report.summary())
    return 0 if report.ok else 1
