"""``v2v evaluate``: detect lamps, estimate positions, score against truth, write results.

Exit status: 0 when the run finished (bad frames are per-frame statuses, counted and printed),
2 for what stops the run (a missing or unreadable dataset, bad arguments).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from frames.errors import DatasetError
from frames.progress import Progress


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="v2v evaluate",
        description="Detect the target's two LED tail lamps in every frame of a dataset, estimate "
        "its position with the seed paper's solver (uncompensated and rolling-shutter "
        "compensated) and a continuous-time estimator, score them against truth.csv "
        "and write frames.csv, summary.json and plots.",
    )
    p.add_argument("--dataset", required=True, help="dataset folder (docs/dataset-layout.md)")
    p.add_argument("--out", default=None, help="results folder (default results/<dataset name>)")
    p.add_argument(
        "--saturation-level",
        type=float,
        default=None,
        help="pixel value at which the sensor clips (default: the frame header's "
        "declared white_level; none for a float EXR that declares none)",
    )
    p.add_argument(
        "--pixel-noise",
        default=None,
        metavar="FILE",
        help="the camera's declared photon-transfer curve, a JSON file: "
        '{"electrons_per_radiance", "read_noise_e", "full_well_e", '
        '"adc_bits"} (or the same under "sensor_noise"); the lamp fits and the '
        "bounds use it (default: the noise measured on each frame)",
    )
    p.add_argument(
        "--window",
        type=int,
        default=7,
        help="frames in the target-speed local least-squares fit (default 7)",
    )
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument(
        "--scheduler",
        default=None,
        help="address of a Dask scheduler to spread the per-frame detection over "
        "(docs/cluster.md); default: run here",
    )
    p.add_argument("-q", "--quiet", action="store_true", help="print only the headline")
    return p


def _fmt(x, unit="m"):
    return "n/a" if x is None else f"{x:.4g} {unit}"


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.window < 2:
        print("v2v evaluate: --window must be at least 2 frames", file=sys.stderr)
        return 2
    # The stage (numpy, OpenCV) only after the arguments are parsed: --help stays instant.
    from .evaluate import evaluate
    from .pixel_noise import pixel_noise_from_sensor, read_sensor_option

    pixel_noise = None
    if args.pixel_noise is not None:
        path = Path(args.pixel_noise)
        try:
            pixel_noise = pixel_noise_from_sensor(
                **read_sensor_option(path), source=f"declared ({path.name})"
            )
        except (OSError, ValueError) as e:
            print(f"v2v evaluate: --pixel-noise: {e}", file=sys.stderr)
            return 2

    bar = None

    def progress(i, n):
        nonlocal bar
        bar = bar or Progress("evaluate", n, quiet=args.quiet)
        bar.step()

    try:
        summary, out = evaluate(
            Path(args.dataset),
            None if args.out is None else Path(args.out),
            saturation_level=args.saturation_level,
            window=args.window,
            plots=not args.no_plots,
            progress=progress,
            scheduler=args.scheduler,
            pixel_noise=pixel_noise,
        )
    except DatasetError as e:
        print(f"v2v evaluate: {e}", file=sys.stderr)
        return 2
    except OSError as e:  # e.g. no Dask scheduler at --scheduler
        print(f"v2v evaluate: {e}", file=sys.stderr)
        return 2
    finally:
        if bar is not None:
            bar.finish()
    counts = ", ".join(f"{k} {v}" for k, v in sorted(summary["status_counts"].items()))
    print(
        f"dataset {summary['dataset']}: {summary['n_frames']} frames ({counts}); "
        f"{summary['n_usable']} usable"
    )
    for note in summary["notes"]:
        print(f"  note: {note}")
    sig = summary["measured_centroid_noise"]["sigma_px"]
    print(
        f"measured pixel-noise scale (continuous-time fit residuals): "
        f"{'n/a' if sig is None or sig != sig else f'{sig:.4g}'}"
    )
    if not summary["has_truth"]:
        print("no truth.csv: positions estimated, not scored")
    else:
        bins = [b for b in summary["methods"]["uncompensated"] if b != "all"] + ["all"]
        print("RMS position error [m] by |v_rel| bin [m/s]  (count)")
        head = f"  {'bin':>10s} {'n':>4s} " + " ".join(
            f"{m:>14s}" for m in ("uncompensated", "compensated", "continuous", "CRB(cont.)")
        )
        print(head)
        for b in bins:
            row = [
                summary["methods"][m][b].get("position", {}).get("rms")
                for m in ("uncompensated", "compensated", "continuous")
            ]
            row.append(summary["cramer_rao_bound"][b]["continuous"]["position"])
            n = summary["methods"]["uncompensated"][b]["count"]
            print(
                f"  {b:>10s} {n:4d} "
                + " ".join(f"{'n/a':>14s}" if x is None else f"{x:14.4g}" for x in row)
            )
        g = summary["goal"]
        if g and g["worst_ratio"] is not None:
            print(
                f"continuous-time RMS / CRB, worst bin: {g['worst_ratio']:.3f} "
                f"(goal <= 1.5: {'met' if g['met'] else 'NOT met'})"
            )
    print(
        f"results: {out}/summary.json, {out}/frames.csv"
        + "".join(f", {out}/{p}" for p in summary.get("tables", []) + summary.get("plots", []))
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
