"""Estimators over a track of frames: the paper's compensation with a target-speed filter, and a
continuous-time constant-velocity estimator that uses every row of every lamp blob.

Frames and units as in estimate.solver (world axes, metres, seconds). Both vehicles drive along
+x_W without yaw (scenes.coordinates), so the relative velocity is v_rel = (v_target - v_ego) e_x.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from . import crb
from .row_response import RowBatch, row_time_shift
from .solver import collinearity_rows, solve_position
from .velocity import local_velocity

E_X = np.array([1.0, 0.0, 0.0])
# continuous_track's unknowns theta = (P0 (3), Vx). A frame's lamp pair fixes the lamps'
# position at one instant (3 numbers); its rows span one readout, too short a baseline for a
# speed (a track left with one usable frame came out at 3600 km), so Vx needs a second instant:
# frames at ceil(4 / 3) = 2 distinct times at least.
CT_N_PARAMS = 4
CT_MIN_INSTANTS = math.ceil(CT_N_PARAMS / 3)


@dataclass
class FrameObs:
    """What one usable frame contributes: calibration, logs and its two detected lamps."""

    frame_id: str
    t_frame_s: float  # frame timestamp, s (the reference time of its estimates)
    K: np.ndarray  # (3, 3) px, from the frame header
    R_world_cam: np.ndarray  # (3, 3) from the IMU log
    lamp_offset_m: np.ndarray  # (3,) right minus left lamp, world, m
    v_ego_mps: float  # speedometer at t_frame_s, m/s along +x_W
    uv: np.ndarray  # (2, 2) blob centroids [left, right], px
    t_capture_s: np.ndarray  # (2,) absolute instants the blobs were seen, s
    var_u: np.ndarray  # (2,) centroid variance factors, px^2 (estimate.detect)
    var_v: np.ndarray  # (2,)
    # Per lamp [left, right]: (row_times_s (n,), row_u (n,), row_v (n,), row_var_u (n,))
    rows: list = field(default_factory=list)
    line_dt_s: float = 0.0  # signed time between consecutive image rows' starts, s
    spread_v: np.ndarray = field(default_factory=lambda: np.zeros(2))  # blobs' var of v, px^2
    # Per lamp [left, right]: its lamp fit's LampFit.row_response (estimate.row_response), or
    # None for a centroid from moments (looming_v_shift, spread_v).
    v_response: list = field(default_factory=lambda: [None, None])
    # Per lamp [left, right]: the declared codec's centroid variance, px^2 per axis (estimate.codec;
    # zeros: not compressed). Not in the weights: the bound adds it (estimate.evaluate).
    codec_var_px2: np.ndarray = field(default_factory=lambda: np.zeros(2))
    # (4, 4) px^2 over (u_l, v_l, u_r, v_r): the codec's shifts of the pair measured on the frame
    # itself (estimate.codec.pair_shift_cov), or None (the calibration's variances above).
    codec_cov_px2: np.ndarray | None = None


def group_tracks(
    frame_ids, t_frame_s, track=None, frame_index=None, frame_period_s: float | None = None
) -> list[list[int]]:
    """Indices of frames per track, each sorted by time.

    With a ``track`` column (logs) frames are grouped by it (order by frame_index if given, else
    time). Without one, consecutive frames form a track until a time gap above 1.5 frame periods
    (the period = median spacing of the timestamps, or frame_period_s).
    """
    t = np.asarray(t_frame_s, dtype=np.float64)
    n = len(t)
    if n == 0:
        return []
    if track is not None:
        out = []
        tr = np.asarray(track)
        key = np.asarray(frame_index if frame_index is not None else t)
        for value in sorted(set(tr.tolist())):
            idx = np.nonzero(tr == value)[0]
            out.append([int(i) for i in idx[np.lexsort((t[idx], key[idx]))]])
        return out
    order = np.argsort(t, kind="stable")
    dt = np.diff(t[order])
    period = frame_period_s or (float(np.median(dt)) if dt.size else 1.0)
    out, cur = [], [int(order[0])]
    for k in range(1, n):
        if dt[k - 1] > 1.5 * period:
            out.append(cur)
            cur = []
        cur.append(int(order[k]))
    out.append(cur)
    return out


def ego_displacement(t_frame_s: np.ndarray, v_ego_mps: np.ndarray) -> np.ndarray:
    """Ego position along x at each frame from the speedometer (trapezoid rule), m, first = 0."""
    t = np.asarray(t_frame_s, dtype=np.float64)
    v = np.asarray(v_ego_mps, dtype=np.float64)
    out = np.zeros_like(t)
    if t.size > 1:
        out[1:] = np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t))
    return out


def paper_track(
    obs: list[FrameObs], window: int = 7, n_iter: int = 3, row_times: bool = True
) -> list[dict]:
    """The paper's method over one track (frames sorted by time).

    1. uncompensated per-frame solve: the lamps where they were when seen (mean capture time);
    2. target position in the world = ego displacement (speedometer) + relative position; its
       local least-squares slope (local_velocity) is the target speed. Iteration 0 uses the
       uncompensated positions at their capture times (they *are* positions at those instants);
       later iterations use the compensated positions at the frame timestamps;
    3. compensated per-frame solve with v_rel = v_target - v_ego at each lamp's capture time.
    A one-frame track has no measurable target speed: it is assumed 0 (stationary target) and
    the row says so in ``v_target_source``.

    The solver takes each lamp's image point as the lamp's centre when the point's row was
    read. A detected centre is not quite that on a rolling shutter: each row shows the lamp at
    its own instant, so a lamp that moves and grows while read is imaged stretched, skewed and
    with its rows at sub-pixel phases of their own, and the centroid or fit lands up to a few
    hundredths of a pixel off (most in v: the looming shift). With ``row_times`` the centres
    are moved there once, after the first compensated solve, from that solve's positions and
    relative speed (row_shifts: the same correction as continuous_track's); the paper's
    equations are unchanged, they get the point they assume. ``row_times=False`` solves with
    the detected centres as they are (the paper as published; its z bias is the looming).
    Returns per frame: unc (3,), comp (3,), v_target_mps, v_rel_mps, v_target_source.
    """
    n = len(obs)
    t_f = np.array([o.t_frame_s for o in obs])
    v_ego = np.array([o.v_ego_mps for o in obs])
    ego_x = ego_displacement(t_f, v_ego)
    unc = np.array([solve_position(o.uv, o.R_world_cam, o.K, o.lamp_offset_m).mid for o in obs])
    t_cap = np.array([o.t_capture_s.mean() for o in obs])
    if n < 2:
        v_t = np.zeros(n)
        source = "assumed 0 (one-frame track)"
    else:
        source = f"local LSQ fit, window {min(window, n)} frames, {n_iter} iterations"
        ego_at_cap = ego_x + v_ego * (t_cap - t_f)
        v_t = local_velocity(t_cap, ego_at_cap + unc[:, 0], window)
    comp = unc
    uv = uv0 = np.array([o.uv for o in obs])  # (n, 2 lamps, 2) px
    n_solves = n_iter if n >= 2 else 1
    for it in range(max(n_solves, 2) if row_times else n_solves):
        v_rel = v_t - v_ego
        comp = np.array(
            [
                solve_position(
                    uv[k],
                    o.R_world_cam,
                    o.K,
                    o.lamp_offset_m,
                    o.t_capture_s,
                    o.t_frame_s,
                    v_rel[k] * E_X,
                ).mid
                for k, o in enumerate(obs)
            ]
        )
        if n >= 2:
            v_t = local_velocity(t_f, ego_x + comp[:, 0], window)
        if row_times and it == 0:
            # Each lamp where it was when seen (its rates change with its range: 8 % over the
            # 0.75 m a 15 m/s approach covers in half a 0.1 s readout at 9 m).
            lamps = [
                (
                    o,
                    i,
                    comp[k]
                    + (i - 0.5) * o.lamp_offset_m
                    + v_rel[k] * (o.t_capture_s[i] - o.t_frame_s) * E_X,
                    v_rel[k],
                )
                for k, o in enumerate(obs)
                for i in range(2)
            ]
            rates = np.array(
                [
                    rolling_rates(P, v * E_X, o.R_world_cam, o.K[1, 1], o.line_dt_s)
                    for o, _, P, v in lamps
                ]
            )
            uv = uv0 - row_shifts(
                [o.v_response[i] for o, i, _, _ in lamps],
                [o.spread_v[i] for o, i, _, _ in lamps],
                rates,
            ).reshape(n, 2, 2)
    v_rel = v_t - v_ego
    return [
        {
            "unc": unc[k],
            "comp": comp[k],
            "v_target_mps": float(v_t[k]),
            "v_rel_mps": float(v_rel[k]),
            "v_target_source": source,
        }
        for k in range(n)
    ]


def rolling_rates(P_m, V_mps, R_world_cam, fy_px, line_dt_s) -> tuple[float, float]:
    """(alpha, gamma): how far a lamp's image moves in v per image row read, px of v per row
    (alpha = dv/dt * dt/drow), and how much it grows per row, 1/row (gamma = -(dZc/dt / Zc) *
    dt/drow). P_m, V_mps: (3,) the lamp's position and velocity relative to the camera, world
    axes, m and m/s; fy_px: focal length, px; line_dt_s: signed time per image row, s
    (negative for bottom_to_top)."""
    Pc = R_world_cam.T @ P_m
    Vc = R_world_cam.T @ V_mps
    gamma = -(Vc[2] / Pc[2]) * line_dt_s
    alpha = fy_px * (Vc[1] * Pc[2] - Pc[1] * Vc[2]) / Pc[2] ** 2 * line_dt_s
    return float(alpha), float(gamma)


def looming_v_shift(alpha, gamma, spread_v_px2) -> float:
    """How far a rolling shutter moves a blob's v-centroid (pixel-centre moments) off the lamp
    centre at the blob's capture time when the lamp's image grows or shrinks during readout,
    px (alpha, gamma: rolling_rates).

    The image of an approaching lamp grows by the factor s = 1 + gamma y over rows y; weighting
    rows by their (radiance-conserving) flux moves the intensity-weighted centroid by delta =
    4 gamma var_y (var_y: the blob's vertical variance, measured, less the 1/12 px^2 of the
    pixel box), and the capture time by delta rows too, over which the lamp itself moves alpha
    delta. Returns (1 - alpha) delta, to subtract from the measured v."""
    delta = 4.0 * gamma * max(spread_v_px2 - 1.0 / 12.0, 0.0)
    return (1.0 - alpha) * delta


def row_shifts(responses: list, spread_v, rates: np.ndarray) -> np.ndarray:
    """How far each detected lamp centre sits off the lamp's centre when the centre's row was
    read, (u, v) px (m, 2), to subtract: for a fitted lamp (its LampFit.row_response) the fit's
    answer to rows that each show the lamp at their own instant (row_response.row_time_shift), for
    a centroid from moments (response None) the looming formula in v (looming_v_shift, from its
    measured spread_v, px^2). rates (m, 2): each lamp's (alpha, gamma), rolling_rates."""
    out = np.zeros((len(responses), 2))
    for k, r in enumerate(responses):
        if r is None:
            out[k, 1] = looming_v_shift(*rates[k], spread_v[k])
    fitted = [k for k, r in enumerate(responses) if r is not None]
    if fitted:
        out[fitted] = row_time_shift(
            RowBatch.of([responses[k] for k in fitted]), rates[fitted, 0], rates[fitted, 1]
        )
    return out


def continuous_track(obs: list[FrameObs], n_irls: int = 4, looming: bool = True) -> dict:
    """Continuous-time constant-velocity estimate over a whole track, from every lamp row.

    Model: the left lamp relative to the camera is P(t) = P0 + Vx (t - t_c) e_x (constant relative
    velocity along the road, no lateral or vertical drift; t_c = mean frame time), the right one
    P(t) + d. Observations: the centroid u of every row of every blob at that row's own
    mid-exposure instant (a row is one instant, so its chord centre is the lamp centre's u
    then), and each blob's centroid v at its capture time, corrected for the rolling-shutter
    looming shift from the current estimate (looming_v_shift for moments; for fitted lamps,
    one u and v observation each, row_response.row_time_shift: the fit's answer to each row showing
    the lamp at its own instant, in u and v). All are linear in
    theta = (P0, Vx) once the collinearity denominators are multiplied out; rows are weighted by
    1 / (Z^2 f) (Z depth, f the detector's variance factor) so that the solution is the
    pixel-space weighted least squares (iterated, since Z and the correction depend on theta).
    No separate target-speed estimate and no speedometer are needed: Vx comes out of the fit.

    Returns theta (4,), t_c, per-frame midpoints at each t_frame (n, 3), the unit-sigma
    information matrix J1 (4, 4) (information for sigma_px = 1), the per-frame gradient G
    (n, 3, 4) of the midpoint in theta, residuals (px), variance factors and n_params; the
    caller scales J1 by the measured sigma (estimate.crb).
    Needs frames at CT_MIN_INSTANTS distinct times (one frame leaves Vx to the readout's rows;
    estimate.evaluate refuses such tracks). Raises numpy.linalg.LinAlgError for a degenerate
    track.
    """
    t_c = float(np.mean([o.t_frame_s for o in obs]))
    # Row (u) observations: fixed, but for fitted lamps' (one each), moved by their shift.
    Hu, ru, fu, ou, du, au = [], [], [], [], [], []
    blobs, first_row = [], [0]
    for o in obs:
        for i in range(2):
            o_i = np.zeros(3) if i == 0 else o.lamp_offset_m
            t_r, u_r, v_r, var_r = o.rows[i]
            first_row.append(first_row[-1] + len(t_r))
            a = collinearity_rows(np.stack([u_r, v_r], axis=1), o.R_world_cam, o.K)[:, 0, :]
            tt = t_r - t_c
            Hu.append(np.concatenate([a, (a[:, 0] * tt)[:, None]], axis=1))
            ru.append(-a @ o_i)
            fu.append(var_r)
            ou.append(np.repeat(o_i[None, :], len(tt), axis=0))
            du.append(tt)
            au.append(np.repeat(o.R_world_cam[:, 2][None, :], len(tt), axis=0))
            blobs.append((o, i, o_i))
    Hu, ru, fu = np.concatenate(Hu), np.concatenate(ru), np.concatenate(fu)
    ou, du, au = np.concatenate(ou), np.concatenate(du), np.concatenate(au)
    ob = np.array([b[2] for b in blobs])
    db = np.array([b[0].t_capture_s[b[1]] - t_c for b in blobs])
    ab = np.array([b[0].R_world_cam[:, 2] for b in blobs])
    fb = np.array([b[0].var_v[b[1]] for b in blobs])
    shift = np.zeros((len(blobs), 2))  # (u, v) px to subtract per blob
    blobs_resp = [o.v_response[i] for (o, i, _) in blobs]
    fitted = np.array([k for k, r in enumerate(blobs_resp) if r is not None], dtype=int)
    spread = [o.spread_v[i] for (o, i, _) in blobs]

    def move_fitted_u_rows():
        for k in fitted:
            o, i, o_i = blobs[k]
            t_r, u_r, v_r, _ = o.rows[i]
            a = collinearity_rows(np.stack([u_r - shift[k, 0], v_r], axis=1), o.R_world_cam, o.K)[
                :, 0, :
            ]
            j = slice(first_row[k], first_row[k + 1])
            Hu[j, :3], Hu[j, 3], ru[j] = a, a[:, 0] * (t_r - t_c), -a @ o_i

    def v_rows():
        rows = []
        for k, (o, i, _) in enumerate(blobs):
            uv = o.uv[i : i + 1].copy()
            uv[0, 1] -= shift[k, 1]
            rows.append(collinearity_rows(uv, o.R_world_cam, o.K)[0, 1, :])
        rows = np.array(rows)
        return np.concatenate([rows, (rows[:, 0] * db)[:, None]], axis=1), -np.einsum(
            "ij,ij->i", rows, ob
        )

    off, dt, axes = np.concatenate([ou, ob]), np.concatenate([du, db]), np.concatenate([au, ab])
    fac = np.concatenate([fu, fb])
    Z = np.ones(len(fac))
    theta = H = rhs = None
    for it in range(n_irls):
        Hv, rv = v_rows()
        H, rhs = np.concatenate([Hu, Hv]), np.concatenate([ru, rv])
        w = 1.0 / (Z**2 * fac)
        sw = np.sqrt(w)
        theta, *_ = np.linalg.lstsq(H * sw[:, None], rhs * sw, rcond=None)
        P = theta[None, :3] + off + np.outer(dt, E_X) * theta[3]
        Z = np.einsum("ij,ij->i", P, axes)
        if looming and it < n_irls - 1:
            Pb = P[len(fu) :]
            rates = np.array(
                [
                    rolling_rates(Pb[k], theta[3] * E_X, o.R_world_cam, o.K[1, 1], o.line_dt_s)
                    for k, (o, _, _) in enumerate(blobs)
                ]
            )
            # The fitted lamps' row-time shift once, from the estimate the centroid's closed
            # form gives (later estimates move alpha and gamma by ~1e-3 of themselves).
            if it == 1:
                shift[:] = row_shifts(blobs_resp, spread, rates)
                move_fitted_u_rows()
            for k in range(len(blobs)):
                if blobs_resp[k] is None or it == 0:
                    shift[k, 1] = looming_v_shift(*rates[k], spread[k])
    resid_px = (H @ theta - rhs) / Z
    J1 = crb.information(H, Z, fac, 1.0)
    d = obs[0].lamp_offset_m
    mids = np.array([theta[:3] + 0.5 * d + E_X * theta[3] * (o.t_frame_s - t_c) for o in obs])
    G = np.array(
        [np.concatenate([np.eye(3), (E_X * (o.t_frame_s - t_c))[:, None]], axis=1) for o in obs]
    )  # (n, 3, 4)
    return {
        "theta": theta,
        "t_c": t_c,
        "mid": mids,
        "J1": J1,
        "G": G,
        "residual_px": resid_px,
        "var_factor": fac,
        "n_params": CT_N_PARAMS,
    }
