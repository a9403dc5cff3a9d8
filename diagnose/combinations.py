"""After forward selection (diagnose.select.select): the confounded effects of the first ranking
fitted jointly with the chosen ones (try_combinations), and a searched periodic effect fitted
jointly with the candidates it may be standing in for (try_alias_partners).

Why: a flicker searched alone over a long recording can take a frame-rate alias of its true
frequency (f + k fps: frames 1/fps apart see the same phase, only the few rows across a lamp tell
them apart) at a duty that mimics another effect's time shift: 400 Hz at 50 % beside a 4 ms
exposure is fitted alone at 471.6 Hz (+2 x fps) and 84 % duty (issue 27), and forward selection
then adds a lens instead of the exposure. Fitted with the exposure in, the same search lands on
400 Hz. So for each periodic effect chosen (one with an alias set, FitResult.aliases) each of
the first ranking's ALIAS_PARTNERS best other candidates worth adding is fitted first, then the
periodic effect searched again over its whole band with that partner in (its alias set
recomputed there), both refitted jointly (diagnose.joint_fit.fit_candidate) and calibrated by
the same noise-only runs as the ranking (diagnose.select.rank, passed in); the combination is kept where
both are still worth adding, the periodic one reproduces on the halves of the recording
(diagnose.cross_validate.periodic_reproduces) and its BIC (path_bic, the search's trials
counted) is lower.
"""

from __future__ import annotations


from .cross_validate import periodic_reproduces
from .joint_fit import rescored_joint
from .significance import path_bic, worth_adding

# The first ranking's best candidates worth adding (not periodic themselves, not chosen) that
# a periodic effect is refitted beside: each costs one more search of its frequency.
ALIAS_PARTNERS = 2


def fold_of(f_new: float, f_old: float, aliases) -> str:
    """How f_new relates to f_old: "k x fps" where the alias set (kinds "+k x fps") gives the
    frame rate and f_new is within 1 % of fps of f_old + k fps, else "another minimum"."""
    fps = [
        (a["freq_hz"] - f_old) / int(a["kind"].split()[0])
        for a in aliases
        if a["kind"].endswith("x fps") and int(a["kind"].split()[0])
    ]
    if not fps:
        return "another minimum"
    rate = sum(fps) / len(fps)
    k = round((f_new - f_old) / rate)
    if k and abs(f_new - f_old - k * rate) < 0.01 * rate:
        return f"{k:+d} x fps"
    return "the same frequency" if abs(f_new - f_old) < 0.01 * rate else "another minimum"


