"""The effect protocol and registry.

An effect is a subclass of :class:`Effect` in one file, registered with ``@register``. It
declares its parameters (units, defaults, valid ranges, source of the default magnitude) and
overrides only the hooks it needs. Effects compose: render and model apply them in the order
listed. A user's own effect file is found through ``V2V_EFFECTS_PATH`` (a path list of .py
files or folders) or ``{"name": ..., "file": "my_effect.py"}`` in a config; see
effects.loading.load_effect.

Render-side hooks (identity by default), called by render/dataset_renderer.py:
  plan(cfg, track, plan) -> FramePlan     timing and motion of each row (render/plan.py)
  optics() -> dict                        lens distortion k1, k2, p1, p2 for the sensor
  target_lamps(lamps) -> lamps            the target's true lamps (scenes.config.LampsConfig:
                                          separation, height) where they are not the declared
                                          ones; dataset.json and truth.json keep the declared
  target_lamps_of(lamps, target_name) -> lamps  the same for the tracks of one target vehicle
                                          (scenes.config.TargetConfig; "": cfg.lamps'); default:
                                          target_lamps(lamps) for every target
  emission(track) -> (freq_hz, duty, phase[, drift_hz_per_s])  lamp PWM waveform on the true clock
                                          for a frame of track `track` (index), or None
  image(rgb, meta, rng) -> rgb            what the sensor and optics do to the radiance image
  logs(cfg, frame, row) -> row            what the estimating vehicle's sensors report
  declared(meta_kwargs) -> meta_kwargs    what the camera's header declares (e.g. readout)
  pixel_noise: bool                       True for an effect that draws random pixel noise
                                          into the frames (a Monte Carlo over noise draws,
                                          `v2v montecarlo`, needs frames without it)
  truth(cfg, frame, row) -> row           the ground truth, where the effect changes the world
Model-side hooks (identity by default), called by diagnose/. The fit hooks receive a
FitContext (effects.fitting: the observations, the model's evaluation and the residual
functions diagnose offers; nothing else of diagnose):
  model(fm) -> None                       change or wrap what the estimator believes for every
                                          frame (diagnose.frame_model.FrameModel): claimed time,
                                          row start, exposure, camera pose (attitude, pitch
                                          offsets in time), ego speed, target motion(t), the
                                          target's true lamp offsets (lamp_offsets_m),
                                          projection (distort / undistort), flux gain, PSF
                                          variance, emission (lit_window) and extra noise
                                          (pixel_stats). The numpy math lives in the effect's
                                          file (or in scenes/, where the renderer shares it).
  fittable: bool                          False for effects diagnose cannot score
  remeasures_frames: bool                 True for an effect whose model face re-measures the
                                          frame files under the pixel format it fits
                                          (FrameModel.pixels); observations without frame
                                          files (replicated, simulated) cannot score it
  null() -> dict                          parameter values at which the model side is the
                                          identity (the fit starts there; default: all 0)
  fit_params: tuple[str, ...] | None      parameters diagnose fits (None: all); a Param marked
                                          searchable=True is fitted too, from a search over its
                                          range (fit_starts' default: a frequency of an
                                          amplitude x sin(2 pi f t + phase) effect,
                                          effects.sinusoid_search.search_frequency)
  fit_from_default: bool                  start the fit at the defaults (a singular null)
  fit_choices: dict | None                name -> allowed values: scored one by one (faults)
  fitted_names() -> tuple                 the parameters fitted now (default: fit_params, or
                                          all); an effect whose form changes with its values
                                          (a phase per track replacing one phase) says so
  fit_starts(ctx, base, names, x0, search) -> effects.fitting.Starts: the start vectors over
                                          `names` (default (x0,)), the independent trials of
                                          a search that chose them (look-elsewhere, default
                                          1) and the template the fit moves from (with_values;
                                          default: the effect at its defaults); search is
                                          True when ranking (no start given): a grid search
                                          goes here (e.g. a flicker's frequency x phase,
                                          effects.periodic_search)
  fit_steps(ctx, names) -> dict           name -> typical step of a parameter for the least
                                          squares (default: its range / 1000), where the data
                                          set the scale (a frequency over a long recording)
  profiled() -> dict                      values beyond the Params, one per part of the data
                                          (e.g. a lamp driver's phase per track), as the
                                          effect's constructor takes them (default: none);
                                          reported with the fit and counted in its k
  with_values(values, ctx) -> Effect      this effect at other Param values, its profiled
                                          values held as the data see them (e.g. a phase
                                          where the track's frames are, not at t = 0);
                                          default: the constructor with the profiled values
  profile(ctx, base) -> Effect | None     a copy with the profiled values re-fitted at these
                                          Param values (the fit alternates it with the least
                                          squares); None (default): nothing profiled
  profiled_errors() -> dict               standard errors of the profiled values where profile
                                          estimated them ("target_errors_m.truck.
                                          separation_error_m": m); default none
  describe() -> dict                      name and values as diagnosis.json lists them
                                          (default: the Params; add profiled values)
Model-side parameters are the same Param entries as the render side: what is rendered with
params P is undone by the model side with the same P.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .fitting import FitContext, Starts


class EffectError(ValueError):
    """Unknown effect, unknown parameter or a parameter out of range."""


@dataclass(frozen=True)
class Param:
    name: str
    default: float
    unit: str
    lo: float
    hi: float
    doc: str = ""
    # A parameter the fit cannot reach by following the slope from one start (a frequency: the
    # chi^2 has a minimum every 1 / span Hz): diagnose fits it, from a search over its range
    # (Effect.fit_starts: effects.sinusoid_search.search_frequency for a frequency of an
    # effect of the form amplitude x sin(2 pi f t + phase)), its trials counted in p.
    searchable: bool = False


class Effect:
    name: str = ""
    summary: str = ""  # one line of physics
    source: str = ""  # where the default magnitude comes from
    params: tuple[Param, ...] = ()
    # The user's .py file it was imported from (absolute; effects.loading sets it), None for the
    # library's: describe() names it so diagnosis.json, dataset.json and `v2v report` can load
    # the effect again without V2V_EFFECTS_PATH.
    source_file: str | None = None

    def __init__(self, **values):
        known = {p.name: p for p in self.params}
        unknown = sorted(set(values) - set(known))
        if unknown:
            raise EffectError(
                f"effect {self.name!r}: unknown parameter(s) {', '.join(unknown)}; "
                f"expected some of: {', '.join(known) or 'none'}"
            )
        self.values = {}
        for p in self.params:
            v = values.get(p.name, p.default)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise EffectError(
                    f"effect {self.name!r}: {p.name} = {v!r}: expected a finite number ({p.unit})"
                )
            if not p.lo <= v <= p.hi:
                raise EffectError(
                    f"effect {self.name!r}: {p.name} = {v!r} {p.unit}: expected "
                    f"{p.lo} <= {p.name} <= {p.hi}"
                )
            self.values[p.name] = float(v)

    def __getitem__(self, k):
        return self.values[k]

    @classmethod
    def param_column(cls, field: str, names) -> "np.ndarray":  # noqa: F821
        """One Param field (lo, hi, default) for the parameters `names`, in that order."""
        by_name = {p.name: p for p in cls.params}
        import numpy as np  # (here: the CLIs import effects.base for EffectError, --help stays instant)

        return np.array([getattr(by_name[n], field) for n in names], dtype=float)

    def describe(self) -> dict:
        """The effect as a config/model entry (effects.loading.load_effect takes it back)."""
        d = {"name": self.name, "params": dict(self.values)}
        if self.source_file is not None:
            d["file"] = self.source_file
        return d

    # Render side: identity unless overridden.
    def plan(self, cfg, track, plan):
        return plan

    def optics(self) -> dict:
        return {}

    def target_lamps(self, lamps):
        return lamps

    def target_lamps_of(self, lamps, target_name: str = ""):
        return self.target_lamps(lamps)

    def emission(self, track: int | None = None):
        return None

    def image(self, rgb, meta, rng):
        return rgb

    def logs(self, cfg, frame, row: dict) -> dict:
        return row

    def declared(self, meta_kwargs: dict) -> dict:
        return meta_kwargs

    def truth(self, cfg, frame, row: dict) -> dict:
        """The ground-truth row of a frame, for effects that change what really happened."""
        return row

    pixel_noise: bool = False

    # Model side (diagnose/): identity unless overridden.
    fittable: bool = True
    # (the model face sets FrameModel.pixels: scoring it reads the frame files again)
    remeasures_frames: bool = False
    fit_params: tuple | None = None
    fit_from_default: bool = False  # start fits at the defaults, not at the null
    fit_choices: dict | None = None  # name -> allowed values, for discrete faults

    def model(self, fm) -> None:
        return None

    def fit_starts(self, ctx: FitContext, base, names, x0, search: bool) -> Starts:
        if search and any(p.searchable and p.name in names for p in self.params):
            from .sinusoid_search import search_frequency  # (numpy: --help stays instant)

            return search_frequency(ctx, self, base, names, x0)
        return Starts((x0,))

    def fit_steps(self, ctx: FitContext, names) -> dict:
        """A searchable frequency's step: its phase at the recording's latest instant t moves by
        2 pi t per Hz (the least squares' finite differences then move it by 2 pi / 1000)."""
        if not any(p.searchable and p.unit == "Hz" and p.name in names for p in self.params):
            return {}
        from .sinusoid_search import frequency_step

        return {
            p.name: frequency_step(ctx)
            for p in self.params
            if p.searchable and p.unit == "Hz" and p.name in names
        }

    def null(self) -> dict:
        return {p.name: 0.0 for p in self.params}

    def profiled(self) -> dict:
        return {}

    def with_values(self, values: dict, ctx: FitContext | None = None) -> "Effect":
        return type(self)(**values, **self.profiled())

    def profile(self, ctx: FitContext, base) -> "Effect | None":
        return None

    def profiled_errors(self) -> dict:
        return {}

    def fitted_names(self) -> tuple:
        """fit_params (None: every Param), then every searchable Param not among them."""
        if self.fit_params is None:
            return tuple(p.name for p in self.params)
        extra = tuple(p.name for p in self.params if p.searchable and p.name not in self.fit_params)
        return tuple(self.fit_params) + extra


REGISTRY: dict[str, type[Effect]] = {}


def register(cls: type[Effect]) -> type[Effect]:
    if not cls.name:
        raise EffectError(f"{cls.__name__}: an effect needs a name")
    REGISTRY[cls.name] = cls
    return cls


def traverse(effects) -> list[dict]:
    """Every parameter of `effects` as one flat row each, in the effects' order (as Mitsuba's
    ``mi.traverse`` lists a scene's parameters): effect, parameter, value, unit, lo, hi, doc and
    whether diagnose fits it ("fitted") or keeps it at its value ("held": not in fit_params, or
    the effect cannot be scored). The CLI, the report and the API print these rows."""
    rows = []
    for e in effects:
        fitted = set(e.fitted_names()) if e.fittable else set()
        for p in e.params:
            rows.append(
                {
                    "effect": e.name,
                    "parameter": p.name,
                    "value": e.values[p.name],
                    "unit": p.unit,
                    "lo": p.lo,
                    "hi": p.hi,
                    "role": "fitted" if p.name in fitted else "held",
                    "doc": p.doc,
                }
            )
    return rows
