"""Typed, validated configuration of a dataset: camera, shutter, lamps, render settings, tracks.

A config is a JSON-compatible dict; :func:`load_config` turns it into frozen dataclasses and
rejects anything unexpected with a :class:`ConfigError` that names the offending key path, the
value and what was expected. Units are in the field names (``_m``, ``_s``, ``_mps``, ``_deg``).
"""

from __future__ import annotations

import dataclasses
import difflib
import itertools
import json
import math
import typing
import warnings
from dataclasses import dataclass, field
from typing import Any

from .lights_config import OtherLightsConfig, consistency_errors
from .targets_config import TargetConfig, target_errors


class ConfigError(ValueError):
    """A configuration value is missing, unknown, of the wrong type or out of range."""


class ReadoutOverrunWarning(UserWarning):
    """The rolling-shutter readout is longer than the frame period (the paper's preset)."""


def _num(lo=None, hi=None, lo_open=False, doc=""):
    """Field metadata: a finite number in [lo, hi] (lo excluded if lo_open)."""
    return {"lo": lo, "hi": hi, "lo_open": lo_open, "doc": doc}


@dataclass(frozen=True)
class CameraConfig:
    """Pinhole camera on the estimating vehicle. Frames: see scenes.coordinates."""

    focal_mm: float = field(default=35.0, metadata=_num(0, None, True, "lens focal length"))
    sensor_width_mm: float = field(default=36.0, metadata=_num(0, None, True))
    sensor_height_mm: float = field(default=24.0, metadata=_num(0, None, True))
    width_px: int = field(default=3600, metadata=_num(2, 20000))
    height_px: int = field(default=2400, metadata=_num(2, 20000))
    # Mount position in the ego vehicle frame (x forward, y left, z up), metres.
    mount_forward_m: float = field(default=0.0, metadata=_num(-10, 10))
    mount_left_m: float = field(default=0.0, metadata=_num(-5, 5))
    mount_height_m: float = field(default=0.8, metadata=_num(0, 5, True))
    # Mount attitude, degrees (sign conventions in scenes.coordinates.R_world_camera).
    yaw_deg: float = field(default=0.0, metadata=_num(-45, 45))
    pitch_deg: float = field(default=0.0, metadata=_num(-45, 45))
    roll_deg: float = field(default=0.0, metadata=_num(-45, 45))

    @property
    def pixel_pitch_mm(self) -> tuple[float, float]:
        return (self.sensor_width_mm / self.width_px, self.sensor_height_mm / self.height_px)

    @property
    def focal_px(self) -> tuple[float, float]:
        """(fx, fy) in pixels: focal length over pixel pitch (paper: 35 mm / 10 um = 3500 px)."""
        px, py = self.pixel_pitch_mm
        return (self.focal_mm / px, self.focal_mm / py)

    @property
    def principal_point_px(self) -> tuple[float, float]:
        return (self.width_px / 2.0, self.height_px / 2.0)


SHUTTER_MODES = ("rolling", "global")
READOUT_DIRECTIONS = ("top_to_bottom", "bottom_to_top")
LINE_TIME_CONVENTIONS = ("T/H", "T/(H-1)")
TIMESTAMP_REFS = ("first_row_start", "mean_row_mid", "last_row_end")


@dataclass(frozen=True)
class ShutterConfig:
    """Sensor readout and exposure. Row timing itself lives in scenes.shutter."""

    mode: str = field(default="rolling", metadata={"choices": SHUTTER_MODES})
    readout_s: float = field(
        default=0.1, metadata=_num(0, 10, doc="first row start to last row start")
    )
    frame_rate_hz: float = field(default=36.0, metadata=_num(0, 10000, True))
    exposure_s: float = field(default=0.001, metadata=_num(0, 10, True, "per-row integration time"))
    direction: str = field(default="top_to_bottom", metadata={"choices": READOUT_DIRECTIONS})
    line_time_convention: str = field(default="T/H", metadata={"choices": LINE_TIME_CONVENTIONS})
    timestamp_ref: str = field(default="first_row_start", metadata={"choices": TIMESTAMP_REFS})
    # Rows rendered at one instant; 1 gives exact per-row timing (see scenes.shutter).
    band_rows: int = field(default=1, metadata=_num(1, 20000))
    # The paper's 0.1 s readout does not fit its 27.8 ms frame period: allowed only when asked.
    allow_readout_overrun: bool = False

    @property
    def frame_period_s(self) -> float:
        return 1.0 / self.frame_rate_hz


