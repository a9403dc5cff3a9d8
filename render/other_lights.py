"""Rendering the lights beside the target's lamps (scenes.other_lights): one Mitsuba scene per
frame of reference the lights are fixed in (the world, the target, each other vehicle), each
rendered with the camera's own per-row pose in that frame and added to the target's frame.

Why one scene per frame of reference: Mitsuba moves no shape during a shutter interval, so the
motion lives in the sensor (render/mitsuba_scene.py), and one sensor row table can describe the
camera relative to one frame only. Light adds linearly, so rendering each group of emitters in
its own frame and summing is exact for what is seen directly; left out: a light hidden behind
the target's body, and the road's diffuse glow from these lights. The other lights are steady
(LED PWM acts on the target's lamps only, its reflections included).
"""

from __future__ import annotations

import numpy as np

from scenes.config import DatasetConfig
from scenes.other_lights import TARGET, frame_origin, other_lights

from .mitsuba_scene import lights_scene_dict
from .plan import FramePlan, light_boxes, pass_seed, place_windows, plan_in_frame

# Pass numbers of the other lights' renders start here (render.plan.pass_seed): above any
# count of the target's own passes (1 full frame + a few lamp windows).
_FIRST_PASS = 1 << 12


class OtherLightsRenderer:
    """The other lights' scenes for one config; add(rgb, plan) renders them into rgb."""

    def __init__(self, cfg: DatasetConfig, window: tuple[int, int]):
        import mitsuba as mi

        self.cfg, self.window, self._mi = cfg, window, mi
        self.groups = []  # (frame of reference, lights, scene, full sensor, window sensor)
        lights = other_lights(cfg)
        for frame in dict.fromkeys(lt.frame for lt in lights):  # first-seen order: deterministic
            mine = [lt for lt in lights if lt.frame == frame]
            scene = mi.load_dict(lights_scene_dict(cfg, window, mine))
            by_id = {s.id(): s for s in scene.sensors()}
            self.groups.append((frame, mine, scene, by_id["sensor_full"], by_id["sensor_window"]))

    def set_optics(self, k1=0.0, k2=0.0, p1=0.0, p2=0.0) -> None:
        for *_, full, win in self.groups:
            for s in (full, win):
                s.set_distortion(k1, k2, p1, p2)

    def add(self, rgb: np.ndarray, plan: FramePlan) -> list[dict]:
        """Render every group into rgb (H, W, 3) float32 in place; returns the windows rendered
        at render.spp, {"light": name, "window": [col, row, width, height]}."""
        mi = self._mi
        track = self.cfg.expanded_tracks()[plan.frame.track]
        t = plan.t_true_s + plan.row_start_s  # (H,) each row's rendered start, true clock
        T, Tv = frame_origin(self.cfg, track, TARGET, t)
        w, h = self.window
        windows, k = [], _FIRST_PASS
        for frame, lights, scene, full, win in self.groups:
            G, Gv = frame_origin(self.cfg, track, frame, t)
            p = plan_in_frame(plan, T - G, Tv - Gv)
            for s in (full, win):
                s.set_rows(
                    p.row_start_s,
                    p.cam_pos_target,
                    p.cam_vel_target,
                    p.R_target_cam,
                    p.R_rate,
                    p.exposure_s,
                )
            img = np.array(mi.render(scene, sensor=full, seed=pass_seed(plan.seed, k)))
            k += 1
            centres = np.array([lt.centre_m for lt in lights])
            radii = np.array([lt.radius_m for lt in lights])
            for light, box in zip(lights, light_boxes(self.cfg, p, centres, radii)):
                if box is None:
                    continue
                for col, row in place_windows(self.cfg, box, self.window):
                    win.set_window(col, row)
                    img[row : row + h, col : col + w] = np.array(
                        mi.render(scene, sensor=win, seed=pass_seed(plan.seed, k))
                    )
                    k += 1
                    windows.append({"light": light.name, "window": [col, row, w, h]})
            rgb += img[..., :3].astype(np.float32)
        return windows
