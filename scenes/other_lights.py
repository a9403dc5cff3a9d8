"""Where the lights beside the target's lamps are: street lamps, other vehicles' tail lamps and
their mirror images in a wet road (configured by scenes.lights_config, ``other_lights``).

Frames and units: scenes.coordinates. Each light is fixed in one frame of reference - the world
W (street lamps), the target (its lamps' reflections) or another vehicle (its lamps) - and moves
with it; the renderer gives every image row the camera's pose in that frame at the row's own
instant, so the rolling shutter and the exposure smear act on every light that moves relative
to the camera (render.other_lights).

Wet road: the road is the plane z = 0 of W. A specular (mirror) reflection on it shows a lamp at
P = (x, y, z) where its mirror point P' = (x, y, -z) would be: the reflected ray from the lamp to
the camera crosses the road where the straight line from the camera to P' does, for any camera.
A wet road is no perfect mirror: the image carries a fraction rho (wet_road_reflection) of the
lamp's flux, spread (reflection_blur_m) by the road's roughness (mirror_image).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .config import DatasetConfig, TrackConfig, TrajectoryConfig
from .track import lamp_offsets_target, motion_x, vehicle_origin

TARGET, WORLD = "target", "world"


@dataclass(frozen=True)
class Light:
    """One round emitter beside the target's lamps, fixed in one frame of reference.

    frame: "target", "world" or "vehicle_<k>"; centre_m: its centre in that frame (axes of W), m;
    shape: "disk" (facing -x, back towards the camera) or "sphere"; radiance_rgb: W m^-2 sr^-1.
    """

    name: str
    kind: str  # "street_lamp", "vehicle_lamp" or "reflection"
    frame: str
    shape: str
    centre_m: tuple[float, float, float]
    radius_m: float
    radiance_rgb: tuple[float, float, float]


def vehicle_frame(k: int) -> str:
    return f"vehicle_{k}"


def mirror_image(light: Light, rho: float, blur_m: float) -> Light:
    """The light's image in a wet road z = 0: centre at its mirror point (x, y, -z), radius
    r + blur_m, radiance L rho r^2 / (r + blur_m)^2 so that its flux (L pi r^2 for a disk
    facing the camera, L pi r^2 per direction for a sphere) is rho times the light's."""
    x, y, z = light.centre_m
    r2 = light.radius_m + blur_m
    scale = rho * (light.radius_m / r2) ** 2
    return Light(
        name=light.name + "_mirror",
        kind="reflection",
        frame=light.frame,
        shape=light.shape,
        centre_m=(x, y, -z),
        radius_m=r2,
        radiance_rgb=tuple(scale * c for c in light.radiance_rgb),
    )


def other_lights(cfg: DatasetConfig) -> list[Light]:
    """Every light beside the target's lamps, with the wet road's images of every lamp (the
    target's too, unless reflect_target is false); [] when other_lights is off."""
    o = cfg.other_lights
    lights = []
    for i, s in enumerate(o.street_lamps):
        lights.append(
            Light(
                f"street_lamp_{i}",
                "street_lamp",
                WORLD,
                "sphere",
                (s.x_m, s.y_m, s.height_m),
                s.diameter_m / 2.0,
                tuple(s.radiance_rgb),
            )
        )
    for k, v in enumerate(o.vehicles):
        for side, dy in (("left", 0.5), ("right", -0.5)):
            lights.append(
                Light(
                    f"vehicle_{k}_{side}",
                    "vehicle_lamp",
                    vehicle_frame(k),
                    "disk",
                    (0.0, dy * v.separation_m, v.height_m),
                    v.diameter_m / 2.0,
                    tuple(v.radiance_rgb),
                )
            )
    if o.wet_road_reflection > 0:
        lamps = list(lights)
        if o.reflect_target:
            r, L = cfg.lamps.diameter_m / 2.0, tuple(cfg.lamps.radiance_rgb)
            for side, c in zip(("left", "right"), lamp_offsets_target(cfg)):
                c = tuple(float(x) for x in c)
                lamps.append(Light(f"target_{side}", "target_lamp", TARGET, "disk", c, r, L))
        lights += [mirror_image(x, o.wet_road_reflection, o.reflection_blur_m) for x in lamps]
    return lights


def vehicle_trajectory(cfg: DatasetConfig, track: TrackConfig, k: int) -> TrajectoryConfig:
    """Vehicle k's motion in W on this track: gap_to_target_m ahead of the target at t0_s."""
    v = cfg.other_lights.vehicles[k]
    x_t0 = float(motion_x(track.target, track.t0_s)[0]) + v.gap_to_target_m
    return TrajectoryConfig(x_t0 - v.speed_mps * track.t0_s, v.lateral_m, v.speed_mps, 0.0)


def frame_origin(cfg: DatasetConfig, track: TrackConfig, frame: str, t):
    """Origin and velocity in W of a light's frame of reference at times t: ((..., 3) m,
    (..., 3) m/s)."""
    if frame == TARGET:
        return vehicle_origin(track.target, t)
    if frame == WORLD:
        z = np.zeros(np.shape(t) + (3,))
        return z, z.copy()
    if frame.startswith("vehicle_"):
        return vehicle_origin(vehicle_trajectory(cfg, track, int(frame.split("_")[1])), t)
    raise ValueError(f"unknown frame of reference {frame!r}")


def light_centres_world(cfg: DatasetConfig, track: TrackConfig, t) -> dict[str, np.ndarray]:
    """Each other light's centre in W at times t, {name: (..., 3) m}."""
    out = {}
    for light in other_lights(cfg):
        pos, _ = frame_origin(cfg, track, light.frame, t)
        out[light.name] = pos + np.asarray(light.centre_m)
    return out
