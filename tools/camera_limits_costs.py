"""What saturation and JPEG compression cost in position error: each present and ignored vs
present and modelled, against the same frames rendered clean (README's issue-25 item 6 lines).

    .venv/bin/python tools/camera_limits_costs.py [--preset small] [--gap 8] [--frames 4]

Renders (Mitsuba, in this process) the preset at one gap with sensor noise on, then with
saturation (well 0.5, lamps at 2x: bloom off, then on), with JPEG q=75 and with H.264 crf 23
(intra); estimates each
(estimate.evaluate.estimate_dataset) and prints the compensated position RMS over usable
frames as a multiple of the clean one. "ignored": the white level overridden (fitted as
linear); "modelled": the declared white level censoring the clipped pixels (and the bloom fit,
estimate.lampfit_bloom). For the codecs, the centroid shifts they cause against the clean
frames beside the model face's codec noise (effects.library.compression.codec_noise).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import warnings
from pathlib import Path

import numpy as np

# Shot and read noise (4800 e- per unit radiance, 5 e-) on a sensor that does not clip the
# lamps itself (a 16-bit ADC at 1 e-/DN over a 100 DN pedestal): the saturation effect does.
NOISE = {
    "name": "sensor_noise",
    "params": {"full_well_e": 1e6, "adc_bits": 16.0, "gain_e_per_dn": 1.0, "black_level_dn": 100.0},
}


def render(out: Path, preset: str, sets, effects) -> Path:
    from render.dataset import render_dataset
    from scenes.config import apply_overrides, load_config
    from scenes.presets import preset as get_preset

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cfg = load_config(
            apply_overrides(get_preset(preset), list(sets) + [f"effects={json.dumps(effects)}"])
        )
    if render_dataset(cfg, out, quiet=True).failed:
        raise SystemExit(f"{out}: frames failed to render")
    return out


def position_errors(root: Path, saturation_level=None) -> tuple[np.ndarray, list]:
    """Compensated position error norms (m) of the usable frames, and every frame's status."""
    from estimate.evaluate import estimate_dataset
    from estimate.scoring import score_records
    from frames.dataset import open_dataset

    ds = open_dataset(root)
    records, _ = estimate_dataset(ds, saturation_level=saturation_level)
    score_records(records, ds)
    err = np.array([r["err_comp_m"] for r in records if r["usable"]], dtype=float)
    return err[np.isfinite(err)], [r["status"] for r in records]


def centroids(root: Path) -> np.ndarray:
    """Both lamps' detected centroids (u, v) px of every frame, in frame order (NaN where a
    frame is unusable)."""
    from estimate.evaluate import estimate_dataset
    from frames.dataset import open_dataset

    records, _ = estimate_dataset(open_dataset(root))
    keys = ("u_left_px", "v_left_px", "u_right_px", "v_right_px")
    return np.array([[r[k] if r["usable"] else np.nan for k in keys] for r in records], float)


def lamp_radius_px(root: Path, gap_m: float) -> float:
    """The lamps' image radius at gap_m, px: f x diameter / 2 / gap (first frame's header)."""
    from frames.dataset import open_dataset
    from frames.exr import read_frame

    fx = read_frame(sorted((root / "frames").glob("*.exr"))[0]).meta.fx_px
    return 0.5 * float(open_dataset(root).lamps["diameter_m"]) * fx / gap_m


def rms(x) -> float:
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(np.square(x)))) if x.size else float("nan")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="small")
    ap.add_argument("--gap", type=float, default=8.0, help="target gap, m")
    ap.add_argument("--frames", type=int, default=4, help="frames per track")
    a = ap.parse_args(argv)
    sets = [
        f"sweep.gaps_m=[{a.gap}]",
        "sweep.lateral_offsets_m=[0]",
        "sweep.ego_speeds_mps=[0,20]",
        f"sweep.n_frames={a.frames}",
    ]
    from effects.library.compression import Compression

    with tempfile.TemporaryDirectory() as tmp:
        t = Path(tmp)
        clean = rms(position_errors(render(t / "clean", a.preset, sets, [NOISE]))[0])
        print(f"clean ({a.preset}, {a.gap:g} m, sensor noise): position RMS {100 * clean:.2f} cm")
        for bloom in (0.0, 1.0):
            sat = {"name": "saturation", "params": {"well_level": 0.5, "bloom": bloom}}
            root = render(t / f"sat{bloom:g}", a.preset, sets, [NOISE, sat])
            linear, st = position_errors(root, saturation_level=1e30)
            censored, st2 = position_errors(root)
            print(
                f"saturation at {a.gap:g} m (2x the well, bloom {'on' if bloom else 'off'}) "
                f"ignored: {rms(linear) / clean:.2f} x the clean error; modelled (clipped "
                f"pixels censored): {rms(censored) / clean:.2f} x; statuses "
                f"{sorted(set(st2))}"
            )
        for label, params in (("JPEG q=75", {}), ("H.264 crf 23", {"codec": 1, "quality": 23})):
            codec = Compression(**params)
            root = render(
                t / label[:4], a.preset, sets, [NOISE, {"name": "compression", "params": params}]
            )
            err, st = position_errors(root)
            # The codec's centroid shifts on these frames (against the clean twin's centroids)
            # and what the model face says for lamps of this radius and level.
            shift = centroids(root) - centroids(t / "clean")
            r_px = lamp_radius_px(root, a.gap)
            model = codec.noise(r_px, 1.0)["centroid_sd_px"]
            print(
                f"{label} ignored: {rms(err) / clean:.2f} x the clean error "
                f"(statuses {sorted(set(st))}); centroid shifts against the clean frames "
                f"{rms(shift):.3f} px rms, the model face's codec noise {model:.3f} px "
                f"(r = {r_px:.2f} px)"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