@dataclass(frozen=True)
class LampsConfig:
    """The target's two LED tail lamps: round emissive disks facing backwards (-x)."""

    diameter_m: float = field(default=0.10, metadata=_num(0, 2, True))
    separation_m: float = field(default=1.0, metadata=_num(0, 5, True, "centre to centre"))
    height_m: float = field(default=0.8, metadata=_num(0, 5, True, "centre above the road"))
    # Mean radiance over the exposure, W m^-2 sr^-1 per RGB channel (Mitsuba's rgb units).
    radiance_rgb: tuple[float, float, float] = (1.0, 0.02, 0.01)


SAMPLERS = ("stratified", "independent", "multijitter")
VARIANTS = ("auto", "cuda", "llvm", "scalar")


@dataclass(frozen=True)
class RenderConfig:
    """How frames are rendered (Monte Carlo settings and the scene's extras)."""

    spp: int = field(default=64, metadata=_num(1, 65536, doc="samples per pixel near the lamps"))
    spp_background: int = field(default=4, metadata=_num(1, 65536))
    sampler: str = field(default="stratified", metadata={"choices": SAMPLERS})
    seed: int = field(default=0, metadata=_num(0, 2**31 - 1))
    variant: str = field(default="auto", metadata={"choices": VARIANTS})
    road: bool = True
    body: bool = True
    # Uniform sky radiance, W m^-2 sr^-1 (0 = night).
    ambient_radiance: float = field(default=0.0, metadata=_num(0, 1e6))
    # Pixels added around the lamps' predicted extent to form the high-spp window.
    lamp_window_margin_px: int = field(default=12, metadata=_num(0, 20000))
    # EXR pixel type of R, G, B: "half" halves the files (precision 2^-11, below MC noise).
    pixel_type: str = field(default="half", metadata={"choices": ("half", "float")})


@dataclass(frozen=True)
class TrajectoryConfig:
    """One vehicle's straight-line motion in the world frame: x(t) = x0 + v t + a t^2 / 2.

    A decelerating vehicle stops at v = 0 and stays there.
    """

    start_x_m: float = field(default=0.0, metadata=_num(-1e5, 1e5))
    lateral_m: float = field(default=0.0, metadata=_num(-50, 50, doc="y, positive to the left"))
    speed_mps: float = field(default=0.0, metadata=_num(0, 100))
    accel_mps2: float = field(default=0.0, metadata=_num(-15, 15))


@dataclass(frozen=True)
class TrackConfig:
    """Consecutive frames of one ego/target pair, starting at t0_s."""

    ego: TrajectoryConfig = TrajectoryConfig()
    target: TrajectoryConfig = TrajectoryConfig(start_x_m=15.0)
    n_frames: int = field(default=6, metadata=_num(1, 1_000_000))
    t0_s: float = field(default=0.0, metadata=_num(-1e6, 1e6))
    # The target vehicle's name among DatasetConfig.targets; "": the one ``lamps`` describes.
    target_name: str = ""


@dataclass(frozen=True)
class SweepConfig:
    """Tracks generated as the product of these lists (used when ``tracks`` is empty).

    A gap is the target's lead over the ego vehicle at the track's middle frame, so closing and
    opening tracks stay centred on it.
    """

    ego_speeds_mps: tuple[float, ...] = (0.0, 15.0, 30.0)
    target_speeds_mps: tuple[float, ...] = (0.0, 15.0, 30.0)
    gaps_m: tuple[float, ...] = (15.0,)
    lateral_offsets_m: tuple[float, ...] = (0.0,)
    n_frames: int = field(default=6, metadata=_num(1, 1_000_000))
    # Target vehicles (TrackConfig.target_name) in the product too; empty: ("",), lamps' only.
    target_names: tuple[str, ...] = ()


