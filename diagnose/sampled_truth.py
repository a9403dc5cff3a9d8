"""A continuous truth from a sampled reference: truth.csv's per-frame positions and speeds (what
a reference system on real vehicles gives, e.g. RTK GNSS on both vehicles) fitted piecewise as
constant-acceleration motions, in the form of a rendered dataset's truth.json (diagnose.data.load
reads it where a dataset has no truth.json).
"""

from __future__ import annotations

import numpy as np

from frames.errors import DatasetError
from scenes.presets import preset


# A reference trajectory is fitted piecewise: constant acceleration holds over half a second of
# driving, not over a recording's minutes.
SEGMENT_S = 0.5
NEGLIGIBLE_M = 1e-6  # an acceleration's displacement over a segment below this is none


def _fit_motion(t, x, v):
    """x(t) = x0 + v0 t + a t^2 / 2 (t: s since the recording's time origin) by least squares on
    positions (m) and speeds (m/s) together, solved about the samples' first instant for conditioning; a constant speed
    from a single sample. Returns (scenes TrajectoryConfig fields, position RMS residual m)."""
    ts = float(t.min())
    tau = t - ts
    A = np.concatenate(
        [
            np.stack([np.ones_like(tau), tau, tau * tau / 2], 1),
            np.stack([np.zeros_like(tau), np.ones_like(tau), tau], 1),
        ]
    )
    if len(t) < 2:
        A = A[:, :2]
    c = np.linalg.lstsq(A, np.concatenate([x, v]), rcond=None)[0]
    if len(c) > 2 and abs(c[2]) * float(tau.max()) ** 2 / 2 < NEGLIGIBLE_M:
        # An acceleration moving the vehicle < 1 um over the segment is rounding (ns stamps,
        # float64 positions); written from t = 0 an hour into a recording it would still move
        # start_x by a t^2 / 2 and put a "stop" instant inside the recording.
        A = A[:, :2]
        c = np.linalg.lstsq(A, np.concatenate([x, v]), rcond=None)[0]
    x1, v1, a = c[0], c[1], (c[2] if len(c) > 2 else 0.0)
    rms = float(np.sqrt(((x1 + v1 * tau + a * tau * tau / 2 - x) ** 2).mean()))
    # The same motion written from t = 0 (scenes.track.motion_x): a braking vehicle's stop
    # instant v(0) / -a is then on the same time axis as the frames'.
    return {
        "start_x_m": float(x1 - v1 * ts + a * ts * ts / 2),
        "speed_mps": float(v1 - a * ts),
        "accel_mps2": float(a),
    }, rms


def truth_from_samples(ds, ids, cfgd, origin_s: float = 0.0) -> tuple[dict, dict, dict, str]:
    """Continuous truth from truth.csv's per-frame samples (what a reference system on real
    vehicles gives): each track cut into segments of at most SEGMENT_S, ego and target x(t)
    fitted per segment as constant-acceleration motions, lateral positions, the camera mount and
    the lamp offsets averaged (over the tracks of the declared lamps' own target where
    lamps.json declares others per track). The nominal config is dataset.json's, or the paper preset with
    the dataset's lamps. Returns (truth.json-like dict whose "tracks" are the segments, config
    dict, frame_id -> segment index, a note saying what was done). Times are seconds since
    origin_s (diagnose.data.recording_time_origin: 0, or a whole second near the start of
    Unix-like stamps), so that motions written from t = 0 keep float64's precision."""
    T = ds.truth
    wanted = set(ids)
    rows = [i for i, f in enumerate(T["frame_id"]) if f in wanted]
    if not rows:
        raise DatasetError(f"{ds.root / 'truth.csv'}: no row for any frame in frames/")

    def col(k):
        return np.asarray(T[k], dtype=float)[rows]

    fids = np.asarray(T["frame_id"])[rows]
    t, track = col("t_true_s") - origin_s, np.asarray(T["track"], dtype=int)[rows]
    ego_p = np.stack([col("ego_x_m"), col("ego_y_m"), np.zeros(len(rows))], 1)
    tgt_p = np.stack([col("target_x_m"), col("target_y_m"), np.zeros(len(rows))], 1)
    cam = np.stack([col("cam_x_m"), col("cam_y_m"), col("cam_z_m")], 1)
    lamps = np.stack(
        [
            np.stack([col(f"lamp_{s}_x_m"), col(f"lamp_{s}_y_m"), col(f"lamp_{s}_z_m")], 1)
            for s in ("left", "right")
        ],
        1,
    )
    mount = (cam - ego_p).mean(0)
    # (the declared lamps' own target: tracks with a lamps "per_track" entry follow another,
    # diagnose.data.frame_targets gives theirs)
    own = ~np.isin(track.astype(str), list(ds.lamps.get("per_track") or {}))
    offsets = (lamps - tgt_p[:, None])[own if own.any() else slice(None)].mean(0)
    segments, segment_of, worst = [], {}, 0.0
    for k in sorted(set(track.tolist())):  # -1 (unknown) is one track like any other
        idx = np.flatnonzero(track == k)
        idx = idx[np.argsort(t[idx])]
        t_track = float(t[idx[0]])
        while idx.size:
            sel = idx[t[idx] - t[idx[0]] <= SEGMENT_S]
            idx = idx[sel.size :]
            ego, r_e = _fit_motion(t[sel], ego_p[sel, 0], col("ego_speed_mps")[sel])
            tgt, r_t = _fit_motion(t[sel], tgt_p[sel, 0], col("target_speed_mps")[sel])
            ego["lateral_m"] = float(ego_p[sel, 1].mean())
            tgt["lateral_m"] = float(tgt_p[sel, 1].mean())
            worst = max(worst, r_e, r_t)
            segment_of.update({str(f): len(segments) for f in fids[sel]})
            # t0_s: the track's start, so that "time along the track" keeps its meaning.
            segments.append(
                {
                    "ego": ego,
                    "target": tgt,
                    "t0_s": t_track,
                    "n_frames": int(sel.size),
                    "track": int(k),
                }
            )
    if cfgd:
        cfgd = dict(cfgd, effects=[])
        origin = "dataset.json's config"
    else:
        cfgd = preset("paper")
        cfgd["lamps"] = {
            **cfgd["lamps"],
            **{k: v for k, v in ds.lamps.items() if k in cfgd["lamps"]},
        }
        origin = "the paper preset with the dataset's lamps"
    cfgd["camera"] = {
        **cfgd["camera"],
        "mount_forward_m": float(mount[0]),
        "mount_left_m": float(mount[1]),
        "mount_height_m": float(mount[2]),
    }
    tj = {
        "tracks": segments,
        "lamp_offsets_target_m": offsets.tolist(),
        "R_world_cam": np.eye(3).tolist(),
    }
    note = (
        f"truth.json not found: trajectories fitted to truth.csv's {len(rows)} samples as "
        f"constant-acceleration motions over {len(segments)} segment(s) of at most {SEGMENT_S:g} s "
        f"(worst position RMS residual {worst:.3g} m), camera mount and lamp offsets averaged; "
        f"nominal scene from {origin}"
    )
    return tj, cfgd, segment_of, note
