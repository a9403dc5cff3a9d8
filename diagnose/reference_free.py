"""Diagnosis without a reference: frames and vehicle logs alone.

With neither truth.json nor truth.csv nobody knows where the target was. Its motion becomes
nuisance parameters, fitted jointly with every candidate effect (diagnose.nuisance: per track
the target's start ahead of the camera, lateral position and speed relative to the ego; the
camera height above the road).

The ego drives at its track's mean logged speed (world frame, x forward); only the relative
motion reaches the image. Starts: the model's own estimator on the measured centroids
(diagnose.predict.estimate), a straight line through its positions per track.

Every residual of the model (diagnose.problem.Problem's blocks) is profiled over the nuisance: Problem.evaluate
refits them by PROFILE_STEPS Gauss-Newton steps with the Jacobian of the base model's best fit,
so an effect is scored on what the trajectory cannot absorb - what the frames themselves
contradict - and its fitted errors are the marginal ones. That Jacobian, its solves and the
start's Levenberg-Marquardt fit work in per-track blocks (diagnose.nuisance_jacobian: 5 model
evaluations per Jacobian whatever the tracks, time and memory linear in the frames).

Observability (observability()): for each library effect, the Jacobian of the whitened
residuals in its parameters at its realistic default magnitude, J_e, and in the nuisance, J_n.
The share of |J_e| that J_n cannot reproduce (|(1 - P_n) J_e| / |J_e|, P_n the projection on
J_n's columns) and the marginal standard error (Fisher information J_e^T (1 - P_n) J_e) say
whether the frames alone pin the parameter; a pure clock offset on constant-speed tracks moves
every lamp exactly as a shifted start does (share ~ 0): "not observable without a reference".
Such effects are listed, never fitted or attributed.

What makes a readout error observable without a reference. A rolling shutter starts row v at
t_frame + v * line_time (s; line_time = readout / H, v in px from the top), so a readout error dT
(s) delays a lamp on row v by dT * v / H. The lamps' row is v = cy + f (h_cam - h_lamp) / X (f px,
heights m, X the range m, pitch 0), so the delay is dT (cy + f dh / X) / H, and the target is seen
where it was v_rel * delay later (m along the road, v_rel m/s the relative speed). Its constant
part is a shifted start (absorbed, like a clock offset); what is left is
    delta_X(t) = v_rel dT f dh / (H X(t))     (m),
a 1 / range curve in time that the constant-speed trajectory (start + speed * t) cannot follow
once the range changes by a large factor over a track; in the image it moves each lamp by
d(u, v)/dt * delay with d(u, v)/dt = f (Y, -dh) v_rel / X^2 px/s (Y its lateral position), so it
is strongest at close range, for fast closing or opening tracks, a large camera-lamp height
difference and lamps off the image centre. The lamp's own rows, read at different instants, are
skewed by du/dt * line_time px per row and stretched by 1 / (1 - dv/dt * line_time) (lamp_image.
rolling_shape): a second, weaker signature (0.1 px per row at 10 m/s, 5 m, 1.7 m aside; a 15 %
readout error changes it by 0.015 px per row).
Measured (2026-12-17, tests/test_diagnose_readout_no_reference.py): with 10 m/s closing and
opening tracks 21 -> 5 m, dh = 1.2 m, 360 x 240, 18 frames, sigma 0.93 ms without a reference
(0.030 ms with one); on 1 m/s tracks 20 -> 6 m, dh = 0.4 m, 16 frames, 0.19 s: not observable.
The ego's speed is logged and its pitch (IMU) enters the rows through the camera attitude; the
trajectory model has no acceleration (an accelerating target is the candidate effect
target_acceleration, fitted and ranked against the readout like any other).
"""

from __future__ import annotations

import numpy as np

from effects.loading import load_library

from . import predict as P
from ._numeric import jacobian, least_squares
from .nuisance_jacobian import TrackJacobian, track_jacobian
from .fit import effect_at, make_effect
from .frame_model import frame_model
from .nuisance import NOT_OBSERVABLE, Nuisance
from .problem import Problem as ReferenceProblem