@dataclass(frozen=True)
class DatasetConfig:
    name: str = "paper"
    camera: CameraConfig = CameraConfig()
    shutter: ShutterConfig = ShutterConfig()
    lamps: LampsConfig = LampsConfig()
    render: RenderConfig = RenderConfig()
    sweep: SweepConfig = SweepConfig()
    tracks: tuple[TrackConfig, ...] = ()
    # Effects applied when frames are made: [{"name": ..., "params": {...}}, ...] (see effects/).
    effects: tuple[dict, ...] = ()
    # Street lamps, reflections, other vehicles (scenes.lights_config): off by default.
    other_lights: OtherLightsConfig = OtherLightsConfig()
    # Named target vehicles with lamps of their own, for tracks whose target_name names one.
    targets: tuple[TargetConfig, ...] = ()

    def expanded_tracks(self) -> tuple[TrackConfig, ...]:
        """The explicit tracks, or the sweep's product when none are given."""
        if self.tracks:
            return self.tracks
        s = self.sweep
        t_mid = (s.n_frames - 1) / 2.0 * self.shutter.frame_period_s
        grid = (s.target_names or ("",), s.gaps_m, s.lateral_offsets_m, s.ego_speeds_mps)
        return tuple(
            TrackConfig(
                ego=TrajectoryConfig(0.0, 0.0, ve, 0.0),
                target=TrajectoryConfig(gap - (vt - ve) * t_mid, lat, vt, 0.0),
                n_frames=s.n_frames,
                target_name=name,
            )
            for name, gap, lat, ve, vt in itertools.product(*grid, s.target_speeds_mps)
        )

    def to_dict(self) -> dict:
        d = _to_jsonable(dataclasses.asdict(self))
        # (absent when off or unnamed: a dataset keeps its config_sha256)
        if not self.other_lights.any:
            d.pop("other_lights")
        if not self.targets:
            d.pop("targets")
        if not self.sweep.target_names:
            d["sweep"].pop("target_names")
        for tr in (tr for tr in d["tracks"] if not tr["target_name"]):
            tr.pop("target_name")
        return d


def _to_jsonable(x):
    if isinstance(x, dict):
        return {k: _to_jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_to_jsonable(v) for v in x]
    return x


# --------------------------------------------------------------------------------------------
# Strict conversion from plain dicts.


def _convert(tp, value, path: str):
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        if isinstance(value, tp):
            return value
        if not isinstance(value, dict):
            raise ConfigError(
                f"{path}: expected an object with keys of {tp.__name__}, got {value!r}"
            )
        return _from_dict(tp, value, path)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{path}: expected true or false, got {value!r}")
        return value
    if tp is int:
        if (
            isinstance(value, bool)
            or not isinstance(value, (int, float))
            or (isinstance(value, float) and (not math.isfinite(value) or value != int(value)))
        ):
            raise ConfigError(f"{path}: expected an integer, got {value!r}")
        return int(value)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{path}: expected a number, got {value!r}")
        if not math.isfinite(value):
            raise ConfigError(f"{path}: expected a finite number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{path}: expected a string, got {value!r}")
        return value
    if tp is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{path}: expected an object, got {value!r}")
        return dict(value)
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{path}: expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, f"{path}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{path}: expected a list of {len(args)} values, got {value!r}")
        return tuple(_convert(a, v, f"{path}[{i}]") for i, (a, v) in enumerate(zip(args, value)))
    raise ConfigError(f"{path}: unsupported type {tp}")  # pragma: no cover (programming error)


def _check_range(f: dataclasses.Field, value, path: str):
    md = f.metadata
    if "choices" in md and value not in md["choices"]:
        raise ConfigError(f"{path}: expected one of {', '.join(md['choices'])}; got {value!r}")
    lo, hi = md.get("lo"), md.get("hi")
    if lo is not None and (value < lo or (md.get("lo_open") and value == lo)):
        rel = ">" if md.get("lo_open") else ">="
        raise ConfigError(f"{path}: expected a value {rel} {lo}, got {value!r}")
    if hi is not None and value > hi:
        raise ConfigError(f"{path}: expected a value <= {hi}, got {value!r}")


