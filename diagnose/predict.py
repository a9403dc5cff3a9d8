"""What a model says each frame should show, and what its estimator makes of the measurement.

A model = a list of effects (effects.base) with parameter values. Its model side edits a
FrameModel (what the estimator believes about every frame) before:

* predict: lamp centroids (u, v) px from the truth trajectories (truth.json) seen through the
  believed clock, row timing, camera attitude and lens: each lamp is projected at the
  mid-exposure instant of the row it lands on (fixed point, 4 passes with secant steps), then
  distorted (Brown); lamp sizes (per-axis second moments: disk r^2/4 + pixel 1/12 + PSF + motion
  smear) and flux (radiance x disk area in px x the believed flux gain), both through the rolling
  shutter's deformation of a moving lamp (each row sees it when that row is read: stretched
  along v, skewed, egg-shaped; lamp_image, first order in the motion), the centroid and sizes
  with what the image track's curvature over the rows and the exposure adds (track_moments);
  the pixel spread at the measured photon-transfer levels (sensor noise);
* estimate: the paper's per-frame linear collinearity solve (estimate.solver.solve_left_lamp,
  all frames at once) of the measured, undistorted centroids, rolling-shutter compensated with
  v_rel = v_target (truth, as the target would broadcast it) - v_ego (the logged ego speed through the
  model), reported at the claimed instant; its error against the truth at that instant (m).

Frames and units: scenes.coordinates (world x forward, y left, z up; camera OpenCV; pixels with
the origin at the top-left pixel corner). Times: seconds on the vehicle clock unless "log".
"""

from __future__ import annotations

import numpy as np

from estimate.solver import solve_left_lamp
from scenes.camera import intrinsics_matrix

from .data import Observations
from .frame_model import (
    FrameModel,
    attitudes,
    lamp_offsets,
    no_distortion,
    row_start,
    world_state,
)
from .lamp_image import LampImager, lamp_image, rolling_shape

# The estimator's bisection for a flickering lamp's centre row (estimate): its bracket,
# 3 radii + 2 rows wide, halves this many times to 6e-8 of its width (1e-5 px for a 90 px lamp).
BISECTION_STEPS = 24


def _project(obs, fm, t_lamp):
    """Predicted (u, v) (N, 2, 2) and depth (N, 2) of both lamps, each at its own time (N, 2)."""
    C, L, _, _ = world_state(obs, fm, t_lamp)  # L (N, 2 times, 2 lamps, 3)
    L = np.stack([L[:, 0, 0], L[:, 1, 1]], axis=1)  # lamp j at its own time j
    R = attitudes(fm, t_lamp)
    if R.ndim == 3:
        R = R[:, None]  # (the same for both lamps)
    # Pc_i = sum_j R_ji d_j (R^T d: world to camera), the terms added in einsum's order (the
    # same numbers; einsum took 2.6 times as long on these 3-vectors at 960 frames)
    d = L - C
    Pc = (
        R[..., 0, :] * d[..., 0, None]
        + R[..., 1, :] * d[..., 1, None]
        + R[..., 2, :] * d[..., 2, None]
    )
    x, y = Pc[..., 0] / Pc[..., 2], Pc[..., 1] / Pc[..., 2]
    xd, yd = fm.distort(x, y)
    fx, fy, cx, cy = (obs.K[:, k, None] for k in range(4))
    return np.stack([fx * xd + cx, fy * yd + cy], -1), Pc[..., 2]


def lens_scale(obs: Observations, fm: FrameModel, uv, h: float = 1e-6):
    """The believed lens's local magnification (d x_d / d x, d y_d / d y; (N, 2) each) at the
    lamps' distorted image positions uv (N, 2, 2), by central differences of fm.distort about
    the undistorted point (the cross terms, 2 k1 x y and the tangential ones, are below 1e-3
    for lamps near the horizon and are left out); (None, None) for a pinhole."""
    if fm.distort is no_distortion:
        return None, None
    fx, fy, cx, cy = (obs.K[:, k, None] for k in range(4))
    x, y = fm.undistort((uv[..., 0] - cx) / fx, (uv[..., 1] - cy) / fy)
    ju = (fm.distort(x + h, y)[0] - fm.distort(x - h, y)[0]) / (2 * h)
    jv = (fm.distort(x, y + h)[1] - fm.distort(x, y - h)[1]) / (2 * h)
    return ju, jv


