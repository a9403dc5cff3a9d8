"""The scene as Mitsuba sees it, and the two plugins that make it a rolling-shutter camera.

Mitsuba 3 moves no shape during a shutter interval, so the motion lives in the sensor: the scene
is built once in the target's frame (render/plan.py says why that is exact here) and the
``rolling_shutter`` sensor gives every ray the camera pose of its own image row at its own time
inside that row's exposure. All per-frame data (row tables, exposure, window offset) are Dr.Jit
arrays or opaque scalars, never literals, so one compiled kernel serves every frame and every
band layout (no per-band recompilation).
"""

from __future__ import annotations

import numpy as np

from scenes.camera import brown_undistort
from scenes.config import DatasetConfig
from scenes.emission import on_cycles, phase_at_on_cycles
from scenes.track import lamp_offsets_target

_REGISTERED = False


def register_plugins() -> None:
    """Register the sensor and integrator (call after render.variant.choose_variant)."""
    global _REGISTERED
    if _REGISTERED:
        return
    import drjit as dr
    import mitsuba as mi

    # The scalar variant traces one ray at a time with Python floats: tables stay numpy arrays.
    scalar = not dr.is_array_v(mi.Float)
    opaque = (lambda tp, v: v) if scalar else dr.opaque

    class RollingShutterSensor(mi.Sensor):
        """Pinhole camera whose ray origin and attitude follow a per-row table.

        Film coordinates map to full-frame pixels (u, v) = offset + sample * film size, so a
        small film can render a window of the frame. Row i = floor(v). The ``time`` the
        integrator passes in (uniform in [0, 1) over the shutter) picks the instant inside the
        row's exposure: t = row_start[i] + time * exposure (seconds, relative to the frame
        timestamp); origin = pos[i] + vel[i] * (t - row_start[i]); direction = R[i](t) d_cam.
        Lens distortion (Brown: k1, k2, p1, p2 on normalized coordinates) is inverted here, in
        ray generation, by fixed-point iteration; with zero coefficients it is the identity.
        Under LED PWM (set_pwm) the instant is importance-sampled from the lit part of the row's
        window instead (the inverse of the on-time count F below), so every lamp sample sees
        the lamp lit and the row's lit fraction is applied exactly afterwards (FrameRenderer):
        stripes without the noise of 64 samples landing on and off the pulses. Rows that see
        no light keep uniform instants.
        """

        def __init__(self, props):
            super().__init__(props)
            self.role = props["role"]
            self.full_w = props["full_width"]
            self.full_h = props["full_height"]
            self.fx = opaque(mi.Float, props["fx"])
            self.fy = opaque(mi.Float, props["fy"])
            self.cx = opaque(mi.Float, props["cx"])
            self.cy = opaque(mi.Float, props["cy"])
            size = self.film().size()
            self.film_w, self.film_h = float(size[0]), float(size[1])
            self.set_window(0, 0)
            self.set_distortion(0.0, 0.0, 0.0, 0.0)
            self.set_pwm(0.0, 1.0, 0.0)
            H = self.full_h
            self.set_rows(
                np.zeros(H),
                np.zeros((H, 3)),
                np.zeros((H, 3)),
                np.broadcast_to(np.eye(3), (H, 3, 3)),
                np.zeros((H, 3, 3)),
                1e-3,
            )

        def set_window(self, col: int, row: int) -> None:
            self.win_c = opaque(mi.Float, float(col))
            self.win_r = opaque(mi.Float, float(row))

        def set_pwm(self, freq_hz: float, duty: float, phase_cycles: float) -> None:
            """Waveform phase in cycles at the frame timestamp (t = 0 of ray.time)."""
            self.pwm_f = opaque(mi.Float, float(freq_hz))
            self.pwm_duty = opaque(mi.Float, float(duty))
            self.pwm_phase = opaque(mi.Float, float(phase_cycles))

        def _lit_instant(self, t0, time):
            """An instant in [t0, t0 + exposure] (s) at fraction `time` of the window's on-time.
            F(c) = on-cycles up to phase c (cycles); its inverse maps on-cycles back to phase."""
            f, duty = self.pwm_f, self.pwm_duty

            def F(c):
                return on_cycles(c, duty, dr.floor, dr.minimum)  # scenes.emission

            c0 = t0 * f + self.pwm_phase
            y0, y1 = F(c0), F(c0 + self.exposure * f)
            y = y0 + time * (y1 - y0)
            c = phase_at_on_cycles(y, duty, dr.floor, dr.minimum)
            lit = (f > 0) & (y1 - y0 > 1e-7)
            return dr.select(
                lit,
                dr.clip((c - c0) / dr.maximum(f, 1e-30), 0.0, self.exposure),
                time * self.exposure,
            )

        def set_distortion(self, k1, k2, p1, p2) -> None:
            self.k1, self.k2 = opaque(mi.Float, k1), opaque(mi.Float, k2)
            self.p1, self.p2 = opaque(mi.Float, p1), opaque(mi.Float, p2)

        def set_rows(self, row_start_s, pos, vel, R, R_rate, exposure_s) -> None:
            """Per-row tables for one frame: (H,), (H,3), (H,3), (H,3,3), (H,3,3); seconds, m."""

            def f32(a):
                return (
                    np.ascontiguousarray(a, dtype=np.float32).ravel()
                    if scalar
                    else mi.Float(np.ascontiguousarray(a, dtype=np.float32).ravel())
                )

            self.row_start = f32(row_start_s)
            self.pos, self.vel = f32(pos), f32(vel)
            self.R, self.Rr = f32(R), f32(R_rate)
            self.exposure = opaque(mi.Float, float(exposure_s))

        def _undistort(self, xd, yd):
            # scenes.camera's Brown inverse, traced into the kernel (6 passes: < 1e-7 in x, y)
            return brown_undistort(
                mi.Float(xd), mi.Float(yd), self.k1, self.k2, self.p1, self.p2, n_iter=6
            )

        def sample_ray(self, time, sample1, sample2, sample3, active=True):
            u = self.win_c + sample2.x * self.film_w
            v = self.win_r + sample2.y * self.film_h
            row = mi.UInt32(dr.clip(dr.floor(v), 0, self.full_h - 1))
            if scalar:

                def g(buf, n, k):
                    return float(buf[int(row) * n + k])
            else:

                def g(buf, n, k):
                    return dr.gather(mi.Float, buf, row * n + k, active)

            dt = self._lit_instant(g(self.row_start, 1, 0), time)
            origin = mi.Point3f(*[g(self.pos, 3, k) + g(self.vel, 3, k) * dt for k in range(3)])
            Rm = [g(self.R, 9, k) + g(self.Rr, 9, k) * dt for k in range(9)]
            x, y = self._undistort((u - self.cx) / self.fx, (v - self.cy) / self.fy)
            d = dr.normalize(mi.Vector3f(x, y, 1.0))
            dw = mi.Vector3f(
                Rm[0] * d.x + Rm[1] * d.y + Rm[2] * d.z,
                Rm[3] * d.x + Rm[4] * d.y + Rm[5] * d.z,
                Rm[6] * d.x + Rm[7] * d.y + Rm[8] * d.z,
            )
            ray = mi.Ray3f(origin, dr.normalize(dw))
            ray.time = g(self.row_start, 1, 0) + dt
            return ray, mi.Spectrum(1.0)

        def sample_ray_differential(self, time, sample1, sample2, sample3, active=True):
            ray, w = self.sample_ray(time, sample1, sample2, sample3, active)
            return mi.RayDifferential3f(ray), w

        def to_string(self):
            return f"RollingShutterSensor[{self.full_w}x{self.full_h}]"

    class LampIntegrator(mi.SamplingIntegrator):
        """Emission seen directly plus one light sample per surface hit, and a lamp mask AOV.

        Lamp emission is multiplied by 1/duty under an LED PWM waveform (on for a fraction
        ``duty`` of each period; the mean radiance stays the lamps' nominal radiance): the sensor
        samples only lit instants, and FrameRenderer scales the lamp samples by each row's lit
        fraction (the lamp_mask AOV counts them). ray.time is seconds from the frame timestamp.
        """

        def __init__(self, props):
            super().__init__(props)
            self.set_pwm(0.0, 1.0)

        def set_pwm(self, freq_hz: float, duty: float) -> None:
            """The waveform's timing lives in the sensor; here only whether and how bright."""
            self.pwm_f = opaque(mi.Float, float(freq_hz))
            self.pwm_duty = opaque(mi.Float, float(duty))

        def _gain(self):
            """Lamp emission factor: 1/duty while lit (the sensor samples lit instants only)."""
            return dr.select(self.pwm_f > 0, 1.0 / self.pwm_duty, 1.0)

        def _sample_scalar(self, scene, sampler, ray):
            # One ray at a time with Python objects: a miss has no shape and no emitter.
            si = scene.ray_intersect(mi.Ray3f(ray))
            em = si.emitter(scene)
            L = mi.Spectrum(0.0) if em is None else em.eval(si)
            if not si.is_valid():
                return L, True, [0.0]
            if si.shape.emitter() is not None:
                return L * self._gain(), True, [1.0]
            ds, em_w = scene.sample_emitter_direction(si, sampler.next_2d(), True)
            if ds.pdf != 0.0:
                L += si.bsdf(ray).eval(mi.BSDFContext(), si, si.to_local(ds.d)) * em_w
            return L, True, [0.0]

        def sample(self, scene, sampler, ray, medium=None, active=True):
            if scalar:
                return self._sample_scalar(scene, sampler, ray)
            si = scene.ray_intersect(mi.Ray3f(ray), active)
            valid = si.is_valid()
            lamp = valid & (si.shape.emitter() != None)  # noqa: E711 (Dr.Jit pointer test)
            emitter = si.emitter(scene)
            L = mi.Spectrum(0.0)
            L += dr.select(emitter != None, emitter.eval(si, active), 0.0)  # noqa: E711
            L *= dr.select(lamp, self._gain(), 1.0)
            surf = active & valid & ~lamp
            bsdf = si.bsdf(ray)
            ds, em_w = scene.sample_emitter_direction(si, sampler.next_2d(surf), True, surf)
            surf &= ds.pdf != 0.0
            val = bsdf.eval(mi.BSDFContext(), si, si.to_local(ds.d), surf)
            L += dr.select(surf, val * em_w, 0.0)
            return L, active, [dr.select(lamp, mi.Float(1.0), mi.Float(0.0))]

        def aov_names(self):
            return ["lamp_mask"]

        def to_string(self):
            return "LampIntegrator"

    mi.register_sensor("rolling_shutter", lambda p: RollingShutterSensor(p))
    mi.register_integrator("v2v_lamps", lambda p: LampIntegrator(p))
    _REGISTERED = True


