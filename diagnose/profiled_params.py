"""The fitted parameters of several FitResults with their profiled values that carry a standard
error (Effect.profiled_errors: lamp_geometry's per-target separation and height, issue 27), in
one vector for the joint covariance (diagnose.identifiability).

The least squares fits an effect's Params and profiles the rest (a pair per target re-fitted at
each step, Effect.profile), so the profiled values' errors come from their own block alone: they
say nothing of how a target's separation trades against a lens or the clock. Stacked here beside
the Params, the joint Jacobian gives their correlations with every other fitted parameter and the
scene unknowns. A profiled value is set by rebuilding the effect from its Params and its
profiled() dict with that one value changed (the constructor takes both: Effect.with_values).
"""

from __future__ import annotations

import copy

import numpy as np

from .fit import flat_values
from .joint_fit import JointParams


def profiled_keys(fr) -> list[str]:
    """The dotted keys of fr's profiled values that have a standard error in fr.errors."""
    return [k for k in flat_values(fr.profiled or {}) if k in fr.errors]


def _set(nested: dict, dotted: str, value: float) -> dict:
    """A deep copy of `nested` with the value at dotted key `dotted` set."""
    out = copy.deepcopy(nested)
    *path, last = dotted.split(".")
    node = out
    for part in path:
        node = node[part]
    node[last] = float(value)
    return out


class ReportedParams:
    """JointParams (slots of Params) followed by every fit's profiled values with a standard
    error: x0, scale (finite-difference sizes: the step is 1e-3 of it, here one standard error),
    lo, hi, labels ("lamp_geometry.target_errors_m.truck.separation_error_m") and at(x)."""

    def __init__(self, prob, fits: list):
        self.params = JointParams(prob, fits)
        self.extra = [(j, key) for j, fr in enumerate(fits) for key in profiled_keys(fr)]
        flat = [flat_values(fr.profiled or {}) for fr in fits]
        sig = np.array([fits[j].errors[key] for j, key in self.extra], dtype=float)
        sig = np.where(np.isfinite(sig) & (sig > 0), sig, 1e-6)
        p = self.params
        self.x0 = np.concatenate([p.x0, [float(flat[j][key]) for j, key in self.extra]])
        self.scale = np.concatenate([p.scale, 1e3 * sig])
        self.lo = np.concatenate([p.lo, np.full(len(self.extra), -np.inf)])
        self.hi = np.concatenate([p.hi, np.full(len(self.extra), np.inf)])
        self.labels = p.labels + [f"{fits[j].name}.{key}" for j, key in self.extra]

    def at(self, x) -> list:
        k = len(self.params.x0)
        effects = self.params.at(x[:k])
        for (j, key), v in zip(self.extra, x[k:]):
            e = effects[j]
            effects[j] = type(e)(**e.values, **_set(e.profiled(), key, v))
        return effects
