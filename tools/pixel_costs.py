"""What each of a real camera's pixel effects costs in position error: present and ignored vs
present and modelled, against the same frames rendered without it (issue 25 item 6: the table
in docs/diagnosis-results.md, "What real cameras do to the pixels", and the README's lines).

    .venv/bin/python tools/pixel_costs.py [--preset paper] [--scale 1] [--tracks 2]
        [--frames 4] [--rows srgb,rggb,drained,bloomed,jpeg,h264,h264_video,auto_exposure]
        [--json OUT] [--set KEY=VALUE ...]

Renders (Mitsuba, in this process) the preset (default: the default dataset, 3600 x 2400, its
sweep cut to its first --tracks speed pairs, --frames frames each) with sensor noise on (shot and
read noise, a 16-bit ADC that does not clip the lamps itself), once clean and once per row with
the effect; runs `v2v evaluate`'s estimator (estimate.evaluate.estimate_dataset) and prints the
compensated and continuous-time position RMS over the usable frames as multiples of the clean
one, and the continuous-time error over its bound (error RMS / bound RMS). One render per row:
"ignored" is the same frames with the header saying nothing of the effect (a copy whose header
is rewritten: linear, grey, no codec, the configured exposure; for saturation the white level
overridden, fitted as linear); "modelled" is the header as the effect declares it (the curve,
the mosaic, the codec: its ringing left out and its centroid noise in the bound, the frame's
own lamp pair coded at its place in the block grid (estimate.codec.pair_shift_cov), each frame's
exposure; saturation: the clipped core censored and the edge fitted, a bloomed lamp's column
left out and its centre the charge centroid the edge fit checks: estimate.lampfit_clipped).
The rows of frames coded alone (jpeg, h264) are also scored with the codec's predicted shift
subtraction flipped (estimate.codec_shift: on for H.264 intra, off for JPEG), on the same frames.
The h264_video row is not rendered: the clean row's frames, each track coded as one H.264
recording (I, P and B frames, as a dashcam's file: video_copy), header "h264:23".
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

# Shot and read noise (4800 e- per unit radiance, 5 e-) on a sensor that does not clip the
# lamps itself (a 16-bit ADC at 1 e-/DN over a 100 DN pedestal): the saturation effect does.
NOISE = {
    "name": "sensor_noise",
    "params": {"full_well_e": 1e6, "adc_bits": 16.0, "gain_e_per_dn": 1.0, "black_level_dn": 100.0},
}
# Each row: (its effects, in the pipeline's order, what the "ignored" copy's header says).
ROWS = {
    "srgb": ([NOISE, {"name": "pixel_response", "params": {}}], {"pixel_response": "linear"}),
    "rggb": ([{"name": "color_filter_array", "params": {}}, NOISE], {"cfa_pattern": "none"}),
    "drained": ([NOISE, {"name": "saturation", "params": {"well_level": 0.5, "bloom": 0}}], None),
    "bloomed": ([NOISE, {"name": "saturation", "params": {"well_level": 0.5, "bloom": 1}}], None),
    "jpeg": ([NOISE, {"name": "compression", "params": {}}], {"codec": ""}),
    "h264": (
        [NOISE, {"name": "compression", "params": {"codec": 1, "quality": 23}}],
        {"codec": ""},
    ),
    "auto_exposure": (
        [NOISE, {"name": "auto_exposure", "params": {"ev_step": 1.0, "segment_frames": 2}}],
        {"exposure_s": "configured"},
    ),
    # Not rendered: the clean row's frames, each track coded as one H.264 recording (video_copy)
    "h264_video": (None, {"codec": ""}),
}
VIDEO_CRF = 23  # libx264's default
VIDEO_FULL_SCALE = 1.25  # stored value written as 255 (the compression effect's default)
LABELS = {
    "srgb": "8-bit sRGB",
    "rggb": "Bayer RGGB",
    "drained": "saturated, drained well (lamps at 2x the well)",
    "bloomed": "saturated, bloomed (lamps at 2x the well)",
    "jpeg": "JPEG q = 75",
    "h264": "H.264 crf 23 (intra)",
    "h264_video": "H.264 crf 23 video (I/P/B frames, each track one recording)",
    "auto_exposure": "auto exposure (1 EV every 2 frames)",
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


def hidden_copy(root: Path, out: Path, header: dict, exposure_s: float) -> Path:
    """A copy of the dataset at root whose frame headers say `header` instead ("configured" for
    exposure_s: the configured exposure_s, not each frame's): the effect's pixels imported as
    a user has to when the camera does not say."""
    from frames.exr import read_frame, write_frame

    shutil.copytree(root, out)
    fields = {k: (exposure_s if v == "configured" else v) for k, v in header.items()}
    for path in sorted((out / "frames").glob("*.exr")):
        fr = read_frame(path)
        meta = dataclasses.replace(fr.meta, **fields)
        write_frame(path, meta, fr.rgb, fr.layers, "float", fr.rendered_row_start_s)
    return out


def video_copy(root: Path, out: Path, crf: int = VIDEO_CRF) -> Path:
    """A copy of the dataset at root whose frames went through a video file's H.264: each
    track's frames, in order, 8 bits (VIDEO_FULL_SCALE -> 255) coded as one libx264 recording
    at its default preset (I, P and B frames: effects.library.compression.encode_decode_clip)
    and decoded; the header says so ("h264:CRF", white level VIDEO_FULL_SCALE)."""
    from effects.library.compression import encode_decode_clip, to_codes
    from frames.exr import read_frame, write_frame

    shutil.copytree(root, out)
    paths = sorted((out / "frames").glob("*.exr"))
    tracks: dict = {}
    for path in paths:
        fr = read_frame(path)
        tracks.setdefault(fr.meta.track, []).append((fr.meta.frame_index, path, fr))
    for frames in tracks.values():
        frames.sort(key=lambda x: x[0])
        coded = encode_decode_clip(
            [to_codes(fr.rgb, VIDEO_FULL_SCALE) for _, _, fr in frames], "h264", crf
        )
        for (_, path, fr), img in zip(frames, coded):
            meta = dataclasses.replace(fr.meta, codec=f"h264:{crf}", white_level=VIDEO_FULL_SCALE)
            rgb = (img.astype(np.float32) * np.float32(VIDEO_FULL_SCALE / 255.0)).astype(np.float32)
            write_frame(path, meta, rgb, fr.layers, "float", fr.rendered_row_start_s)
    return out


def errors(root: Path, saturation_level=None) -> dict:
    """Position error RMS (m) of the usable frames, compensated and continuous-time, the
    continuous-time bound's RMS, statuses, and the codec ringing blobs left out."""
    from estimate.evaluate import estimate_dataset
    from estimate.scoring import score_records
    from frames.dataset import open_dataset

    ds = open_dataset(root)
    t0 = time.process_time()
    records, info = estimate_dataset(ds, saturation_level=saturation_level)
    cpu_s = time.process_time() - t0
    score_records(records, ds)
    ok = [r for r in records if r["usable"]]
    return {
        "comp_m": rms([r["err_comp_m"] for r in ok]),
        "ct_m": rms([r["err_ct_m"] for r in ok]),
        "bound_ct_m": rms([r["crb_ct_pos_m"] for r in ok]),
        "usable": len(ok),
        "frames": len(records),
        "statuses": sorted({r["status"] for r in records}),
        "ringing_blobs": info.get("codec_ringing_blobs", 0),
        "cpu_s_per_frame": cpu_s / max(len(records), 1),  # estimate_dataset's CPU time
    }


def rms(x) -> float:
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(np.square(x)))) if x.size else float("nan")