WEAK = "too weak on these frames"
# A parameter is observable from the frames alone when at least MIN_UNABSORBED of its signature
# is left after the trajectory absorbed what it can (below: degenerate, e.g. a clock offset on
# constant-speed tracks, 5e-5 measured) and its marginal 1-sigma is at most MAX_SIGMA_SHARE of its
# realistic magnitude. It is NOT_OBSERVABLE when degenerate, or when even the largest value its
# range allows stays below DETECT_SIGMAS marginal sigmas while a reference would shrink that sigma
# more than REFERENCE_GAIN times (the trajectory is what hides it). Else it is WEAK on these
# frames: too weak at its realistic magnitude, seen above DETECT_SIGMAS sigma (a 15 ms readout
# error where 2 ms is typical), and still ranked.
MIN_UNABSORBED = 1e-3
MAX_SIGMA_SHARE = 0.5
DETECT_SIGMAS = 3.0
REFERENCE_GAIN = 3.0
# Gauss-Newton steps of the nuisance per evaluation (the residual is nearly linear in it).
PROFILE_STEPS = 2
# Finite-difference step of the observability Jacobian, a share of the realistic magnitude: large
# enough that the predictions' iterative solvers (bisection, fixed points) do not add noise.
STEP_SHARE = 0.05
MAX_HALVINGS = 8


def initial_tracks(obs, base=()) -> tuple[object, Nuisance, np.ndarray]:
    """Renumber obs's log tracks 0..K-1 and start the nuisance from the model's estimator:
    per track a straight line through its positions over the claimed instants, the camera
    height from the lamps' median height below or above it. Returns (obs, Nuisance, eta)."""
    ids, obs.track = np.unique(obs.track, return_inverse=True)
    k, n = obs.track, np.bincount(obs.track)
    t0 = np.full(len(ids), np.inf)
    np.minimum.at(t0, k, obs.t_log_s)
    ve = np.bincount(k, obs.v_meas_mps) / n
    nu = Nuisance(t0_s=t0, ego_speed_mps=ve)
    eta = np.zeros(len(nu.names))
    eta[0] = obs.cfg.camera.mount_height_m
    eta[1::3] = 10.0  # (before the first estimate: enters only its two-lamp time shift)
    for _ in range(2):  # the estimator's two-lamp time shift needs the relative speed
        nu.apply(obs, eta)
        fm = frame_model(obs, list(base))
        mid = P.estimate(obs, fm)["mid"]
        eta[0] = obs.cfg.lamps.height_m - float(np.median(mid[:, 2]))
        # per track the least-squares line x = c0 + c1 tau (tau from the track's t0; c1 = 0
        # where all its frames share one instant), and the mean lateral position
        tau = fm.t_claim_s - t0[k]
        c0, c1 = _track_lines(k, n, tau, mid[:, 0])
        eta[1::3], eta[2::3], eta[3::3] = c0, np.bincount(k, mid[:, 1]) / n, c1
    nu.apply(obs, eta)
    obs.nuisance = (nu, eta)
    return obs, nu, eta


def _track_lines(track, n, tau, x) -> tuple[np.ndarray, np.ndarray]:
    """Per track the least-squares (c0, c1) of x = c0 + c1 tau, c1 = 0 where its tau do not
    vary (as numpy.linalg.lstsq on [1, tau]); linear in the frames."""
    tau_m = np.bincount(track, tau) / n
    x_m = np.bincount(track, x) / n
    dt = tau - tau_m[track]
    stt = np.bincount(track, dt * dt)
    stx = np.bincount(track, dt * (x - x_m[track]))
    spread = np.zeros(len(n))
    np.maximum.at(spread, track, np.abs(dt))
    c1 = np.where(spread > 0, stx / np.where(stt > 0, stt, 1.0), 0.0)
    return x_m - c1 * tau_m, c1


