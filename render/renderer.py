"""Render one frame from its plan: the full frame at low spp, a window around each lamp at high spp."""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from frames.exr import HALF_MIN_NORMAL, to_half
from scenes.config import DatasetConfig
from scenes.emission import lit_window
from scenes.track import LAMP_SIDES

from .mitsuba_scene import lamp_transforms, register_plugins, scene_dict
from .other_lights import OtherLightsRenderer
from .plan import FramePlan, lamp_boxes, pass_seed, place_windows
from .variant import choose_variant


class FrameRenderer:
    """Holds one loaded Mitsuba scene for a config; render() is called once per frame.

    window: (width, height) of the high-spp window rendered around each lamp, fixed for the
    whole dataset (render.plan.window_size) so the same compiled kernels serve every frame and
    both lamps.
    """

    def __init__(self, cfg: DatasetConfig, window: tuple[int, int]):
        self.variant = choose_variant(cfg.render.variant)
        import mitsuba as mi

        register_plugins()
        self.cfg = cfg
        self.window = window
        self._mi = mi
        self.scene = mi.load_dict(scene_dict(cfg, window))
        by_id = {s.id(): s for s in self.scene.sensors()}
        self.full, self.win = by_id["sensor_full"], by_id["sensor_window"]
        self.pwm = (0.0, 1.0, 0.0, 0.0)
        # Street lamps, reflections, other vehicles: their own scenes (render.other_lights).
        self.others = OtherLightsRenderer(cfg, window) if cfg.other_lights.any else None

    def set_lamps(self, lamps) -> None:
        """The target's lamps (scenes.config.LampsConfig) for the next frames: a track's own
        target vehicle (scenes.config.TargetConfig) moves the two disks in place (mi.traverse
        of their to_world), the rest of the scene and its kernels kept. Radiance is shared by
        every target (the lit-fraction scaling uses it): a different one is refused."""
        if lamps == self.cfg.lamps:
            return
        if tuple(lamps.radiance_rgb) != tuple(self.cfg.lamps.radiance_rgb):
            raise ValueError(
                f"lamps.radiance_rgb {lamps.radiance_rgb}: every target's lamps share the "
                f"scene's {self.cfg.lamps.radiance_rgb}"
            )
        self.cfg = dataclasses.replace(self.cfg, lamps=lamps)
        params = self._mi.traverse(self.scene)
        for name, to_world in lamp_transforms(self.cfg).items():
            params[f"{name}.to_world"] = to_world
        params.update()

    def set_optics(self, k1=0.0, k2=0.0, p1=0.0, p2=0.0) -> None:
        for s in (self.full, self.win):
            s.set_distortion(k1, k2, p1, p2)
        if self.others is not None:
            self.others.set_optics(k1, k2, p1, p2)

    def set_pwm(
        self, freq_hz: float, duty: float, phase_cycles: float, drift_hz_per_s: float = 0.0
    ) -> None:
        """LED PWM for the next frames: frequency and phase in cycles at the frame timestamp, and
        its drift (Hz/s). The kernel samples lit instants at the timestamp's frequency (a drift of
        0.1 Hz/s moves the phase 1e-4 cycles over a 0.1 s readout); the rows' lit fractions, which
        make the stripes, are exact (_apply_lit_fraction)."""
        self.pwm = (float(freq_hz), float(duty), float(phase_cycles), float(drift_hz_per_s))
        self.scene.integrator().set_pwm(freq_hz, duty)
        for s in (self.full, self.win):
            s.set_pwm(freq_hz, duty, phase_cycles)

    def _apply_lit_fraction(self, rgb, mask, plan) -> None:
        """Under PWM every lamp sample was taken lit (gain 1/duty); each row saw the lamp lit for
        only part of its window: scale the lamp part, mask x radiance / duty, to the row's exact
        mean gain (scenes.emission.lit_window)."""
        freq, duty, phase, drift = self.pwm
        if freq <= 0:
            return
        g_row = lit_window(plan.row_start_s, plan.exposure_s, freq, duty, phase, drift)[0]  # (H,)
        L = np.asarray(self.cfg.lamps.radiance_rgb, dtype=np.float64)
        rgb += (mask[..., None] * L * (g_row[:, None, None] - 1.0 / duty)).astype(np.float32)
        np.maximum(rgb, 0.0, out=rgb)  # a dark row's lamp part cancels to rounding

    def render(self, plan: FramePlan) -> tuple[np.ndarray, np.ndarray, dict]:
        """Returns (rgb (H, W, 3) float32 radiance, lamp_mask (H, W) float32, info dict).

        info: render_s; windows, the high-spp windows in render order, each {"lamp": "left" or
        "right", "window": [col, row, width, height]} (full-frame px; none for a lamp outside
        the image); lamp_boxes, per lamp (left, right) [col0, row0, col1, row1] end-exclusive
        or None (render.plan.lamp_boxes); variant."""
        mi = self._mi
        t0 = time.perf_counter()
        for s in (self.full, self.win):
            s.set_rows(
                plan.row_start_s,
                plan.cam_pos_target,
                plan.cam_vel_target,
                plan.R_target_cam,
                plan.R_rate,
                plan.exposure_s,
            )
        # One pass per window, each with its own seed (render.plan.pass_seed): the windows'
        # films have the same size, so equal seeds would repeat their sample sequences.
        full = np.array(mi.render(self.scene, sensor=self.full, seed=pass_seed(plan.seed, 0)))
        w, h = self.window
        boxes = lamp_boxes(self.cfg, plan)
        windows = []
        for side, box in zip(LAMP_SIDES, boxes):
            if box is None:  # the lamp touches no pixel of this frame
                continue
            for col, row in place_windows(self.cfg, box, self.window):
                self.win.set_window(col, row)
                seed = pass_seed(plan.seed, len(windows) + 1)
                # Windows may overlap (lamps close in the image): both are at full spp, so the
                # later one pasted over the earlier is as good.
                full[row : row + h, col : col + w] = np.array(
                    mi.render(self.scene, sensor=self.win, seed=seed)
                )
                windows.append({"lamp": side, "window": [col, row, w, h]})
        rgb = np.ascontiguousarray(full[..., :3], dtype=np.float32)
        mask = np.ascontiguousarray(full[..., 3], dtype=np.float32)
        self._apply_lit_fraction(rgb, mask, plan)
        others = None if self.others is None else self.others.add(rgb, plan)
        info = {
            "render_s": time.perf_counter() - t0,
            "windows": windows,
            "lamp_boxes": [None if b is None else list(b) for b in boxes],
            "variant": self.variant,
        }
        if others is not None:
            info["other_windows"] = others
        return rgb, mask, info


def half_pixels(x: np.ndarray) -> np.ndarray:
    """frames.exr.to_half done by Dr.Jit's LLVM backend (vectorised hardware conversion):
    bit-identical to it (tests/test_frame_io.py) and about 6x faster on a 3600 x 2400 frame,
    whose faint road glow numpy's cast handles slowly. numpy's conversion without LLVM."""
    import drjit as dr

    if not dr.has_backend(dr.JitBackend.LLVM):
        return to_half(x)
    flat = dr.llvm.Float(np.ascontiguousarray(x, dtype=np.float32).reshape(-1))
    flat = dr.select(dr.abs(flat) < HALF_MIN_NORMAL, 0.0, flat)
    return np.array(dr.llvm.Float16(flat)).reshape(np.shape(x))
