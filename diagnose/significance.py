"""Whether a candidate effect's fit counts: its calibrated p (calibrate: the chi^2 test of its
chi^2 reduction, scaled by chi^2/dof when above 1, against noise-only refits), significance
(significant: p, BIC and a share of the model's chi^2), worth adding (worth_adding: also large
enough where the model is already consistent, and not a periodic fit the halves of the
recording do not reproduce, NOT_REPRODUCED) and a model's BIC (path_bic). Used by the ranking
and forward selection (diagnose.select) and by what they call (diagnose.cross_validate,
diagnose.combinations).
"""

from __future__ import annotations

import numpy as np

from effects.loading import load_library

from ._numeric import chi2_sf
from .fit import FitResult, full_effect, n_values
from .problem import Problem


def p_text(p: float, calibrated: bool) -> str:
    """A ranking's p for the tables: ">= p" where it is a lower bound (no noise-only runs)."""
    return f"{p:.3g}" if calibrated else f">= {p:.3g}"


def calibrate(fr: FitResult, null_dchi2: list, structured=None) -> None:
    """fr.p_cal from its chi^2 reduction against what pure-noise refits of the same effect
    reduce chi^2 by (null_dchi2; none: factor 1, and p_cal is a lower bound) and, for a searched
    periodic effect, what its search takes out of the recording without its fit (structured:
    chi^2 reductions, diagnose.leftover_null; None: kept as it was, [] cleared): the larger
    factor counts."""
    fr.null_dchi2, fr.calibrated = list(null_dchi2), bool(null_dchi2)
    if structured is not None:
        fr.structured_null_dchi2 = list(structured)
    # Calibration factor: how much a null refit reduces chi^2 compared with chi^2_k.
    c = max(1.0, float(np.mean(null_dchi2)) / fr.k) if null_dchi2 else 1.0
    if fr.structured_null_dchi2 and null_dchi2:
        c = max(c, float(np.mean(fr.structured_null_dchi2)) / fr.k)
    s2 = max(fr.chi2_1 / max(fr.n - fr.k, 1), 1.0)
    fr.p_cal = min(1.0, fr.trials * chi2_sf(max(fr.dchi2, 0.0) / (c * s2), fr.k))


SIGNIFICANT_P = 1e-6
# Below this chi^2/dof the model matches the data within the declared noise (the verdict's
# "consistent" level); forward selection stops there instead of fitting noise.
CONSISTENT_CHI2_DOF = 2.0
MIN_DBIC = 10.0


# ... and it must remove at least this share of the model's chi^2: on many frames p and dBIC pass
# for a sliver of a large misfit, which no model change is worth (the tables' "> 5 % of chi^2").
MIN_REDUCTION_SHARE = 0.05


def significant(fr: FitResult) -> bool:
    return (
        fr.p_cal < SIGNIFICANT_P
        and fr.dbic > MIN_DBIC
        and fr.dchi2 > MIN_REDUCTION_SHARE * fr.chi2_0
    )


# On data the model already fits within the declared noise, an effect must also matter: at least
# one fitted parameter at this share of its realistic default magnitude (a lens k1 of -0.0006
# against -0.05 is statistics, not a lens).
PRACTICAL_SHARE = 0.1


def practically_significant(fr: FitResult) -> bool:
    defaults = {p.name: p.default for p in load_library()[fr.name].params}
    return any(
        abs(v) >= PRACTICAL_SHARE * abs(defaults[k])
        for k, v in fr.values.items()
        if defaults.get(k, 0.0) != 0.0
    )


def worth_adding(fr: FitResult) -> bool:
    """Significant, and where the model was already consistent with the noise, large enough."""
    consistent = fr.chi2_0 / max(fr.n, 1) < CONSISTENT_CHI2_DOF
    if any(fl.startswith(NOT_REPRODUCED) for fl in fr.flags):
        return False  # (a periodic fit the halves do not reproduce: cross_validate)
    return significant(fr) and (not consistent or practically_significant(fr))


NOT_REPRODUCED = "not reproduced on the halves"


# A failing model's chosen effects are attributed when they explain more than this share of its
# excess chi^2 (chi^2 - dof): most of what was wrong, not a part of it.
MOSTLY_EXPLAINED = 0.8


def attributable(chi2_0: float, chi2_1: float, n: int) -> bool:
    """The verdict's test that the chosen effects explain the data (diagnose.verdict): the final
    model (chi2_1 over n residuals) within the declared noise (CONSISTENT_CHI2_DOF) and, where
    the model (chi2_0) failed, MOSTLY_EXPLAINED of its excess explained. (An effect chosen on
    data the model already fits passed the significance tests: that is enough.)"""
    excess0 = chi2_0 - n
    explained = (chi2_0 - chi2_1) / excess0 if excess0 > 0 else 0.0
    fails = chi2_0 / n > CONSISTENT_CHI2_DOF
    return chi2_1 / n < CONSISTENT_CHI2_DOF and (explained > MOSTLY_EXPLAINED or not fails)


def path_bic(prob: Problem, base, chosen) -> float:
    """BIC of base + chosen (scale-free, as FitResult.dbic): n ln(chi2 / n) + k ln n, k the
    fitted values, plus each searched effect's look-elsewhere 2 ln(trials)."""
    ev = prob.evaluate(list(base) + [full_effect(f) for f in chosen])
    n = len(ev["r"])
    k = sum(len(f.names) + n_values(f.profiled) for f in chosen)
    return float(
        n * np.log(max(ev["chi2"], 1e-12) / n)
        + k * np.log(n)
        + sum(2.0 * np.log(f.trials) for f in chosen)
    )