class Problem(ReferenceProblem):
    """diagnose.problem.Problem whose residuals are profiled over the target's trajectory
    (module docstring). obs: loaded without a reference (data.load(..., without_reference=True));
    its tracks are renumbered and started here (initial_tracks) unless they were already."""

    # (evaluate applies the nuisance to self.obs in place: one evaluation at a time)
    THREAD_SAFE = False

    def __init__(self, obs, noise=None, base_effects=()):
        if obs.nuisance is None:
            initial_tracks(obs)
        nu, eta = obs.nuisance
        super().__init__(obs, noise, base_effects)
        self.nu = nu
        base = list(base_effects)
        lo, hi = np.full(eta.size, -np.inf), np.full(eta.size, np.inf)
        lo[0], hi[0] = 0.05, 10.0  # the camera above the road
        sol = least_squares(
            lambda x: self.raw(base, x)["r"],
            eta,
            lo,
            hi,
            nu.scale(),
            max_iter=40,
            jac=lambda x, f, step, hi: self.nuisance_jacobian(base, x, step, hi),
            damped_step=_damped_step,
        )
        self.eta0 = sol.x
        self.J_n = self.nuisance_jacobian(base, sol.x, nu.scale() * 1e-3)
        self.raw(base, self.eta0)

    def nuisance_jacobian(self, effects, eta, step, hi=None) -> TrackJacobian:
        """The whitened residuals' Jacobian in the nuisance at eta, in per-track blocks."""
        raw = lambda x: self.raw(effects, x)  # noqa: E731
        return track_jacobian(raw, eta, raw(eta), self.noise.blocks, step, hi)

    def raw(self, effects, eta) -> dict:
        """The residuals with the nuisance at eta (not profiled)."""
        self.nu.apply(self.obs, eta)
        # (not through the kept results of Problem.evaluate: apply changed self.obs in place)
        ev = super()._evaluate(effects)
        ev["nuisance"] = np.asarray(eta, dtype=float)
        return ev

    def evaluate(self, effects) -> dict:
        eta = self.eta0
        ev = self.raw(effects, eta)
        for _ in range(PROFILE_STEPS):
            eta_n = eta - self.J_n.lstsq(ev["r"])
            ev_n = self.raw(effects, eta_n)
            if ev_n["chi2"] > ev["chi2"]:
                self.raw(effects, eta)
                break
            eta, ev = eta_n, ev_n
        return ev


def _damped_step(J: TrackJacobian, f, lam, prepared=None):
    """diagnose._numeric.least_squares's damped step on the per-track blocks."""
    if lam is None:
        w = J.column_norms2()
        return np.where(w == 0, 1.0, w)
    return J.lstsq(-f, damping=lam * prepared)