def _sensor_dict(cfg: DatasetConfig, film_w: int, film_h: int, spp: int, role: str) -> dict:
    fx, fy = cfg.camera.focal_px
    cx, cy = cfg.camera.principal_point_px
    # "role" keeps the two sensors' dicts distinct: Mitsuba merges identical plugin dicts.
    return {
        "type": "rolling_shutter",
        "role": role,
        "full_width": cfg.camera.width_px,
        "full_height": cfg.camera.height_px,
        "fx": fx,
        "fy": fy,
        "cx": cx,
        "cy": cy,
        # time in [0, 1): the sensor scales it by each frame's exposure
        "shutter_open": 0.0,
        "shutter_close": 1.0,
        "film": {
            "type": "hdrfilm",
            "width": film_w,
            "height": film_h,
            "rfilter": {"type": "box"},
            "pixel_format": "rgb",
            "component_format": "float32",
        },
        "sampler": {"type": cfg.render.sampler, "sample_count": spp},
    }


def _scene_base(cfg: DatasetConfig, window: tuple[int, int]) -> dict:
    """What every scene of a config holds: the integrator and the two sensors."""
    W, H = cfg.camera.width_px, cfg.camera.height_px
    return {
        "type": "scene",
        "integrator": {"type": "v2v_lamps"},
        "sensor_full": _sensor_dict(cfg, W, H, cfg.render.spp_background, "full"),
        "sensor_window": _sensor_dict(cfg, window[0], window[1], cfg.render.spp, "window"),
    }


