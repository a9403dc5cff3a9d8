"""Target lamp geometry: the target's tail lamps are not where lamps.json declares them.

Physics: real targets' lamp centres lie 0.9 m (small cars) to 1.8 m (trucks) apart, at 0.5-1.2 m
above the road. The estimator solves the pair's position from the declared separation S (m): a
true separation S + dS images the pair (S + dS) / S as far apart, so the solved range is
Z S / (S + dS) (a 4 % wider pair: 4 % short) and the lateral offset scales alike; a lamp height
off by dH moves the lamps' rows by fy dH / Z px, which the estimator reads as a height (and,
with the camera's pitch, a range) error. Both as true minus declared, in the target's frame
(scenes.coordinates: x forward, y left, z up; the pair symmetric about the target's centre line).

Per target: where tracks follow different target vehicles (a render's scenes.config
TargetConfig and TrackConfig.target_name; a recording's lamps.json "per_track" entries with a
"target" name, diagnose.data.frame_targets) each target has its own error: target_errors_m
{name: {"separation_error_m": m, "height_error_m": m}} for the tracks of that target, the Params
for every other ("" is the declared lamps' own target). Diagnose fits the Params on the declared
lamps' own target ("", else the one with the most frames: main_target) and every other target's
pair beside them (fit_starts gives the form, profile fits each target's pair by Gauss-Newton with
its standard errors, reported as the fit's errors "target_errors_m.NAME.separation_error_m").

Rendered through the render hook target_lamps_of (render.dataset_renderer: each target's scene
lamps are the true ones, dataset.json and truth.json keep the declared ones, what the estimator
is told). Model side: the frame model's lamp offsets (FrameModel.lamp_offsets_m, (2, 3) or per
frame (N, 2, 3): where the lamps are, diagnose.frame_model.world_state, and what the model's
estimator solves with, diagnose.predict.estimate), declared + these errors.
Observable with a reference (truth.json or truth.csv: the range is known, the image separation
then fixes the true separation); without one the fitted trajectory's range absorbs a separation
error (diagnose.reference_free's observability says so: not observable without a reference).
Default magnitude: 0.1 m of separation (a mid-size car's 1.4 m against a declared 1.3 m), no
height error (assumed).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from effects.base import Effect, EffectError, Param, register

# Gauss-Newton iterations of a profile (the pair's image is nearly linear in the errors: two
# reach the optimum to far below a sigma; the rest stop at once) and its finite-difference step, m.
PROFILE_ITERATIONS = 4
PROFILE_STEP_M = 1e-4


def pair_offsets_m(separation_error_m, height_error_m) -> np.ndarray:
    """What the true lamp offsets add to the declared ones, (..., 2, 3) m in the target frame
    for errors of shape (...): row 0 left (+y), row 1 right (scenes.track.LAMP_SIDES)."""
    s, h = np.asarray(separation_error_m, float) / 2.0, np.asarray(height_error_m, float)
    z = np.zeros_like(s + h)
    return np.stack([np.stack([z, z + s, z + h], -1), np.stack([z, z - s, z + h], -1)], -2)


def frame_targets(obs) -> np.ndarray:
    """Each frame's target name (N,) str (diagnose.data.Observations.target; "" for all)."""
    names = getattr(obs, "target", None)
    return np.full(obs.n, "") if names is None else np.asarray(names, dtype=str)


def main_target(obs) -> str:
    """The target the Params fit: the declared lamps' own ("") where it has frames (so that the
    Params mean the same in any part of the recording), else the one with the most frames."""
    names, counts = np.unique(frame_targets(obs), return_counts=True)
    return "" if "" in names else str(names[np.argmax(counts)])