def predict(obs: Observations, fm: FrameModel) -> dict:
    """Predicted centroids uv (N, 2, 2), depth (N, 2), size sqrt(m2) (N, 2, 2), flux (N, 2),
    lamp capture times t_lamp (N, 2, vehicle clock) and the lamps' image motion (lamp_image's
    `motion`)."""
    # The row v each lamp's centre is on when that row is exposed: v = g(v), the centre's row at
    # the row's mid-exposure. Plain iteration contracts by g' = dv/dt * line time (a third per
    # pass for a lamp moving down at a third of the readout's speed); secant steps on g(v) - v
    # converge in a few passes whatever the speed.
    v, prev = obs.uv[..., 1].copy(), None
    for _ in range(4):
        t_lamp = fm.t_claim_s[:, None] + row_start(obs, fm, v) + fm.exposure_s[:, None] / 2
        uv, z = _project(obs, fm, t_lamp)
        g = uv[..., 1]
        step = g - v
        if prev is not None:
            dv_ = v - prev[0]
            with np.errstate(divide="ignore", invalid="ignore"):
                slope = np.where(np.abs(dv_) > 1e-12, (g - prev[1]) / dv_, 0.0)
            step = step / np.maximum(1.0 - np.nan_to_num(slope), 0.1)
        prev, v = (v, g), v + step
    fx = obs.K[:, 0, None]
    r_px = fx * obs.cfg.lamps.diameter_m / 2 / z
    # Image motion of each lamp about its capture instant: the cubic through it and three more
    # instants (-h, +h, +2h; h = TRACK_STEP_S) gives the centre's (u, v) and the radius's rates
    # (px/s), second and third derivatives (px/s^2, px/s^3: the 1/Z perspective accelerates a
    # lamp the camera closes on); and the line time dt/dv (s per row, signed).
    h = TRACK_STEP_S

    def rad(zz):
        return fx * obs.cfg.lamps.diameter_m / 2 / zz

    # (one projection per instant: effects' hooks, e.g. fm.distort, take (N, 2) arrays)
    f0, fm1, fp1, fp2 = (
        np.concatenate([a, rad(zz)[..., None]], -1)
        for a, zz in [(uv, z)] + [_project(obs, fm, t_lamp + d * h) for d in (-1, 1, 2)]
    )
    d1 = (6 * fp1 - 2 * fm1 - 3 * f0 - fp2) / (6 * h)  # (N, 2, 3): u, v, r
    d2 = (fm1 - 2 * f0 + fp1) / h**2
    d3 = (fp2 - 3 * fp1 + 3 * f0 - fm1) / h**3
    rate, r_rate = d1[..., :2], d1[..., 2]
    lt = row_start(obs, fm, uv[..., 1] + 1.0) - row_start(obs, fm, uv[..., 1])
    motion = (rate[..., 0], rate[..., 1], r_rate, lt)
    g = fm.flux_gain(uv[..., 0], uv[..., 1])
    shape_gain, dv, dt, m2u, m2v = lamp_image(obs, fm, uv[..., 1], r_px, motion, moments=True)
    # A lens magnifies the lamp's image locally (its Jacobian at the lamp): the lamp's own
    # extent scales per axis (not the pixel's 1/12), its area, hence its flux, by both.
    ju, jv = lens_scale(obs, fm, uv)
    if ju is not None:
        pix_v = 0.0 if fm.lit_window is not None else 1.0 / 12
        m2u = ju**2 * (m2u - 1.0 / 12) + 1.0 / 12
        m2v = jv**2 * (m2v - pix_v) + pix_v
        shape_gain = shape_gain * ju * jv
    # The PSF blurs the instantaneous image; the rolling shutter then stretches and skews it like
    # the disk: u' = u + k s v, v' = s v (see rolling_shape).
    s, k, _ = rolling_shape(*motion)
    S = fm.psf_var_px2
    m2 = np.stack([m2u + S + (k * s) ** 2 * S, m2v + s * s * S], -1)
    flux = obs.radiance * np.pi * r_px**2 * g * shape_gain
    # Rows read later (growing lamp) or lit rows (flicker) move the centroid off the lamp's
    # centre row by dv; the lamp is seen at those rows' instants, dv * lt (+ dt) later.
    uv_t, _ = _project(obs, fm, t_lamp + dv * lt + dt)
    uv = np.stack([uv_t[..., 0], uv[..., 1] + dv], -1)

    # What that first-order, instantaneous picture leaves out (track_moments): the exposure
    # (its smear, and the later instant a lamp growing while exposed is seen at) and the
    # track's curvature over the rows and the exposure the lamp is seen in. The first-order
    # picture by the same quadrature (so its error cancels in the difference), on one instant
    # (no exposure: its instants coincide) and without the higher derivatives (all zero).
    first = np.moveaxis(d1, -1, 0)  # (3, N, 2)
    higher = np.moveaxis(np.stack([d2, d3], -1), -2, 0)  # (3, N, 2, 2)
    # (a trial model that puts a lamp behind the camera or moves it absurdly fast gives inf or
    # NaN here, which the fits reject: no warning for it)
    with np.errstate(over="ignore", invalid="ignore"):
        full = _track_moments_in_blocks(r_px, first, higher, lt, fm.exposure_s[:, None] + 0 * r_px)
        first_order = _track_moments_in_blocks(r_px, first, None, lt, None)
        extra = full - first_order
        uv = uv + extra[..., :2]
        m2 = m2 + extra[..., 2:]
        size = np.sqrt(m2)
    ptc = pixel_spread(obs, fm)
    return {
        "uv": uv,
        "depth": z,
        "size": size,
        "flux": flux,
        "t_lamp": t_lamp,
        "pixel_sd": ptc,
        "motion": motion,
    }