def scene_dict(cfg: DatasetConfig, window: tuple[int, int]) -> dict:
    """Mitsuba scene in the target frame (x forward, y left, z up; origin on the road under the
    centre of the target's rear face). Two sensors: the full frame at spp_background and a
    window of `window` (width, height) px at spp, which FrameRenderer moves to each lamp."""
    import mitsuba as mi

    T = mi.ScalarTransform4f
    d = _scene_base(cfg, window)
    for name, to_world in lamp_transforms(cfg).items():
        d[name] = {
            "type": "disk",
            "to_world": to_world,
            "emitter": {
                "type": "area",
                "radiance": {"type": "rgb", "value": list(cfg.lamps.radiance_rgb)},
            },
        }
    if cfg.render.body:
        d["body"] = _body_shape(cfg)
    if cfg.render.road:
        # 2 km square on z = 0: "infinite" for every gap the configs allow.
        d["road"] = {
            "type": "rectangle",
            "to_world": T().scale([1000.0, 1000.0, 1.0]),
            "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": 0.08}},
        }
    if cfg.render.ambient_radiance > 0:
        d["sky"] = {
            "type": "constant",
            "radiance": {"type": "rgb", "value": cfg.render.ambient_radiance},
        }
    return d


# The target lamps' shape ids in the scene, in scenes.track.LAMP_SIDES order.
LAMP_SHAPES = ("lamp_left", "lamp_right")


