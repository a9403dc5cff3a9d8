"""``v2v`` command: one subcommand per pipeline stage, each a thin CLI over a library module.

Subcommands import their stage lazily, so ``v2v --help`` and argument errors are instant.
``v2v --help`` lists the commands on stdout (exit 0); a bare ``v2v`` lists them on stderr as a
usage error (exit 2), as for any other missing argument.
"""

from __future__ import annotations

import importlib
import os
import sys

# subcommand -> (module with main(argv) -> int, one-line help)
COMMANDS = {
    "render-dataset": ("render.cli", "render a dataset of rolling-shutter EXR frames"),
    "evaluate": ("estimate.cli", "detect lamps, estimate positions, score against truth"),
    "montecarlo": (
        "estimate.montecarlo_cli",
        "check the estimators' bounds by Monte Carlo over sensor-noise draws",
    ),
    "diagnose": ("diagnose.cli", "compare a model with measurements and rank missing effects"),
    "report": ("v2v.redraw", "redraw a diagnose report from its diagnosis.json and the dataset"),
    "verify": ("frames.verify_cli", "check a dataset's frames, checksums, logs and truth"),
    "import": (
        "frames.import_cli",
        "bring a recording (image folder, raw frames, ROS bag, video) and logs into a dataset",
    ),
    "import-frames": ("frames.import_frames", "v2v import's older spelling for a folder of images"),
    "inspect": ("frames.inspect_cli", "list a recording's streams and what import would take"),
    "export": ("frames.export", "write a dataset as a ROS 1 / ROS 2 bag (sqlite3, MCAP) or video"),
    "bench": ("bench.cli", "time rendering, writing, reading and estimating frames"),
    "compare-variants": (
        "render.compare_variants",
        "same frames with two Mitsuba variants (e.g. CUDA vs LLVM)",
    ),
    "show": (
        "v2v.preview",
        "preview a frame as PNG (tone-mapped, lamps marked), or a dataset's contact sheet",
    ),
}


def usage() -> str:
    lines = ["usage: v2v COMMAND [options]   (v2v COMMAND --help for its options)", ""]
    lines += [f"  {name:16s} {doc}" for name, (_, doc) in COMMANDS.items()]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        # Asked for (--help): the listing is the output, on stdout, exit 0. Bare ``v2v``: the
        # same listing, but as a usage error (no command), on stderr with exit 2, like argparse.
        stream = sys.stdout if argv else sys.stderr
        print(usage(), file=stream)
        if not argv:
            print("v2v: error: no command given", file=stream)
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(
            f"v2v: unknown command {name!r}; expected one of: {', '.join(COMMANDS)}",
            file=sys.stderr,
        )
        return 2
    module = importlib.import_module(COMMANDS[name][0])
    try:
        return int(module.main(rest) or 0)
    except BrokenPipeError:  # e.g. `v2v evaluate ... | head`: the reader left, not an error
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":
    sys.exit(main())