def ratios(e: dict, clean: dict) -> str:
    return (
        f"{e['comp_m'] / clean['comp_m']:.2f}x / {e['ct_m'] / clean['ct_m']:.2f}x "
        f"(error/bound {e['ct_m'] / e['bound_ct_m']:.2f}; {e['usable']}/{e['frames']} usable"
        + (f", {e['ringing_blobs']} ringing blobs left out" if e["ringing_blobs"] else "")
        + f"; {','.join(e['statuses'])}; {e['cpu_s_per_frame']:.2f} s CPU per frame)"
    )


def sweep_sets(preset: str, tracks: int, frames: int, scale: float) -> list[str]:
    """--set overrides: the preset's sweep cut to its first speeds (targets first: min(tracks,
    n) target speeds x as many ego speeds as make at least `tracks` tracks), `frames` frames
    each; width and height times scale (the focal length kept: the lamps scale with it)."""
    from scenes.presets import preset as get_preset

    p = get_preset(preset)
    sw, cam = p["sweep"], p["camera"]
    targets = sw["target_speeds_mps"][: max(1, min(tracks, len(sw["target_speeds_mps"])))]
    egos = sw["ego_speeds_mps"][: max(1, -(-tracks // len(targets)))]
    return [
        f"sweep.ego_speeds_mps={json.dumps(egos)}",
        f"sweep.target_speeds_mps={json.dumps(targets)}",
        f"sweep.n_frames={frames}",
        f"camera.width_px={int(round(cam['width_px'] * scale / 2)) * 2}",
        f"camera.height_px={int(round(cam['height_px'] * scale / 2)) * 2}",
    ]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="paper", help="scene preset (paper: the default dataset)")
    ap.add_argument("--scale", type=float, default=1.0, help="image width and height factor")
    ap.add_argument("--tracks", type=int, default=2, help="tracks of the preset's sweep")
    ap.add_argument("--frames", type=int, default=4, help="frames per track")
    ap.add_argument("--rows", default=",".join(ROWS), help=f"some of {','.join(ROWS)}")
    ap.add_argument("--json", type=Path, help="also write the figures here")
    ap.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", help="more config overrides"
    )
    a = ap.parse_args(argv)
    rows = [r for r in a.rows.split(",") if r]
    bad = [r for r in rows if r not in ROWS]
    if bad:
        ap.error(f"--rows {','.join(bad)}: expected some of {','.join(ROWS)}")
    sets = sweep_sets(a.preset, a.tracks, a.frames, a.scale) + list(a.set)
    t0 = time.time()
    out = {"preset": a.preset, "sets": sets, "rows": {}}
    with tempfile.TemporaryDirectory() as tmp:
        t = Path(tmp)
        clean = errors(render(t / "clean", a.preset, sets, [NOISE]))
        out["clean"] = clean
        print(
            f"clean ({a.preset}, {' '.join(sets)}; sensor noise): position RMS compensated "
            f"{100 * clean['comp_m']:.3f} cm, continuous-time {100 * clean['ct_m']:.3f} cm "
            f"(error/bound {clean['ct_m'] / clean['bound_ct_m']:.2f})",
            flush=True,
        )
        print("effect: ignored / modelled, compensated x / continuous-time x the clean error")
        exposure = float(
            json.loads((t / "clean" / "dataset.json").read_text())["config"]["shutter"][
                "exposure_s"
            ]
        )
        for name in rows:
            effects, header = ROWS[name]
            if effects is None:
                root = video_copy(t / "clean", t / name)
            else:
                root = render(t / name, a.preset, sets, effects)
            modelled = errors(root)
            flipped = None  # frames coded alone: also with the codec's shift subtraction flipped
            if name in ("jpeg", "h264"):
                from estimate import codec_shift

                kind = "jpeg" if name == "jpeg" else "h264i"
                with codec_shift.subtracting(codec_shift.SUBTRACT_KINDS ^ {kind}):
                    flipped = errors(root)
                flipped["subtracted"] = kind not in codec_shift.SUBTRACT_KINDS
            if header is None:  # saturation: the white level overridden
                ignored = errors(root, saturation_level=1e30)
            else:
                ignored = errors(hidden_copy(root, t / f"{name}-hidden", header, exposure))
            out["rows"][name] = {"ignored": ignored, "modelled": modelled, "flipped": flipped}
            print(
                f"{LABELS[name]}: ignored {ratios(ignored, clean)}; modelled "
                f"{ratios(modelled, clean)}"
                + (
                    f"; {'with' if flipped['subtracted'] else 'without'} its shift subtracted "
                    f"{ratios(flipped, clean)}"
                    if flipped
                    else ""
                ),
                flush=True,
            )
    out["wall_s"] = time.time() - t0
    print(f"({out['wall_s']:.0f} s)")
    if a.json:
        a.json.write_text(json.dumps(out, indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
