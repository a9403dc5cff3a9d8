"""The flicker search is no sink for leftovers (issue 27, item 6): a searched periodic candidate's
look-elsewhere calibration against the recording's own structure, not only against white noise.

White-noise runs (diagnose.select.simulate_null) say how much a search over many frequencies
takes out of noise; they do not say how much it takes out of a structured leftover no library
effect explains (an undeclared tone curve or mosaic, a vibration at a frequency no candidate
searches), which a flicker with a phase per track and a free duty fits in part at any frequency.
A faithful null for that is the recording itself with the candidate's periodic part taken out
(without_fit): every measurement minus what the fitted effect changes in the model's prediction
(centroids, sizes, log fluxes, pixel sds, px / px / 1 / radiance units). Its structure and
noise are the recording's own; its periodic content, where the fit found a real line, is gone.
The same search run on it (structured_null_dchi2) then finds, after a real line, no more than
on white noise (the model's own limit at most); after a sink, most of the structure is still
there and the search finds another "line" about as good elsewhere. diagnose.significance.
calibrate takes the larger of the two calibration factors (its chi^2 reduction over k, in units
of the null's own chi^2/dof after the fit: scaled_dchi2).

This is successive prewhitening, as a periodogram's peaks are tested one at a time (CLEAN,
Lomb-Scargle practice): a line is real when the next one is far below it. Its limit: a second
real periodic effect not in the model (a vibration beside a flicker) counts as structure, so
the first must stand well above what the flicker model takes of it.
"""

from __future__ import annotations

import copy

import numpy as np

from .fit import FitResult, full_effect
from .joint_fit import fit_candidate
from .problem import Problem

# Effects whose frequency a search chooses (cross_validate.PERIODIC's): the ones calibrated here.
SEARCHED = ("led_pwm", "camera_vibration")
# The ranking's flag where the leftover null raised the calibration (diagnose.select.rank).
LEFTOVER_FLAG = "calibrated on its leftover: its search finds {:.3g} without its fit (x chi2/dof)"


def needs_leftover_null(fr: FitResult) -> bool:
    """Whether fr is a searched periodic fit (its frequency chosen from many trials)."""
    return fr.name in SEARCHED and "freq_hz" in fr.values and fr.trials > 1


def without_fit(prob: Problem, model: list, effect) -> Problem:
    """prob's recording with what `effect` adds to the prediction of the effects `model` taken
    out of every measurement (module docstring); the noise model, sigmas and reference as they
    were. Raises nothing: a measurement the effect does not change stays as measured."""
    p0 = prob.evaluate(list(model))["pred"]
    p1 = prob.evaluate(list(model) + [effect])["pred"]
    obs = prob.obs
    out = copy.copy(obs)
    out.uv = obs.uv - (p1["uv"] - p0["uv"])  # (N, 2, 2) px
    size = np.sqrt(obs.m2) - (p1["size"] - p0["size"])  # (N, 2, 2) px
    out.m2 = np.maximum(size, 0.0) ** 2
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(p1["flux"] > 0, p0["flux"] / p1["flux"], 1.0)  # (N, 2)
    out.flux = obs.flux * np.nan_to_num(ratio, nan=1.0, posinf=1.0, neginf=1.0)
    out.ptc_sd = obs.ptc_sd - (p1["pixel_sd"] - p0["pixel_sd"])  # (N, 3); nan stays nan
    return prob.with_obs(out)


def null_args(prob: Problem, base, along: tuple, fr: FitResult) -> tuple:
    """fit_candidate's arguments for the search on the recording without fr's periodic part:
    the model fr was fitted beside (along at their joint values where fr was refitted jointly)."""
    beside = fr.joint[:-1] if fr.joint else list(along)
    model = list(base) + [full_effect(f) for f in beside]
    return (without_fit(prob, model, full_effect(fr)), fr.name, base, tuple(along))


def scaled_dchi2(null_fit: FitResult) -> float:
    """A search's chi^2 reduction on the leftover null in units of its own chi^2/dof after it
    (at least 1): the recording's is divided by its chi^2/dof in the calibrated p already
    (significance.calibrate), so the null's excess scale must not count twice (measured: a
    400 Hz flicker over 2-frame tracks leaves chi2/dof 7 that its null's search shares)."""
    s2 = max(null_fit.chi2_1 / max(null_fit.n - null_fit.k, 1), 1.0)
    return float(max(null_fit.dchi2, 0.0) / s2)


def leftover_fit(prob: Problem, base, along: tuple, fr: FitResult) -> FitResult:
    """fr's candidate searched and fitted again on the recording without fr's periodic part
    (null_args): its structured null, scaled_dchi2 of it the calibration's input."""
    return fit_candidate(*null_args(prob, base, tuple(along), fr))
