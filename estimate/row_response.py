"""How a fitted lamp's centre answers its rows showing the lamp at their own instants (a lamp
moving and growing while the rolling shutter reads it): row_time_shift, for the continuous-time
estimator (estimate.track.row_shifts)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .lamp_model import model_and_jacobian

# Each image row shows the lamp at the instant it was read. A lamp at constant velocity
# relative to the camera, its image moving in v at alpha px of v per row (alpha = dv/dt x
# line time) and growing by gamma per row (gamma = -(dZ/dt / Z) x line time, Z its depth;
# camera frame), shows in row i (centre vbar_i, d_i = vbar_i - y0, y0 the row read while the
# lamp's centre is on it) at the instant s rows after the row's mid-exposure its
# instantaneous image: centre (u_y0 + skew D, y0 + alpha D), semi-axes scaled by 1 / (1 -
# gamma (d_i + s)), D = (d_i + s) / (1 - gamma (d_i + s)) (u = f X / Z, v = f Y / Z with X, Y,
# Z linear in time are (U + beta d) / (1 - gamma d) over rows: alpha = beta_v + gamma V, skew
# = beta_u + gamma U), averaged over the exposure (s within +-exposure / line time / 2). The
# model's rows instead all show one ellipse, each in u at its own instant to first order (the
# skew's staircase) and smeared along u only. Rows of zero height and a short exposure would
# build an exact ellipse, stretched by 1 / (1 - alpha) in v, which the free aspect absorbs,
# and moved by gamma a_v^2 (the looming shift of estimate.track); rows one pixel high and an
# exposure of 1.6 rows (the tests' frames) differ from it by up to 0.003 px in v and 0.001 px
# in u on 2-3 px lamps at 0.03 px/row (the rows' shifts reach 0.1 px at the top and bottom,
# where the rows cut the lamp at a sub-pixel phase of their own), and the fit's centre
# answers. row_time_shift gives that answer: the fit's linear response (one Gauss-Newton step
# from its optimum, where the residual is orthogonal to its Jacobian) to the exact change of
# the pixels, the fitted ellipse made the instantaneous one (its v semi-axis times 1 - alpha
# where the aspect is free, as the fitted one is stretched), moved and scaled per row and
# instant as above.
ROW_MARGIN_PX = 1.5  # beyond a lamp's semi-axes, where its rows can change pixels
ROW_EXPOSURE_NODES = 3  # Gauss-Legendre instants over a row's exposure (1e-5 px)


def _rows_at_their_instants(p, aspect_free, v_edges, y0, alpha, gamma, s) -> list:
    """(shift_u, shift_v, scale_u, scale_v), each (n, h), of _rolling_rows for fitted lamps p
    (n, N_PARAMS) whose rows show them at their own instants (see above), s rows after each
    row's mid-exposure, about the rows y0 (n,) px; alpha, gamma, s: (n,); aspect_free: (n,)
    bool."""
    dv = 0.5 * (v_edges[:, 1:] + v_edges[:, :-1]) - p[:, 1:2]  # (n, h)
    d = dv + (p[:, 1] - y0)[:, None]
    dd = d + s[:, None]
    grow = 1.0 / (1.0 - gamma[:, None] * dd)
    unstretch = np.where(aspect_free, 1.0 - alpha, 1.0)[:, None]
    return [
        p[:, 6:7] * (dd * grow - d),
        (y0 - p[:, 1])[:, None] + alpha[:, None] * dd * grow,
        grow,
        grow * unstretch,
    ]


@dataclass(frozen=True)
class RowResponse:
    """What a fit's answer to its rows showing the lamp at their own instants needs: the
    fitted parameters p (N_PARAMS,) and window (origin (2,) px, shape) in the fit's own
    coordinates, its model m0 (h, w), the influence of each pixel on u0 and v0 (2, h, w;
    Gauss-Newton: rows u0, v0 of the inverse information times G^T W), aspect_free, and the
    exposure in line times (exposure_rows)."""

    p: np.ndarray
    origin: np.ndarray
    m0: np.ndarray
    influence: np.ndarray
    aspect_free: bool
    exposure_rows: float = 0.0


@dataclass(frozen=True)
class RowBatch:
    """RowResponses stacked for row_time_shift (windows padded to the largest: a padded pixel
    has no influence), made once per track."""

    p: np.ndarray  # (n, N_PARAMS)
    u_edges: np.ndarray  # (n, w + 1) px
    v_edges: np.ndarray  # (n, h + 1) px
    aspect_free: np.ndarray  # (n,) bool
    exposure_rows: np.ndarray  # (n,)
    m0: np.ndarray  # (n, h, w)
    influence: np.ndarray  # (n, 2, h, w)

    @classmethod
    def of(cls, resp: list[RowResponse]) -> "RowBatch":
        h = max(r.m0.shape[0] for r in resp)
        w = max(r.m0.shape[1] for r in resp)
        m0 = np.zeros((len(resp), h, w))
        influence = np.zeros((len(resp), 2, h, w))
        for k, r in enumerate(resp):
            hh, ww = r.m0.shape
            m0[k, :hh, :ww], influence[k, :, :hh, :ww] = r.m0, r.influence
        org = np.array([r.origin for r in resp])
        return cls(
            np.array([r.p for r in resp]),
            org[:, 0:1] + np.arange(w + 1)[None, :],
            org[:, 1:2] + np.arange(h + 1)[None, :],
            np.array([r.aspect_free for r in resp]),
            np.array([r.exposure_rows for r in resp]),
            m0,
            influence,
        )


def row_time_shift(batch: RowBatch, alpha, gamma, n_newton: int = 2) -> np.ndarray:
    """How far each fitted lamp's centre (u0, v0) sits off the lamp's centre at the instant row
    v0 was read (mid-exposure), px (n, 2), for images moving at alpha px of v per row and
    growing by gamma per row ((n,) each; see above and estimate.track.rolling_rates); batch:
    RowBatch.of(the fits' LampFit.row_response).

    The fixed row y0 is where rows shown at their instants about it make the fit answer its own
    v0: F(y0) = the fit's response to them = 0, by Newton's method (dF/dy0 = 1: moving y0 moves
    every row's centre by 1 - alpha, the image they make, stretched by 1 / (1 - alpha), by 1),
    from rows of zero height's y0 = v0 - gamma a_v^2. Near the root the rows reproduce the
    fitted image up to their staircase, small enough for the linear response (at y0 = v0 the
    response, gamma a_v^2 ~ 0.02 px, is 3 % off on 3 px lamps: it moves the whole image; two
    steps from v0 - gamma a_v^2 are within 3e-6 px of the root on the tests' near track, one
    within 1.2e-4). The lamp's centre when row v0 is read is then
    y0 + alpha d / (1 - gamma d), d = v0 - y0, and in u the fit's u0 less its response there.
    With rows of zero height and no exposure the v shift is (1 - alpha) gamma a_v^2,
    estimate.track.looming_v_shift's: the rows' exact ellipse is (1 - alpha)^2 (v - y0)^2 +
    u^2 < b^2 (1 + gamma (v - y0))^2 (b the instantaneous semi-axis, a_v = b / (1 - alpha)),
    centre y0 + gamma a_v^2, to first order in gamma."""
    alpha = np.asarray(alpha, dtype=np.float64)
    gamma = np.asarray(gamma, dtype=np.float64)
    p, u_edges, v_edges, free = batch.p, batch.u_edges, batch.v_edges, batch.aspect_free
    expo, m0, influence = batch.exposure_rows, batch.m0, batch.influence
    gx, gw = np.polynomial.legendre.leggauss(ROW_EXPOSURE_NODES)
    nodes = len(gx)
    tile = lambda x: np.concatenate([x] * nodes)  # noqa: E731
    s = np.concatenate([0.5 * x * expo for x in gx])  # (nodes * n,) rows after mid-exposure
    P, U, V = tile(p), tile(u_edges), tile(v_edges)

    def answer(y0):
        # All exposure instants in one model evaluation (lamps repeated per instant).
        rows = _rows_at_their_instants(P, tile(free), V, tile(y0), tile(alpha), tile(gamma), s)
        m = model_and_jacobian(P, U, V, False, rows)[0].reshape(nodes, len(p), *m0.shape[1:])
        m = np.tensordot(0.5 * gw, m, axes=1)
        return np.einsum("nkij,nij->nk", influence, m - m0)

    y0 = p[:, 1] - gamma * (p[:, 2] * p[:, 3]) ** 2  # the rows of zero height's y0
    ans = answer(y0)
    for _ in range(n_newton):
        y0 -= ans[:, 1]
        ans = answer(y0)
    d = p[:, 1] - y0
    return np.stack([ans[:, 0], d - alpha * d / (1.0 - gamma * d)], axis=1)