@register
class LampGeometry(Effect):
    name = "lamp_geometry"
    summary = (
        "the target's lamps are separation_error_m wider and height_error_m higher than declared"
    )
    source = "tail lamps 0.9 m (small cars) to 1.8 m (trucks) apart (issue 27); 0.1 m assumed"
    params = (
        Param("separation_error_m", 0.1, "m", -0.5, 1.0, "true minus declared lamp separation"),
        Param("height_error_m", 0.0, "m", -0.5, 0.5, "true minus declared lamp height"),
    )

    def __init__(self, target_errors_m=None, **values):
        """target_errors_m: {target name: {"separation_error_m": m, "height_error_m": m}} (either
        left out: 0), in place of the Params for the tracks of that target; None: the Params
        for every track."""
        super().__init__(**values)
        self.target_errors = {}
        self.target_sigmas = {}  # the profile's standard errors, m (reported, no physics)
        lims = {p.name: (p.lo, p.hi) for p in self.params}
        for name, errs in (target_errors_m or {}).items():
            ok = isinstance(name, str) and isinstance(errs, dict) and set(errs) <= set(lims)
            ok = ok and all(
                isinstance(v, (int, float)) and lims[k][0] <= v <= lims[k][1]
                for k, v in errs.items()
            )
            if not ok:
                raise EffectError(
                    f"effect 'lamp_geometry': target_errors_m[{name!r}] = {errs!r}: expected "
                    f"some of {lims} (name: (lo, hi) m)"
                )
            self.target_errors[name] = tuple(float(errs.get(k, 0.0)) for k in lims)

    def errors_of(self, target_name: str) -> tuple[float, float]:
        """(separation_error_m, height_error_m) of target `target_name`'s lamps, m."""
        own = (self["separation_error_m"], self["height_error_m"])
        return self.target_errors.get(target_name, own)

    def offsets_m(self, target_name: str = "") -> np.ndarray:
        """What target `target_name`'s true lamp offsets add to its declared ones, (2, 3) m."""
        return pair_offsets_m(*self.errors_of(target_name))

    def target_lamps_of(self, lamps, target_name: str = ""):
        ds, dh = self.errors_of(target_name)
        return dataclasses.replace(
            lamps, separation_m=lamps.separation_m + ds, height_m=lamps.height_m + dh
        )

    def target_lamps(self, lamps):
        return self.target_lamps_of(lamps)

    def model(self, fm) -> None:
        obs = fm.obs
        declared = fm.lamp_offsets_m
        if declared is None:
            per_frame = getattr(obs, "frame_lamp_offsets", None)
            declared = obs.lamp_offsets if per_frame is None else per_frame
        declared = np.asarray(declared, dtype=float)
        if not self.target_errors and declared.ndim == 2:
            fm.lamp_offsets_m = declared + self.offsets_m()
            return
        names = frame_targets(obs)
        err = np.array([self.errors_of(n) for n in np.unique(names)])  # (T, 2)
        idx = np.searchsorted(np.unique(names), names)
        fm.lamp_offsets_m = declared + pair_offsets_m(err[idx, 0], err[idx, 1])  # (N, 2, 3)

    # Fitting: the Params by diagnose's least squares, every other target's pair profiled.
    def profiled(self) -> dict:
        if not self.target_errors:
            return {}
        names = [p.name for p in self.params]
        return {
            "target_errors_m": {
                k: dict(zip(names, v)) for k, v in sorted(self.target_errors.items())
            }
        }

    def describe(self) -> dict:
        return {"name": self.name, "params": {**self.values, **self.profiled()}}

    def profiled_errors(self) -> dict:
        return {
            f"target_errors_m.{name}.{p.name}": float(s[i])
            for name, s in sorted(self.target_sigmas.items())
            for i, p in enumerate(self.params)
        }

    def with_values(self, values: dict, ctx=None) -> "LampGeometry":
        out = type(self)(**values, **self.profiled())
        out.target_sigmas = dict(self.target_sigmas)
        return out

    def fit_starts(self, ctx, base, names, x0, search: bool):
        """Where the recording's tracks follow several targets: the form with a pair per target
        beside the main one's Params (main_target), each started at zero error."""
        from effects.fitting import Starts

        others = sorted(set(map(str, frame_targets(ctx.obs))) - {main_target(ctx.obs)})
        if not others or self.target_errors:
            return Starts((x0,))
        template = type(self)(**self.values, target_errors_m={n: {} for n in others})
        return Starts((x0,), template=template)

    def profile(self, ctx, base):
        """Every named target's pair re-fitted at these Params: Gauss-Newton on the model's
        residuals with a forward-difference Jacobian, kept within the Params' ranges; the
        standard errors from its last Jacobian, (J^T J)^-1 scaled by chi^2/dof (at least 1).
        None without named targets."""
        # (a target without frames here, e.g. in one half of a cross-validation, keeps its value)
        keys = sorted(set(self.target_errors) & set(map(str, frame_targets(ctx.obs))))
        if not keys:
            return None
        lo = np.tile([p.lo for p in self.params], len(keys))
        hi = np.tile([p.hi for p in self.params], len(keys))
        x = np.array([v for k in keys for v in self.target_errors[k]])

        def residual(xs):
            e = self.with_values(self.values)
            e.target_errors = {
                **self.target_errors,
                **{k: (xs[2 * i], xs[2 * i + 1]) for i, k in enumerate(keys)},
            }
            return ctx.evaluate(list(base) + [e])["r"]

        for _ in range(PROFILE_ITERATIONS):
            r = residual(x)
            J = np.stack(
                [(residual(x + PROFILE_STEP_M * u) - r) / PROFILE_STEP_M for u in np.eye(x.size)], 1
            )
            step = np.linalg.lstsq(J, -r, rcond=None)[0]
            x = np.clip(x + step, lo, hi)
            if np.all(np.abs(step) < 0.01 * PROFILE_STEP_M):
                break
        r = residual(x)
        dof = max(r.size - x.size - len(self.params), 1)
        cov = np.linalg.pinv(J.T @ J) * max(float(r @ r) / dof, 1.0)
        sig = np.sqrt(np.maximum(np.diag(cov), 0.0))
        out = type(self)(**self.values)
        out.target_errors = dict(self.target_errors)
        out.target_errors.update(
            {k: (float(x[2 * i]), float(x[2 * i + 1])) for i, k in enumerate(keys)}
        )
        out.target_sigmas = {
            k: (float(sig[2 * i]), float(sig[2 * i + 1])) for i, k in enumerate(keys)
        }
        return out
