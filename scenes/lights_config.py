"""Configuration of the lights beside the target's lamps: street lamps, a wet road's
reflections, other vehicles (``other_lights`` in a dataset config; all off by default).

Plain frozen dataclasses validated by scenes.config (this module imports nothing of the project,
so scenes.config can import it). Frames and units: scenes.coordinates (world frame W: x along the
road, y to the left, z up, road surface z = 0). Their geometry: scenes.other_lights.
"""

from __future__ import annotations

from dataclasses import dataclass, field


def _num(lo=None, hi=None, lo_open=False, doc=""):
    """Field metadata read by scenes.config's range check: a number in [lo, hi]."""
    return {"lo": lo, "hi": hi, "lo_open": lo_open, "doc": doc}


@dataclass(frozen=True)
class StreetLampConfig:
    """A street lamp fixed beside the road (world frame W): a glowing sphere, seen from any side."""

    x_m: float = field(default=30.0, metadata=_num(-1e5, 1e5, doc="along the road, world x"))
    y_m: float = field(default=6.0, metadata=_num(-100, 100, doc="world y, positive to the left"))
    height_m: float = field(default=6.0, metadata=_num(0, 50, True, "centre above the road"))
    diameter_m: float = field(default=0.4, metadata=_num(0, 5, True))
    # W m^-2 sr^-1 per RGB channel, as LampsConfig.radiance_rgb (a warm white here).
    radiance_rgb: tuple[float, float, float] = (1.0, 0.8, 0.45)


@dataclass(frozen=True)
class VehicleConfig:
    """Another vehicle's two tail lamps (no body), driving straight along +x at a constant speed.

    Its reference point (the centre of its rear face, on the road) starts gap_to_target_m ahead
    of the target's at each track's t0_s (negative: nearer the camera than the target).
    """

    gap_to_target_m: float = field(default=10.0, metadata=_num(-1e4, 1e4))
    lateral_m: float = field(default=3.5, metadata=_num(-50, 50, doc="world y, positive left"))
    speed_mps: float = field(default=0.0, metadata=_num(0, 100))
    separation_m: float = field(default=1.0, metadata=_num(0, 5, True, "centre to centre"))
    height_m: float = field(default=0.8, metadata=_num(0, 5, True, "centre above the road"))
    diameter_m: float = field(default=0.10, metadata=_num(0, 2, True))
    radiance_rgb: tuple[float, float, float] = (1.0, 0.02, 0.01)


@dataclass(frozen=True)
class OtherLightsConfig:
    """Lights beside the target's lamps.

    wet_road_reflection: the fraction of a lamp's flux that a wet road (the plane z = 0) mirrors
    towards the camera (specular reflection; water's Fresnel reflectance is 0.02 at normal
    incidence and grows towards grazing, where a camera sees the road); 0 = a dry road. Each
    lamp then gets a mirror image at its mirror point (x, y, -z) below the road plane, its radius
    reflection_blur_m larger (the road's roughness spreads the specular image) and its radiance
    lower so that its flux is that fraction of the lamp's (scenes.other_lights.mirror_image).
    """

    street_lamps: tuple[StreetLampConfig, ...] = ()
    vehicles: tuple[VehicleConfig, ...] = ()
    wet_road_reflection: float = field(default=0.0, metadata=_num(0, 1))
    reflection_blur_m: float = field(default=0.0, metadata=_num(0, 5))
    reflect_target: bool = True  # the target's own lamps mirrored too (when the road is wet)

    @property
    def any(self) -> bool:
        """Whether there is anything to render beside the target's lamps."""
        return bool(self.street_lamps or self.vehicles or self.wet_road_reflection > 0)


def consistency_errors(o: OtherLightsConfig) -> list[str]:
    """What is inconsistent in o (messages naming the key), [] when nothing."""
    errs = []
    for i, v in enumerate(o.vehicles):
        if v.diameter_m >= v.separation_m:
            errs.append(
                f"other_lights.vehicles[{i}].diameter_m = {v.diameter_m}: expected less than its "
                f"separation_m = {v.separation_m} (the disks would overlap)"
            )
    for key, items in (("vehicles", o.vehicles), ("street_lamps", o.street_lamps)):
        for i, v in enumerate(items):
            if any(c < 0 for c in v.radiance_rgb):
                errs.append(
                    f"other_lights.{key}[{i}].radiance_rgb = {list(v.radiance_rgb)}: "
                    "expected values >= 0"
                )
    return errs
