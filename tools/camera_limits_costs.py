"""What saturation and compression cost in position error on the small preset at 8 m (the
camera-limits rows of docs/effects.md): tools/pixel_costs.py's rows drained, bloomed, jpeg and
h264 on the small preset, one 8 m gap, ego speeds 0 and 20 m/s, 4 frames per track.

    .venv/bin/python tools/camera_limits_costs.py [pixel_costs.py's options, which win]
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from pixel_costs import main as pixel_costs  # noqa: E402

SMALL_8M = [
    "--preset=small",
    "--rows=drained,bloomed,jpeg,h264",
    "--tracks=1",
    "--frames=4",
    "--set=sweep.gaps_m=[8]",
    "--set=sweep.lateral_offsets_m=[0]",
    "--set=sweep.ego_speeds_mps=[0,20]",
]

if __name__ == "__main__":
    sys.exit(pixel_costs(SMALL_8M + sys.argv[1:]))
