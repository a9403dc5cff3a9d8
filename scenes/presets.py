"""Named starting configs. Any key can be overridden (``--set key=value``).

``paper`` is the seed paper's setup as published (Do & Yoo): LEDs 10 cm, 1 m apart; f = 35 mm,
36 x 24 mm, 3600 x 2400 px, readout 0.1 s, 36 fps. WARNING, kept on purpose: a 0.1 s readout
does not fit the 27.8 ms frame period of 36 fps; the preset allows the overrun and every render
prints a loud warning. Real sensors read out in 10-35 ms (shared/PHYSICS.md): see ``realistic``.
"""

from __future__ import annotations

import copy

_PAPER = {
    "name": "paper",
    "camera": {
        "focal_mm": 35.0,
        "sensor_width_mm": 36.0,
        "sensor_height_mm": 24.0,
        "width_px": 3600,
        "height_px": 2400,
        "mount_height_m": 0.8,
    },
    "shutter": {
        "mode": "rolling",
        "readout_s": 0.1,
        "frame_rate_hz": 36.0,
        "exposure_s": 0.001,
        "allow_readout_overrun": True,
    },
    "lamps": {"diameter_m": 0.10, "separation_m": 1.0, "height_m": 0.8},
    "render": {"spp": 64, "spp_background": 4, "seed": 0},
    # Closing (ego faster), opening (target faster) and equal speeds, 0-30 m/s.
    "sweep": {
        "ego_speeds_mps": [0.0, 15.0, 30.0],
        "target_speeds_mps": [0.0, 15.0, 30.0],
        "gaps_m": [15.0],
        "lateral_offsets_m": [0.0],
        "n_frames": 6,
    },
}


def closing_track(gap_m: float, lateral_m: float, n_frames: int = 6, ego_mps: float = 20.0) -> dict:
    """A track of the ego closing on a parked target, gap_m at the track's middle frame (36 fps)."""
    t_mid = (n_frames - 1) / 2 / 36.0
    return {
        "ego": {"speed_mps": ego_mps},
        "target": {"start_x_m": gap_m + ego_mps * t_mid, "lateral_m": lateral_m},
        "n_frames": n_frames,
    }


def _bound_check(name: str, spp: int, gaps_m, width_px: int) -> dict:
    """A noise-free render for `v2v montecarlo`: the paper's optics at width_px (3:2), tracks
    closing on a parked target at each gap in the own and the side lane (+3.5 m), spp samples
    per lamp pixel, one elsewhere, float pixels, a tight lamp window."""
    return {
        **_PAPER,
        "name": name,
        "camera": {**_PAPER["camera"], "width_px": width_px, "height_px": width_px * 2 // 3},
        "render": {
            "spp": spp,
            "spp_background": 1,
            "seed": 0,
            "pixel_type": "float",
            "lamp_window_margin_px": 6,
        },
        "tracks": [closing_track(g, y) for g in gaps_m for y in (0.0, 3.5)],
    }


PRESETS: dict[str, dict] = {
    "paper": _PAPER,
    # The full sweep: every 5 m/s for both vehicles, three gaps, a neighbouring lane.
    "paper-sweep": {
        **_PAPER,
        "name": "paper-sweep",
        "sweep": {
            "ego_speeds_mps": [0, 5, 10, 15, 20, 25, 30],
            "target_speeds_mps": [0, 5, 10, 15, 20, 25, 30],
            "gaps_m": [20.0, 35.0, 50.0],
            "lateral_offsets_m": [0.0, 3.0],
            "n_frames": 18,
        },
    },
    # The paper's optics with a real sensor's readout (16 ms, within the frame period).
    "realistic": {
        **_PAPER,
        "name": "realistic",
        "shutter": {**_PAPER["shutter"], "readout_s": 0.016, "allow_readout_overrun": False},
    },
    # The estimators' bounds checked by Monte Carlo (`make montecarlo`, docs/estimation-results.md): the
    # paper's optics at 1200 x 800 (f = 1166.7 px), far lamps in the own and the side lane,
    # rendered noise-free with 4096 samples per lamp pixel (the render's own sampling noise is
    # fixed per frame and counts as bias: at 64 spp it is several times the sensor's).
    "bound-check": _bound_check("bound-check", 4096, (40.0, 60.0), 1200),
    # The same nearer (20 m, 2.9 px lamps): the render's sampling noise, in units of the
    # sensor's sigma, grows as lamps grow (more photons, more edge pixels) and falls as
    # spp^-0.6, so 20 m needs 65536 spp for its track means to show the estimators' own bias
    # (at 4096 it moved a track mean by up to 0.74x the per-frame bound; at 16384 by -0.33x,
    # -0.14x and +0.17x at seeds 0-2, at 65536 +0.12x at seed 0; 2026-12-17).
    "bound-check-near": _bound_check("bound-check-near", 65536, (20.0,), 1200),
    # The 40 and 60 m tracks at the paper camera's full resolution (lamps 2.9-4.4 px): 16384
    # spp, as at 20 m (4096 left noise-free 40 m track means at 0.33-0.50x the per-frame bound in
    # 3 of 4 renders, 16384 at most 0.16x over three seeds; tests/test_montecarlo_rendered.py).
    "bound-check-fullres": _bound_check("bound-check-fullres", 16384, (40.0, 60.0), 3600),
    # Small frames for tests: same field of view at 1/10 the resolution (f = 350 px).
    "small": {
        **_PAPER,
        "name": "small",
        "camera": {**_PAPER["camera"], "width_px": 360, "height_px": 240},
        "render": {"spp": 64, "spp_background": 4, "seed": 0},
        "sweep": {
            "ego_speeds_mps": [0.0, 30.0],
            "target_speeds_mps": [0.0],
            "gaps_m": [8.0],
            "lateral_offsets_m": [0.0],
            "n_frames": 3,
        },
    },
}

# The small preset at night among other lights (docs/rendering.md, "Other lights"): two street
# lamps, a wet road mirroring every lamp, a second vehicle 8 m beyond the target in the next lane.
PRESETS["small-other-lights"] = {
    **PRESETS["small"],
    "name": "small-other-lights",
    "other_lights": {
        "street_lamps": [
            {"x_m": 30.0, "y_m": 5.0, "height_m": 6.0},
            {"x_m": 45.0, "y_m": -5.0, "height_m": 6.0},
        ],
        "vehicles": [{"gap_to_target_m": 8.0, "lateral_m": 3.5, "speed_mps": 5.0}],
        "wet_road_reflection": 0.3,
        "reflection_blur_m": 0.02,
    },
}


def preset(name: str) -> dict:
    """A deep copy of a preset's dict; raises KeyError listing the known names."""
    if name not in PRESETS:
        raise KeyError(f"unknown preset {name!r}; expected one of: {', '.join(PRESETS)}")
    return copy.deepcopy(PRESETS[name])