def lamp_transforms(cfg: DatasetConfig) -> dict:
    """Each lamp disk's to_world (mi.ScalarTransform4f) by shape id, for cfg.lamps: the unit
    disk scaled to the lamp's radius, its normal +z_local turned to -x (the lamps face
    backwards, towards the camera), moved to its centre in the target frame."""
    import mitsuba as mi

    T, r = mi.ScalarTransform4f, cfg.lamps.diameter_m / 2.0
    return {
        name: T().translate(c.tolist()).rotate([0, 1, 0], -90).scale(r)
        for name, c in zip(LAMP_SHAPES, lamp_offsets_target(cfg))
    }


def _body_shape(cfg: DatasetConfig) -> dict:
    """A dark box standing in for the target's body, just ahead of the lamps (trimesh)."""
    import mitsuba as mi
    import trimesh  # ~0.3 s to import, only for a config with a body

    length, width, height, clearance = 4.5, 1.8, 1.15, 0.25
    box = trimesh.creation.box(extents=[length, width, height])
    # Rear face 1 mm ahead of the lamps (x = +0.001) so the lamps sit on it, not inside it.
    box.apply_translation([0.001 + length / 2, 0.0, clearance + height / 2])
    mesh = mi.Mesh(
        "body",
        vertex_count=len(box.vertices),
        face_count=len(box.faces),
        has_vertex_normals=False,
        has_vertex_texcoords=False,
    )
    params = mi.traverse(mesh)
    # Buffer types differ between variants (e.g. ArrayXf in scalar): build the same type.
    params["vertex_positions"] = type(params["vertex_positions"])(
        np.asarray(box.vertices, np.float32).ravel()
    )
    params["faces"] = type(params["faces"])(np.asarray(box.faces, np.uint32).ravel())
    params.update()
    mesh.set_bsdf(
        mi.load_dict(
            {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.03, 0.03, 0.035]}}
        )
    )
    return mesh


def lights_scene_dict(cfg: DatasetConfig, window: tuple[int, int], lights) -> dict:
    """A Mitsuba scene of other lights fixed in one frame of reference (scenes.other_lights.Light,
    centres in that frame), with the same two sensors and integrator as scene_dict and nothing
    else: no road (a wet road's images lie below its plane, where the road would hide them; the
    road's diffuse glow from these lights is left out), no body, no sky (scene_dict has them)."""
    import mitsuba as mi

    T = mi.ScalarTransform4f
    d = _scene_base(cfg, window)
    for light in lights:
        emitter = {"type": "area", "radiance": {"type": "rgb", "value": list(light.radiance_rgb)}}
        c = [float(x) for x in light.centre_m]
        if light.shape == "sphere":
            d[light.name] = {
                "type": "sphere",
                "center": c,
                "radius": light.radius_m,
                "emitter": emitter,
            }
        else:  # a disk facing -x, back towards the camera, as the target's lamps
            d[light.name] = {
                "type": "disk",
                "to_world": T().translate(c).rotate([0, 1, 0], -90).scale(light.radius_m),
                "emitter": emitter,
            }
    return d