def _from_dict(cls, d: dict, path: str):
    hints = typing.get_type_hints(cls)
    names = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(d) - set(names))
    if unknown:
        guesses = [
            f"{k!r} -> did you mean {m[0]!r}?"
            for k in unknown
            if (m := difflib.get_close_matches(k, names, n=1))
        ]
        where = f"{path}: " if path else "config: "  # the top level has no dotted path
        raise ConfigError(
            f"{where}unknown key(s) {', '.join(map(repr, unknown))}"
            + (f" ({'; '.join(guesses)})" if guesses else "")
            + f"; expected some of: {', '.join(names)}"
        )
    kwargs = {}
    for name, value in d.items():
        sub = f"{path}.{name}" if path else name
        v = _convert(hints[name], value, sub)
        _check_range(names[name], v, sub)
        kwargs[name] = v
    return cls(**kwargs)


def load_config(d: dict) -> DatasetConfig:
    """Validate a plain dict into a DatasetConfig; raises ConfigError naming the bad key."""
    if not isinstance(d, dict):
        raise ConfigError(f"config: expected an object, got {type(d).__name__}")
    cfg = _from_dict(DatasetConfig, d, "")
    _check_consistency(cfg)
    return cfg


def _check_consistency(cfg: DatasetConfig) -> None:
    sh = cfg.shutter
    if sh.mode == "rolling" and sh.readout_s > sh.frame_period_s:
        msg = (
            f"shutter.readout_s = {sh.readout_s} s is longer than the frame period "
            f"1/shutter.frame_rate_hz = {sh.frame_period_s:.4f} s: a real sensor cannot read "
            f"{cfg.camera.height_px} rows in that time (expected readout_s <= frame period)"
        )
        if not sh.allow_readout_overrun:
            raise ConfigError(msg + "; set shutter.allow_readout_overrun=true to render it anyway")
        warnings.warn(
            "READOUT OVERRUN (kept as asked, not fixed): " + msg,
            ReadoutOverrunWarning,
            stacklevel=3,
        )
    if sh.band_rows > cfg.camera.height_px:
        raise ConfigError(
            f"shutter.band_rows = {sh.band_rows}: expected at most "
            f"camera.height_px = {cfg.camera.height_px}"
        )
    if cfg.render.spp_background > cfg.render.spp:
        raise ConfigError(
            f"render.spp_background = {cfg.render.spp_background}: expected at most "
            f"render.spp = {cfg.render.spp}"
        )
    if cfg.render.sampler == "stratified":
        # Mitsuba's stratified sampler rounds other counts up to a square: the header would lie.
        for key in ("spp", "spp_background"):
            n = getattr(cfg.render, key)
            if math.isqrt(n) ** 2 != n:
                raise ConfigError(
                    f"render.{key} = {n}: the stratified sampler needs a perfect "
                    f"square (e.g. {math.isqrt(n) ** 2 or 1} or {(math.isqrt(n) + 1) ** 2}); "
                    'or set render.sampler="independent"'
                )
    if cfg.lamps.diameter_m >= cfg.lamps.separation_m:
        raise ConfigError(
            f"lamps.diameter_m = {cfg.lamps.diameter_m}: expected less than "
            f"lamps.separation_m = {cfg.lamps.separation_m} (the disks would overlap)"
        )
    if errs := target_errors(cfg):
        raise ConfigError("; ".join(errs))
    if any(v < 0 for v in cfg.lamps.radiance_rgb):
        raise ConfigError(f"lamps.radiance_rgb = {cfg.lamps.radiance_rgb}: expected values >= 0")
    if errs := consistency_errors(cfg.other_lights):
        raise ConfigError("; ".join(errs))
    for i, e in enumerate(cfg.effects):
        if not isinstance(e, dict) or "name" not in e:
            raise ConfigError(f"effects[{i}]: expected an object with a 'name', got {e!r}")
    # Geometry (lamps in front of the camera and in view) is checked per frame in scenes.track.


def apply_overrides(d: dict, overrides: list[str]) -> dict:
    """Return a copy of d with ``dotted.key=value`` overrides applied (value parsed as JSON,
    else taken as a string). Unknown keys are caught later by load_config."""
    out = json.loads(json.dumps(d))
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"override {item!r}: expected KEY=VALUE, e.g. shutter.readout_s=0.02")
        key, raw = item.split("=", 1)
        try:
            value: Any = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        node = out
        parts = key.strip().split(".")
        for p in parts[:-1]:
            if not isinstance(node.get(p, {}), dict):
                raise ConfigError(f"override {item!r}: {p!r} is not an object")
            node = node.setdefault(p, {})
        node[parts[-1]] = value
    return out