def _signature(
    prob: Problem, name: str, base
) -> tuple[list[str], np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(parameter names, Jacobian columns of the raw whitened residuals at the effect's default
    magnitude with the nuisance at the base fit, the nuisance's Jacobian at that same point,
    realistic magnitude of each parameter, its reach: the largest |value - null| its range
    allows). Both at one point: the trajectory's Jacobian
    changes with the effect (a clock offset moves the lamps, 1/distance is curved), and a
    signature compared with another point's would look unabsorbed. A discrete fault
    (fit_choices) gets one column: its residual change, magnitude 1."""
    cls = load_library()[name]
    proto = cls()
    names = list(proto.fitted_names())
    null = proto.null()
    default = {p.name: p.default for p in cls.params}
    span = {p.name: p.hi - p.lo for p in cls.params}
    vals = {**null, **default}
    f = lambda x: prob.raw(list(base) + [effect_at(proto, names, x, vals, prob)], prob.eta0)["r"]  # noqa: E731
    x0 = np.array([vals[n] for n in names], dtype=float)

    def nuisance_jacobian(x):
        present = list(base) + [effect_at(proto, names, x, vals, prob)]
        return prob.nuisance_jacobian(present, prob.eta0, prob.nu.scale() * 1e-3)

    if proto.fit_choices:
        r0 = prob.raw(list(base) + [make_effect(name, null)], prob.eta0)["r"]
        return (
            [", ".join(names)],
            (f(x0) - r0)[:, None],
            nuisance_jacobian(x0),
            np.ones(1),
            np.ones(1),
        )
    # The realistic magnitude, halved until the model's prediction stays finite (a target
    # braking at the default 3.4 m/s^2 for 14 s would be behind the camera).
    x_null = np.array([null[n] for n in names], dtype=float)
    for _ in range(MAX_HALVINGS):
        if np.isfinite(f(x0)).all():
            break
        x0 = x_null + (x0 - x_null) / 2
    mag = np.array([abs(x0[i] - null[n]) or 0.1 * span[n] for i, n in enumerate(names)])
    step = STEP_SHARE * mag
    lo, hi = cls.param_column("lo", names), cls.param_column("hi", names)
    x0 = np.clip(x0, lo + step, hi - step)
    reach = np.maximum(np.abs(hi - x_null), np.abs(lo - x_null))
    return names, jacobian(f, x0, f(x0), step), nuisance_jacobian(x0), mag, reach


def observability(prob: Problem, names, base=()) -> list[dict]:
    """One row per effect parameter: how strongly it moves the residuals (chi per realistic
    magnitude), the share the trajectory leaves unabsorbed, the marginal 1-sigma without a
    reference and the 1-sigma a reference would give (both in the parameter's unit, from the
    Fisher information), and the verdict (observable, NOT_OBSERVABLE or WEAK: the constants
    above)."""
    rows = []
    for name in names:
        pnames, J, J_n, mag, reach = _signature(prob, name, base)
        J_n = J_n.finite()
        # (a residual the effect's default drives out of the model's domain, e.g. a blob
        # narrower than a pixel, carries no information here)
        J = np.nan_to_num(J, nan=0.0, posinf=0.0, neginf=0.0)
        Jr = J - J_n.matvec(J_n.lstsq(J))  # (1 - P_n) J, P_n = J_n pinv(J_n)
        F_free, F_ref = Jr.T @ Jr, J.T @ J
        s_free = np.sqrt(np.maximum(np.diag(np.linalg.pinv(F_free, rcond=1e-12)), 0))
        s_ref_all = np.sqrt(np.maximum(np.diag(np.linalg.pinv(F_ref, rcond=1e-12)), 0))
        unit = {p.name: p.unit for p in load_library()[name].params}
        for i, pn in enumerate(pnames):
            norm = float(np.linalg.norm(J[:, i]))
            share = float(np.linalg.norm(Jr[:, i]) / norm) if norm > 0 else 0.0
            sf = float(s_free[i]) if F_free[i, i] > 0 else float("inf")
            s_ref = float(s_ref_all[i]) if F_ref[i, i] > 0 else float("inf")
            if share >= MIN_UNABSORBED and sf <= MAX_SIGMA_SHARE * mag[i]:
                verdict = "observable"
            elif share < MIN_UNABSORBED or (
                DETECT_SIGMAS * sf > reach[i] and sf > REFERENCE_GAIN * s_ref
            ):
                verdict = NOT_OBSERVABLE  # the trajectory hides what a reference shows
            else:
                verdict = WEAK  # seen above DETECT_SIGMAS sigma, or as weak with a reference
            rows.append(
                {
                    "effect": name,
                    "parameter": pn,
                    "unit": unit.get(pn, ""),
                    "magnitude": float(mag[i]),
                    "chi_per_magnitude": norm * float(mag[i]),
                    "unabsorbed_share": share,
                    "sigma_without_reference": sf,
                    "sigma_with_reference": s_ref,
                    "detectable_above": DETECT_SIGMAS * sf,
                    "verdict": verdict,
                    "observable": verdict == "observable",
                }
            )
    return rows


def unobservable_effects(rows) -> list[str]:
    """Effects with a parameter the trajectory hides (NOT_OBSERVABLE), in the table's order:
    fitting them would attribute to them what is the target's unknown motion. Effects only
    too weak here are still ranked (the significance tests speak for them, as with a reference)."""
    return list(dict.fromkeys(r["effect"] for r in rows if r["verdict"] == NOT_OBSERVABLE))


def observability_text(rows) -> str:
    lines = [
        f"{'effect':20s} {'parameter':16s} {'unabsorbed':>10s} {'sigma (no ref)':>14s} "
        f"{'sigma (ref)':>11s} {'seen above':>10s}  {'magnitude':>9s}  verdict"
    ]
    for r in rows:
        lines.append(
            f"{r['effect']:20s} {r['parameter']:16s} {r['unabsorbed_share']:10.1%} "
            f"{r['sigma_without_reference']:14.3g} {r['sigma_with_reference']:11.3g} {r['detectable_above']:10.3g}  "
            f"{r['magnitude']:9.3g}  {r['verdict']}"
        )
    lines.append(
        "(unabsorbed: share of the parameter's effect on the residuals the target's fitted "
        "trajectory cannot reproduce; sigma (no ref): with the trajectory fitted too, "
        "(ref): with it known; seen above: 3 sigma (no ref); in the parameter's unit; magnitude: "
        "its realistic size)"
    )
    return "\n".join(lines)
