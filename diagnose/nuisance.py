"""The target's unknown motion without a reference: the nuisance parameters diagnose fits with
every effect (diagnose.reference_free), and the truth.json-like start data.load takes for it.

  per track k   rel_x_m      target lamp midpoint ahead of the camera at the track's first
                             logged instant t0_k (m, world x along the road)
                lateral_m    target lateral position (m, world y, left positive; the camera
                             sits on the ego's centre line)
                rel_speed_mps  target speed minus ego speed (m/s, constant over the track)
  dataset       camera_height_m  camera centre above the road (m); the lamps' height is the
                             declared one (lamps.json), only the difference is seen
"""

from __future__ import annotations

import dataclasses

import numpy as np

from scenes.presets import preset

# The verdict of an effect the fitted trajectory absorbs (diagnose.reference_free.observability).
NOT_OBSERVABLE = "not observable without a reference"
TRACK_PARAMS = ("rel_x_m", "lateral_m", "rel_speed_mps")


def placeholder_truth(ds, cfgd) -> tuple[dict, dict, str]:
    """The truth.json-like dict and config data.load starts from without a reference: no tracks
    yet (diagnose.reference_free.initial_tracks fills them from the frames), the lamps' declared offsets, the camera
    mount on the ego's centre line. The nominal scene is dataset.json's or the paper preset."""
    if cfgd:
        cfgd, origin = dict(cfgd, effects=[]), "dataset.json's config"
    else:
        cfgd = preset("paper")
        cfgd["lamps"] = {
            **cfgd["lamps"],
            **{k: v for k, v in ds.lamps.items() if k in cfgd["lamps"]},
        }
        origin = "the paper preset with the dataset's lamps"
    cfgd["camera"] = {**cfgd["camera"], "mount_forward_m": 0.0, "mount_left_m": 0.0}
    sep, h = cfgd["lamps"]["separation_m"] / 2, cfgd["lamps"]["height_m"]
    tj = {
        "tracks": [],
        "lamp_offsets_target_m": [[0.0, sep, h], [0.0, -sep, h]],
        "R_world_cam": np.eye(3).tolist(),
    }
    note = (
        "no reference (neither truth.json nor truth.csv): the target's motion per track "
        f"({', '.join(TRACK_PARAMS)}) and the camera height are fitted with every effect; "
        f"effects the trajectory absorbs are listed as {NOT_OBSERVABLE}; nominal scene from {origin}"
    )
    return tj, cfgd, note


@dataclasses.dataclass(frozen=True)
class Nuisance:
    """Where each nuisance parameter sits in the vector: [camera_height_m, then TRACK_PARAMS
    per track]; t0_s (N tracks) and ego speeds (m/s) are fixed by the logs."""

    t0_s: np.ndarray
    ego_speed_mps: np.ndarray

    @property
    def names(self) -> list[str]:
        return ["camera_height_m"] + [
            f"track{k}.{p}" for k in range(len(self.t0_s)) for p in TRACK_PARAMS
        ]

    def scale(self) -> np.ndarray:
        return np.array([0.1] + [1.0, 0.5, 0.5] * len(self.t0_s))

    def apply(self, obs, eta) -> None:
        """Set obs.tracks and the camera height from the vector eta (new objects: copies of obs
        made by diagnose.select.simulate_null keep their own)."""
        eta = np.asarray(eta, dtype=float)
        tracks = []
        for k, (t0, ve) in enumerate(zip(self.t0_s, self.ego_speed_mps)):
            d0, y, dv = eta[1 + 3 * k : 4 + 3 * k]
            # x_target(t) = x_ego(t) + d0 + dv (t - t0), x_ego(t) = ve t
            tracks.append(
                {
                    "ego": {
                        "start_x_m": 0.0,
                        "lateral_m": 0.0,
                        "speed_mps": float(ve),
                        "accel_mps2": 0.0,
                    },
                    "target": {
                        "start_x_m": float(d0 - dv * t0),
                        "lateral_m": float(y),
                        "speed_mps": float(ve + dv),
                        "accel_mps2": 0.0,
                    },
                    "t0_s": float(t0),
                }
            )
        obs.tracks = tracks
        obs.cfg = dataclasses.replace(
            obs.cfg, camera=dataclasses.replace(obs.cfg.camera, mount_height_m=float(eta[0]))
        )
