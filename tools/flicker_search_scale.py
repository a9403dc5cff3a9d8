"""The LED-flicker search's cost against frames (issue 28): led_pwm.fit_starts alone (both
search forms, the exact ranking, the polishing, the folds, the candidates scored on every
residual block) on bench.diagnose_scale's replicated problem, in one thread, with its CPU
seconds and what it found (the table in docs/speed.md, "the flicker search's cost in frames").

    .venv/bin/python tools/flicker_search_scale.py [--frames 960,2880,9600] [--base clock_offset]

--base: the effects already in the model (the re-rankings' problem: clock_offset at the bench's
fitted 11.9863 ms; readout_time at its -20.8458 ms, the other forward path's); none by
default (the first ranking's). Renders the bench's 96-frame dataset first where
bench/out/diagnose_scale_ds is missing (bench.diagnose_scale.bench_dataset).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# (the bench's two near-tied first choices, at their 960-frame fits: the forward paths' bases)
BASES = {"clock_offset": {"offset_s": 0.0119863}, "readout_time": {"readout_error_s": -0.0208458}}


def search_once(base_obs, frames: int, base_names) -> dict:
    """fit_starts of led_pwm on the replicated problem of `frames` frames: CPU s and result."""
    import numpy as np

    from bench.diagnose_scale import replicate
    from diagnose.data import subset
    from diagnose.problem import Problem
    from effects.library import led_pwm
    from effects.loading import load_library

    obs = replicate(base_obs, -(-frames // base_obs.n))
    obs = subset(obs, np.arange(frames)) if obs.n > frames else obs
    prob = Problem(obs)
    reg = load_library()
    base = [reg[n](**BASES[n]) for n in base_names]
    proto = reg["led_pwm"]()
    names = proto.fitted_names()
    x0 = np.array([proto.null()[k] for k in names])
    prob.evaluate(list(base))
    rows = led_pwm.cached_lamp_rows(prob, base)
    c0 = time.process_time()
    starts = proto.fit_starts(prob, base, names, x0, True)
    return {
        "frames": frames,
        "lamps": len(rows.y),
        "cpu_s": time.process_time() - c0,
        "template": starts.template.values,
        "trials": starts.trials,
        "starts": [list(map(float, v)) for v in starts.vectors],
        "aliases": [(a["kind"], a["freq_hz"], a["dchi2"]) for a in starts.aliases],
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="flicker_search_scale", description=__doc__)
    ap.add_argument("--frames", default="960,2880,9600", help="comma-separated frame counts")
    ap.add_argument("--base", default="", help=f"comma-separated, of {sorted(BASES)}")
    args = ap.parse_args(argv)
    try:
        frames = [int(f) for f in args.frames.split(",")]
    except ValueError:
        ap.error(f"--frames {args.frames!r}: expected comma-separated whole numbers")
    base_names = [b for b in args.base.split(",") if b]
    bad = [b for b in base_names if b not in BASES]
    if bad or any(f < 1 for f in frames):
        ap.error(f"--base {bad} / --frames {frames}: expected {sorted(BASES)} and frames >= 1")
    os.environ.setdefault("V2V_THREADS", "1")  # (one thread: as cProfile sees)
    os.chdir(ROOT)
    sys.path.insert(0, str(ROOT))
    from bench.diagnose_scale import bench_dataset
    from diagnose.data import load

    base_obs = load(bench_dataset())
    for n in frames:
        r = search_once(base_obs, n, base_names)
        print(f"{n} frames, {r['lamps']} lamps: {r['cpu_s']:.2f} s CPU, trials {r['trials']}")
        print(f"  template {r['template']}")
        for v in r["starts"]:
            print(f"  start {v}")
        for a in r["aliases"]:
            print(f"  alias {a}")
        sys.stdout.flush()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