# Step of the finite differences for a lamp's image motion, s: the cubic's errors (h^3 f^(4)
# in the rates) are negligible over it; roundoff in the third difference of ~1000 px positions
# is ~1e-13 * 1000 / h^3 = 1 px/s^3.
TRACK_STEP_S = 5e-4
# Gauss-Legendre nodes (on [-1/2, 1/2] of the exposure, equal weights) for the exposure's
# instants: the centroid's first moments are smooth in the instant, 2 nodes integrate a cubic.
_EXPOSURE_NODES = np.array([-0.5, 0.5]) / np.sqrt(3.0)


# track_moments runs on this many frames at a time: its sub-line arrays (24 numbers per lamp and
# term) then stay in the processor's cache; over all frames at once its time per frame grew with
# the frames (2.6x the time for 2x the frames at 960, measured 2026-12-25; issue 28).
TRACK_MOMENTS_FRAMES = 256


def _track_moments_in_blocks(r_px, first, higher, line_time, exposure_s):
    """track_moments of predict's arrays ((N, 2) each; first (3, N, 2), higher (3, N, 2, k) or
    None, exposure_s (N, 2) or None: no exposure), TRACK_MOMENTS_FRAMES frames at a time: the
    same numbers, (N, 2, 4)."""
    n = r_px.shape[-2]
    parts = []
    for i in range(0, n, TRACK_MOMENTS_FRAMES):
        f = slice(i, i + TRACK_MOMENTS_FRAMES)
        parts.append(
            track_moments(
                r_px[f],
                first[:, f],
                None if higher is None else higher[:, f],
                line_time[f],
                None if exposure_s is None else exposure_s[f],
            )
        )
    return np.concatenate(parts, axis=-3)