def _joint_with(rank, prob, base, names, along, n_null, progress, label):
    """The best of `names` ranked beside the effects `along` (rank: fitted jointly with them,
    half the noise-only runs, at least one) and the joint set it makes (along's effects at
    their joint values, it last), each effect's chi2_0 that of the set without it."""
    fr = rank(
        prob, base, max(1, n_null // 2), names=names, progress=progress, label=label, along=along
    )[0]
    return fr, rescored_joint(prob, base, fr.joint[:-1] + [fr] if fr.joint else [fr])


def try_alias_partners(prob, base, first, chosen, bic, max_effects, n_null, progress, rank):
    """The module docstring's combinations for the first periodic effect in `chosen` (FitResults;
    first: the first ranking; rank: diagnose.select.rank, which calls this). Returns (the
    chosen effects, their BIC, the combinations tried: effects, BIC, BIC before, p, worth
    adding, kept, and a note of the periodic frequency before and after and which alias it
    moved to)."""
    tried = []
    for periodic in [f for f in chosen if f.aliases and "freq_hz" in f.values][:1]:
        names = {f.name for f in chosen}
        partners = [f for f in first if f.name not in names and not f.aliases and worth_adding(f)][
            :ALIAS_PARTNERS
        ]
        # (the effects chosen before it: those after were chosen to fit around its alias)
        at = next(i for i, f in enumerate(chosen) if f is periodic)
        others, later = chosen[:at], chosen[at + 1 :]
        for partner in partners:
            if len(others) + 2 > max_effects:
                break
            label = ", ".join(f.name for f in others) or "the model"
            with_partner, before = _joint_with(
                rank,
                prob,
                base,
                [partner.name],
                others,
                n_null,
                progress,
                f"{partner.name} first (beside {label}):",
            )
            again, combo = _joint_with(
                rank,
                prob,
                base,
                [periodic.name],
                before,
                n_null,
                progress,
                f"{periodic.name} searched again beside {partner.name}:",
            )
            combo_bic = path_bic(prob, base, combo)
            ok = worth_adding(with_partner) and worth_adding(again)
            if ok and combo_bic < bic:  # (and it must reproduce on the halves, as in the path)
                ok = periodic_reproduces(prob, base, before, again)["reproduced"]
            keep = bool(ok and combo_bic < bic)
            f0, f1 = periodic.values["freq_hz"], again.values["freq_hz"]
            tried.append(
                {
                    "effects": [f.name for f in combo],
                    "bic": float(combo_bic),
                    "bic_before": float(bic),
                    "delta_chi2": float(again.dchi2),
                    "p_calibrated": float(min(again.p_cal, with_partner.p_cal)),
                    "worth_adding": bool(ok),
                    "kept": keep,
                    "note": (
                        f"{periodic.name} searched again with {partner.name} in: "
                        f"{f0:.5g} -> {f1:.5g} Hz ({fold_of(f1, f0, periodic.aliases)})"
                    ),
                }
            )
            if keep:
                chosen, bic = _offer_again(
                    rank, prob, base, combo, combo_bic, later, n_null, progress
                )
                tried[-1]["effects_after"] = [f.name for f in chosen]
                break
    return chosen, bic, tried


def _offer_again(rank, prob, base, combo, bic, later, n_null, progress):
    """The effects forward selection had chosen after the periodic one (`later`), offered again
    beside the new combination one at a time (best first, rank), each kept where it is still
    worth adding and lowers the BIC: a real effect stays, one that only fitted around the
    alias goes."""
    rest = [f.name for f in later]
    while rest:
        fr, grown = _joint_with(
            rank,
            prob,
            base,
            rest,
            combo,
            n_null,
            progress,
            f"again beside {', '.join(f.name for f in combo)}:",
        )
        grown_bic = path_bic(prob, base, grown)
        if not (worth_adding(fr) and grown_bic < bic):
            break
        combo, bic = grown, grown_bic
        rest.remove(fr.name)
    return combo, bic


# Confounded effects of the first ranking fitted jointly with the chosen ones (try_combinations): at
# most this many.
MAX_COMBINATIONS = 2


def try_combinations(
    prob, base, first: list, chosen: list, bic: float, max_effects: int, n_null, progress, rank
) -> tuple[list, list]:
    """Forward selection stops once the model is at the declared noise level, and a confounded
    pair (a clock offset and a readout error both delay a lamp's capture) then ends with one of
    the two taking the other's share. Each effect of the first ranking that is confounded with a
    chosen one (flag_confounded's "confounded with"; at most MAX_COMBINATIONS) is re-ranked
    fitted jointly with the chosen effects (rank's along: the same noise-only calibration) and
    kept when it is still worth adding (worth_adding) and the combination's BIC (path_bic) is
    lower. Then a periodic effect chosen is searched again beside the candidates it may stand
    in for (try_alias_partners: a flicker at a frame-rate alias of its frequency mimicking an
    exposure). rank: diagnose.select.rank (passed in: select imports this module). Returns (the
    chosen effects, the combinations tried: effects, BIC, p, kept)."""
    names = {f.name for f in chosen}
    alts = [
        f
        for f in first
        if f.name not in names
        and any(fl.startswith(f"confounded with {n} ") for n in names for fl in f.flags)
    ][:MAX_COMBINATIONS]
    tried = []
    for alt in alts:
        if len(chosen) >= max_effects:
            break
        label = f"jointly with {', '.join(f.name for f in chosen)}:"
        fr, combo = _joint_with(rank, prob, base, [alt.name], chosen, n_null, progress, label)
        combo_bic = path_bic(prob, base, combo)
        keep = bool(worth_adding(fr) and combo_bic < bic)
        tried.append(
            {
                "effects": [f.name for f in combo],
                "bic": float(combo_bic),
                "bic_before": float(bic),
                "delta_chi2": float(fr.dchi2),
                "p_calibrated": float(fr.p_cal),
                "worth_adding": bool(worth_adding(fr)),
                "kept": keep,
            }
        )
        if keep:
            chosen, bic = combo, combo_bic
    chosen, bic, aliased = try_alias_partners(
        prob, base, first, chosen, bic, max_effects, n_null, progress, rank
    )
    return chosen, tried + aliased
