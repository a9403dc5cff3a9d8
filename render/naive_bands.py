"""The naive band loop, kept as the benchmark's baseline (not used to make datasets).

Mitsuba's own perspective sensor renders one band of rows at a time through the film's crop
window, with the camera moved to the band's pose. Dr.Jit compiles the crop offset (and the
sensor pose) into the kernel, so every distinct band costs a compilation on a cold kernel
cache; render/mitsuba_scene.py's rolling_shutter sensor avoids that by reading per-row poses
from arrays inside one kernel.
"""

from __future__ import annotations

import numpy as np

from scenes.config import DatasetConfig

from .mitsuba_scene import register_plugins, scene_dict
from .plan import FramePlan
from .variant import choose_variant


def render_naive(cfg: DatasetConfig, plan: FramePlan, band_rows: int, spp: int) -> np.ndarray:
    """(H, W, 3) radiance from band-by-band crops; band poses are taken at each band's first row.

    Uses render.mitsuba_scene.scene_dict's geometry with a standard perspective sensor, same
    sampler and samples per pixel everywhere (spp).
    """
    import mitsuba as mi

    choose_variant(cfg.render.variant)
    register_plugins()
    W, H = cfg.camera.width_px, cfg.camera.height_px
    fx = cfg.camera.focal_px[0]
    d = scene_dict(cfg, (16, 16))
    del d["sensor_full"], d["sensor_window"]
    d["integrator"] = {"type": "direct"}
    fov_x = float(np.degrees(2 * np.arctan(W / 2 / fx)))
    img = np.zeros((H, W, 3), np.float32)
    scene = None
    for r0 in range(0, H, band_rows):
        h = min(band_rows, H - r0)
        C = plan.cam_pos_target[r0]
        R = plan.R_target_cam[r0]
        # Mitsuba's camera looks along +z with +y up in the image, ours has +y down: flip x, y.
        to_world = mi.ScalarTransform4f(
            np.block(
                [[R @ np.diag([-1.0, -1.0, 1.0]), C[:, None]], [np.zeros((1, 3)), np.ones((1, 1))]]
            )
        )
        d["sensor"] = {
            "type": "perspective",
            "fov": fov_x,
            "fov_axis": "x",
            "to_world": to_world,
            "film": {
                "type": "hdrfilm",
                "width": W,
                "height": H,
                "crop_offset_x": 0,
                "crop_offset_y": r0,
                "crop_width": W,
                "crop_height": h,
                "rfilter": {"type": "box"},
                "pixel_format": "rgb",
            },
            "sampler": {"type": cfg.render.sampler, "sample_count": spp},
        }
        scene = mi.load_dict(d)
        img[r0 : r0 + h] = np.array(mi.render(scene, seed=r0))[..., :3]
    return img
