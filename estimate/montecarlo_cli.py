"""``v2v montecarlo``: the estimators' Cramér-Rao bounds checked by Monte Carlo on a noise-free
dataset (rendered without sensor_noise, with truth.csv): a sensor's Poisson-Gaussian noise chain
(the sensor_noise effect, its parameters declared in a JSON file or the built-in IMX-like one)
drawn over every frame N times, both estimators run on every draw
(estimate.montecarlo.dataset_noise_draws), and per track: each estimator's spread against its
bound, its mean error (bias) in sigma, and the track's mean error against the per-frame bound
(the number averaging frames cannot remove). Writes montecarlo.json; prints the table.

Exit status: 0 when the check ran (tracks whose draws failed are listed with their reasons),
2 for what stops it (no dataset, no truth, a dataset rendered with sensor noise, bad arguments).

numpy and the stage are imported inside the functions, after the arguments are parsed, so
that --help and argument errors are instant (v2vcli).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from effects.loading import load_effect, load_library
from frames.atomic import write_text_atomic
from frames.errors import DatasetError
from frames.progress import Progress

# The IMX-like chain docs/estimation-results.md's tables use: 10 000 e- per unit radiance, 5 e- read
# noise, a 60 000 e- well on a 16-bit ADC (dark current off: 1 ms exposures).
DEFAULT_SENSOR = {
    "electrons_per_radiance": 10000.0,
    "read_noise_e": 5.0,
    "full_well_e": 60000.0,
    "adc_bits": 16.0,
}


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="v2v montecarlo", description=__doc__.split("\n\n")[0].split(": ", 1)[1]
    )
    p.add_argument("--dataset", required=True, help="noise-free dataset folder with truth.csv")
    p.add_argument(
        "--sensor",
        default=None,
        metavar="FILE",
        help="the noise drawn and declared to the lamp fits, a JSON file "
        '{"electrons_per_radiance", "read_noise_e", "full_well_e", "adc_bits"} '
        "(evaluate --pixel-noise's format; default: "
        + ", ".join(f"{k} {v:g}" for k, v in DEFAULT_SENSOR.items())
        + ")",
    )
    p.add_argument("--draws", type=int, default=200, help="noise draws per track (default 200)")
    p.add_argument(
        "--seed", type=int, default=0, help="seed of the first track's draws (default 0)"
    )
    p.add_argument(
        "--window",
        type=int,
        default=7,
        help="frames in the paper estimator's target-speed fit (default 7)",
    )
    p.add_argument(
        "--out", default=None, help="results folder (default results/montecarlo/<dataset name>)"
    )
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    return p


def _span(a) -> str:
    import numpy as np

    a = np.asarray(a, dtype=float)
    return f"{np.nanmin(a):.2f}-{np.nanmax(a):.2f}"


def _pair(v, se=None) -> str:
    """x, y as printed (montecarlo.json's null, a NaN, as nan)."""
    import numpy as np

    if v is None:
        return "n/a"
    s = ", ".join(f"{x:+.2f}" for x in np.asarray(v, dtype=float))
    return s if se is None else f"{s} (se {np.nanmax(np.asarray(se, dtype=float)):.2f})"


def table(tracks: list[dict]) -> str:
    """The check as printed: one line per track and estimator."""
    import numpy as np

    lines = [
        f"{'track':>6s} {'range m':>8s} {'lat m':>6s} {'v_rel':>6s} {'draws':>9s} {'estimator':>12s} "
        f"{'spread/bound':>13s} {'|bias|/sd max':>14s} {'track mean / frame bound: x, y':>32s} "
        f"{'noise-free':>14s}"
    ]
    for r in tracks:
        if "range_m" not in r:
            lines.append(f"{str(r['track']):>6s} every frame left out: {r['frames_left_out']}")
            continue
        head = (
            f"{str(r['track']):>6s} {r['range_m']:8.1f} {r['lateral_m']:6.1f} {r['v_rel_mps']:6.1f} "
            f"{r['n_ok']:>4d}/{r['n_draws']:<4d}"
        )
        for fid, why in r["frames_left_out"].items():
            lines.append(f"{head} frame {fid} left out: {why}")
        if "compensated" not in r:
            lines.append(f"{head} too few usable draws: {r['reasons']}")
            continue
        for m in ("continuous", "compensated"):
            c, b = r[m], r["track_bias"][m]
            bias = np.nanmax(np.abs(np.asarray(c["bias_over_sigma"], dtype=float)), axis=0)
            lines.append(
                f"{head} {m:>12s} {_span(c['spread_over_bound']):>13s} "
                f"{', '.join(f'{x:.2f}' for x in bias):>14s} "
                f"{_pair(b['ratio'], b['se']):>32s} {_pair(b['clean_ratio']):>14s}"
            )
            head = " " * len(head)
        lines.append(
            f"{head} {'':>12s} compensated spread / its closed form "
            f"{_span(r['compensated']['spread_over_paper_cov'])}"
        )
    lines += [
        "spread/bound: the continuous-time estimator against its own bound, the paper's compensated "
        "one against the per-frame bound (range over the track's frames);",
        "|bias|/sd max: the largest mean error over the frames, x, y, z, in units of the spread "
        "(Monte Carlo se 1/sqrt(draws));",
        "track mean / frame bound: the mean error over all frames and draws against the per-frame "
        "bound (goal: within 0.3), its se; noise-free: the same on the clean frames alone.",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    for name, v, least in (
        ("--draws", args.draws, 3),
        ("--window", args.window, 2),
        ("--seed", args.seed, 0),
    ):
        if v < least:
            print(f"v2v montecarlo: {name} = {v}: expected at least {least}", file=sys.stderr)
            return 2
    from frames.dataset import open_dataset
    from .pixel_noise import pixel_noise_from_sensor, read_sensor_option
    from .scoring import jsonable
    from .montecarlo import dataset_noise_draws

    sensor = dict(DEFAULT_SENSOR)
    if args.sensor is not None:
        try:
            sensor = read_sensor_option(Path(args.sensor))
        except (OSError, ValueError) as e:
            print(f"v2v montecarlo: --sensor: {e}", file=sys.stderr)
            return 2
    root = Path(args.dataset)
    try:
        ds = open_dataset(root)
    except DatasetError as e:
        print(f"v2v montecarlo: {e}", file=sys.stderr)
        return 2
    registry = load_library()
    noisy = [
        n
        for n in (e.get("name") for e in (ds.info.get("config", {}).get("effects") or []))
        if getattr(registry.get(n), "pixel_noise", False)
    ]
    if noisy:
        print(
            f"v2v montecarlo: {root}: rendered with {', '.join(noisy)} (pixel noise); the check "
            f"draws the noise itself over noise-free frames (render the dataset without it)",
            file=sys.stderr,
        )
        return 2
    # The chain drawn is the sensor_noise effect's (its parameters are --sensor's fields).
    effect = load_effect(
        {"name": "sensor_noise", "params": {**sensor, "dark_current_e_per_s": 0.0}}
    )
    declared = pixel_noise_from_sensor(**sensor, source="declared (montecarlo)")
    bar = None

    def on_track(done, total):
        nonlocal bar
        bar = bar or Progress("montecarlo", total, quiet=args.quiet, unit="tracks")
        if done:
            bar.step()

    try:
        tracks = dataset_noise_draws(
            root,
            lambda s, m, rng: effect.image(s, m, rng),
            declared,
            n_draws=args.draws,
            seed=args.seed,
            window=args.window,
            on_track=on_track,
        )
    except (DatasetError, ValueError) as e:
        print(f"v2v montecarlo: {e}", file=sys.stderr)
        return 2
    finally:
        if bar is not None:
            bar.finish()
    for r in tracks:
        r["n_draws"], r["n_ok"] = args.draws, args.draws - r["n_failed"]
    out = Path(args.out) if args.out else Path("results") / "montecarlo" / ds.name
    out.mkdir(parents=True, exist_ok=True)
    result = {
        "schema": "v2v-montecarlo/1",
        "dataset": str(root),
        "sensor": sensor,
        "draws": args.draws,
        "seed": args.seed,
        "window": args.window,
        "tracks": jsonable(tracks),
    }
    write_text_atomic(out / "montecarlo.json", json.dumps(result, indent=1) + "\n")
    n_out = sum(len(r["frames_left_out"]) for r in tracks)
    print(
        f"dataset {root}: {len(tracks)} tracks, {args.draws} draws each; {n_out} frame(s) left "
        f"out; sensor " + ", ".join(f"{k} {v:g}" for k, v in sensor.items())
    )
    print(table(result["tracks"]))
    print(f"results: {out / 'montecarlo.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