def track_moments(r_px, first, higher, line_time, exposure_s, n_sub: int = 12, n_newton: int = 3):
    """Centroid offset (du, dv) px of a lamp's rolling-shutter image from the lamp's centre at
    the mid-exposure instant of its centre row, and the image's second moments about that
    centroid (m2u, m2v) px^2 (continuous: without a pixel's 1/12), stacked (..., 4), by
    quadrature of the exact image along the image track's Taylor series (to the third
    derivative as predict passes it; no flicker, a sharp disk, continuous rows).

    The sub-line at offset y (px, rows from the centre row) is exposed from y * line_time -
    exposure/2 to y * line_time + exposure/2 (s, about that instant): at its instants dt the
    disk's centre (a, b) (px, u and v, from the centre) and radius r + rho (px) follow their
    Taylor series in dt (first: the rates, higher: the 2nd, 3rd, ... derivatives), and the
    sub-line holds a chord of half-width sqrt((r + rho)^2 - (y - b)^2) centred at u = a. Per
    exposure instant (Gauss-Legendre), the top and bottom edges solve y - b(dt) = -+(r +
    rho(dt)) (Newton from +-r); sub-lines at y = centre + half-span * sin(theta) make the chord's
    square-root ends smooth in theta, so a dozen midpoints suffice.
    The first-order model (LampImager with `motion`) is this with higher = None and no
    exposure: the difference is the exposure smear, the later instant a lamp that grows during
    its exposure is seen at (2 r'/r * exposure^2 / 12 s, ~1 us at 5 m closing at 30 m/s) and the
    perspective's acceleration (u'' = -2 u' (dZ/dt) / Z: 12 /s x u' at 5 m, 30 m/s) over the
    1-3 ms of rows a 25-70 px lamp of the paper camera spans (0.1 s readout): up to 0.045 px
    (u) and 0.024 px (v) at 6700 px/s (tests/test_diagnose_predict.py, docs/diagnose.md); the
    third derivative matters for the tallest, closest lamps (0.01 px at 3.9 m, 90 px).
    r_px (...); first: (du/dt, dv/dt, dr/dt) px/s, each (...); higher: the same three, each
    (..., k) with the 2nd to (k+1)-th derivatives (px/s^2, px/s^3, ...), or None (a straight
    track); line_time s per row (signed); exposure_s s, or None (an instant: one node); all
    broadcast to r_px.
    """
    r = np.asarray(r_px, dtype=float)
    ex = (Ellipsis, None, None)
    a1, b1, g1 = (np.asarray(x, dtype=float)[ex] for x in first)
    if higher is None:  # (no terms: what zero derivatives add, without their arithmetic)
        a2 = b2 = g2 = ()
    else:
        a2, b2, g2 = (np.moveaxis(np.asarray(x, dtype=float), -1, 0)[ex] for x in higher)
    lt = np.asarray(line_time, dtype=float)[..., None, None]
    rr = r[..., None, None]
    if exposure_s is None:  # (no exposure: one instant, where the nodes would all coincide)
        tau = np.zeros(r.shape + (1, 1))
    else:
        tau = (
            np.asarray(exposure_s, dtype=float)[..., None, None] * _EXPOSURE_NODES[:, None]
        )  # (..., 2, 1)

    def path(c1, cn, dt):
        # Taylor series: c1 dt + c2 dt^2 / 2 + c3 dt^3 / 6 (cn: c2, c3, ... on the first axis)
        out, term = c1 * dt, dt
        for k, c in enumerate(cn, start=2):
            term = term * dt / k
            out = out + c * term
        return out

    def slope(c1, cn, dt):
        out, term = c1 + 0.0 * dt, 1.0 + 0.0 * dt
        for k, c in enumerate(cn, start=1):
            term = term * dt / k
            out = out + c * term
        return out

    sign = np.array([-1.0, 1.0])  # the top (y < 0) and bottom edges, last axis
    y = sign * rr + 0.0 * tau
    for _ in range(n_newton):
        dt = y * lt + tau
        f = y - path(b1, b2, dt) - sign * (rr + path(g1, g2, dt))
        # (a lamp as fast as the readout: the same bound as rolling_shape's 1/s >= 0.1)
        df = np.maximum(1.0 - lt * (slope(b1, b2, dt) + sign * slope(g1, g2, dt)), 0.1)
        y = y - f / df
    centre, span = (y[..., :1] + y[..., 1:]) / 2, (y[..., 1:] - y[..., :1]) / 2
    theta = (np.arange(n_sub) + 0.5) * np.pi / n_sub - np.pi / 2
    y = centre + span * np.sin(theta)  # (..., 2 instants, n_sub)
    dt = y * lt + tau
    half = np.sqrt(np.maximum((rr + path(g1, g2, dt)) ** 2 - (y - path(b1, b2, dt)) ** 2, 0.0))
    w = half * span * np.cos(theta)  # chord area per d theta
    tot = np.maximum(w.sum(axis=(-2, -1)), 1e-300)

    def mean(x):
        return (w * x).sum(axis=(-2, -1)) / tot

    a = path(a1, a2, dt)
    du, dv = mean(a), mean(y)
    # A chord of half-width h has u variance h^2 / 3 about its centre a.
    m2u = mean(half**2 / 3 + (a - du[..., None, None]) ** 2)
    m2v = mean((y - dv[..., None, None]) ** 2)
    return np.stack([du, dv, m2u, m2v], -1)


def pixel_spread(obs: Observations, fm: FrameModel, n_iter: int = 4) -> np.ndarray:
    """Predicted sd of one pixel (radiance) at each photon-transfer point (N, 3). The true level
    is the one whose expected stored mean is the measured mean: near black, clipping at 0 lifts
    the mean of the stored values (a read-noise-only background reads above 0)."""
    if fm.pixel_stats is None:
        return np.zeros_like(obs.ptc_level)
    measured = np.nan_to_num(obs.ptc_level)
    exp = fm.exposure_s[:, None]
    level = measured.copy()
    for _ in range(n_iter):
        level = np.clip(level + measured - fm.pixel_stats(level, exp)[0], 0, None)
    return fm.pixel_stats(level, exp)[1]


def estimate(obs: Observations, fm: FrameModel, uv=None, motion=None) -> dict:
    """The model's estimator on measured (or given) centroids: midpoint (N, 3) at the claimed
    instant, the truth there (N, 3), and its error (N, 3), metres. motion: the lamps' image
    motion as predict believes it (its "motion"), for the flicker correction on a lamp the
    rolling shutter stretched; None: still lamps."""
    uv = obs.uv if uv is None else uv
    fx, fy, cx, cy = (obs.K[:, k, None] for k in range(4))
    # The intensity-weighted row is when the lamp was seen, flicker or not ...
    t_cap = row_start(obs, fm, uv[..., 1]) + fm.exposure_s[:, None] / 2  # rel. to the frame
    if fm.lit_window is not None:
        # ... but under PWM it is not the lamp's centre: undo the shift toward the lit rows.
        # Radius from the measured separation (lamp diameter / separation of it), not the truth.
        # (the separation the model believes, per frame where tracks follow other targets)
        d_lr = np.diff(lamp_offsets(obs, fm), axis=-2)[..., 0, :]
        sep = np.reshape(np.linalg.norm(d_lr, axis=-1), (-1, 1))
        r_meas = np.abs(uv[:, 1, 0] - uv[:, 0, 0])[:, None] * obs.cfg.lamps.diameter_m / 2 / sep
        r_meas = np.broadcast_to(r_meas, uv.shape[:2])
        # Solve v0 + dv(v0) = measured v for the lamp's centre row v0. The lit rows stay where
        # the readout put them as the lamp moves (d dv / d v0 down to -1): a fixed-point
        # iteration stalls, but v0 + dv(v0) rises monotonically, so bisection converges.
        lo = uv[..., 1] - 1.5 * r_meas - 1.0
        hi = uv[..., 1] + 1.5 * r_meas + 1.0
        imager = LampImager(obs, fm, r_meas, motion, v_lo=lo, v_hi=hi)
        for _ in range(BISECTION_STEPS):
            v0 = (lo + hi) / 2
            above = v0 + imager.dv_at(v0) > uv[..., 1]
            hi, lo = np.where(above, v0, hi), np.where(above, lo, v0)
        v0 = (lo + hi) / 2
        _, dv, dt = imager.at(v0)
        # v0 is the centre when the centre row was read; the estimate's instant is the lit
        # rows', dv * lt + dt later, by which time a lamp moving along v had moved on.
        if motion is not None:
            v0 = v0 + motion[1] * (dv * motion[3] + dt)
        t_cap = t_cap + dt  # the lit part of the exposure, not its middle
        uv = uv.copy()
        uv[..., 1] = v0
    xu, yu = fm.undistort((uv[..., 0] - cx) / fx, (uv[..., 1] - cy) / fy)
    uvu = np.stack([fx * xu + cx, fy * yu + cy], -1)
    C, L, vt, ve = world_state(obs, fm, fm.t_claim_s)
    v_rel = vt - fm.v_ego_mps
    # (the lamps' offsets the model believes: a fitted lamp geometry's, else the declared)
    lamps = lamp_offsets(obs, fm)  # (2, 3) or per frame (N, 2, 3)
    d_lr = lamps[..., 1, :] - lamps[..., 0, :]
    shift = np.zeros((obs.n, 2, 3))
    shift[..., 0] = v_rel[:, None] * t_cap
    shift[:, 1] += d_lr
    if fm.pitch_offsets_deg:
        R = attitudes(fm, fm.t_claim_s[:, None] + t_cap).mean(axis=1)
    else:
        R = attitudes(fm)
    K = intrinsics_matrix(*(obs.K[:, k] for k in range(4)))
    P1 = solve_left_lamp(uvu, R, K, shift)[0]
    mid = P1 + d_lr / 2
    truth = L.mean(axis=1) - C
    return {"mid": mid, "truth": truth, "err": mid - truth, "v_rel": v_rel}
