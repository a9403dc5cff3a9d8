"""The image one lamp makes on the pixels: the exact pixel-integrated area of an ellipse, read
row by row by a rolling shutter and smeared along u over the exposure (the model estimate.lampfit
fits).

Image frame (scenes.coordinates): pixel (row i, column j) is the box [j, j+1] x [i, i+1] in
(u, v), px. Model of one lamp's window:

    m(i, j) = B + L * |E n box(i, j)|,

E the ellipse of centre (u0, v0) and semi-axes (a_u, a_v), px, aligned with the image axes:
a round lamp seen head-on is a disk; the rolling shutter stretches a lamp moving in v (or
growing) along v, and the fit takes that stretch as a free a_v. |E n box| is the exact area
(ellipse_box_area, closed form). The skew of a lamp moving in u during the readout is a
seventh parameter: a pixel row is read at one instant, so row i shows the ellipse shifted by
skew (v_i - v0), px (_rolling_rows, exact per row; a loose prior holds it near 0 on lamps of
2-3 rows); the same motion smears the lamp along u over the exposure (exposure_smear, tied
to the skew by the frame's exposure / line time). No PSF:
the renders use a box pixel filter (optical blur is an effect of its own).
"""

from __future__ import annotations

import numpy as np

# Parameters of one lamp, in this order: u0, v0 (px), a_u (px), aspect = a_v / a_u, L (signal
# per unit covered area), B (background), skew (px of u per px of v: the rolling shutter's
# staircase of a lamp moving in u while its rows are read).
N_PARAMS = 7


def _quadrant_area(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Area of the unit disk inside the rectangle between (0, 0) and (x, y), signed: odd in x
    and in y, so that a box's area is A(x1,y1) - A(x0,y1) - A(x1,y0) + A(x0,y0)."""
    ax, ay = np.minimum(np.abs(x), 1.0), np.minimum(np.abs(y), 1.0)
    # For |X| below xc = sqrt(1 - y^2) the chord reaches above y: the strip is y high; beyond,
    # the disk's edge sqrt(1 - X^2), whose integral is S(X) = (X sqrt(1 - X^2) + asin X) / 2.
    xc = np.sqrt(np.clip(1.0 - ay * ay, 0.0, None))
    lo = np.minimum(xc, ax)

    def S(t):
        return 0.5 * (t * np.sqrt(np.clip(1.0 - t * t, 0.0, None)) + np.arcsin(t))

    area = ay * lo + S(ax) - S(lo)
    return np.sign(x) * np.sign(y) * area


def ellipse_box_area(u0, v0, a_u, a_v, u_edges: np.ndarray, v_edges: np.ndarray) -> np.ndarray:
    """Exact area (px^2) of the axis-aligned ellipse (centre u0, v0; semi-axes a_u, a_v, px)
    inside each box [u_edges[j], u_edges[j+1]] x [v_edges[i], v_edges[i+1]].

    u0, v0, a_u, a_v: (n,) for n lamps; u_edges: (n, w + 1), v_edges: (n, h + 1) px.
    Returns (n, h, w). Scaling u by 1/a_u and v by 1/a_v maps the ellipse to the unit disk and
    multiplies areas by 1 / (a_u a_v)."""
    X = (u_edges - np.asarray(u0)[:, None]) / np.asarray(a_u)[:, None]  # (n, w+1)
    Y = (v_edges - np.asarray(v0)[:, None]) / np.asarray(a_v)[:, None]  # (n, h+1)
    A = _quadrant_area(X[:, None, :], Y[:, :, None])  # (n, h+1, w+1)
    box = A[:, 1:, 1:] - A[:, :-1, 1:] - A[:, 1:, :-1] + A[:, :-1, :-1]
    return box * (np.asarray(a_u) * np.asarray(a_v))[:, None, None]


def _rolling_rows(
    p: np.ndarray, u_edges: np.ndarray, v_edges: np.ndarray, jacobian: bool, rows=None
):
    """Area (n, h, w) of each lamp's ellipse inside each pixel box under the rolling shutter,
    and with jacobian its derivatives in p (n, h*w, N_PARAMS) for L = 1, B = 0 (else None).

    A pixel row is exposed at one instant for all its height, so a lamp moving in u while the
    rows are read is a staircase, not a shear: row i shows the ellipse shifted in u by skew
    (vbar_i - v0), vbar_i the row's centre height (skew: px of u per row), exactly
    (ellipse_box_area's closed form per row). A shear about v0 taken to first order instead
    misses 0.06 of a pixel's area on a 6 px lamp at 0.08 px/row. rows: None, or per row
    (shift_u, shift_v, scale_u, scale_v), each (n, h): row i's ellipse moved by shift_u, shift_v
    and its semi-axes scaled (no jacobian then; estimate.row_response.row_time_shift).

    With X = (u - u0 - skew (vbar_i - v0)) / a_u, Y = (v - v0) / (rho a_u) at the box corners,
    area = rho a_u^2 sum_corners +-A(X, Y), dA/dX = sgn(Y) min(|Y|, sqrt(1 - X^2)) for |X| < 1
    (0 beyond), dA/dY likewise; the chain rule gives the columns."""
    n = p.shape[0]
    u0, v0, au, rho, skew = p[:, 0], p[:, 1], p[:, 2], p[:, 3], p[:, 6]
    av = au * rho
    dv = 0.5 * (v_edges[:, 1:] + v_edges[:, :-1]) - v0[:, None]  # (n, h)
    shift_u, shift_v, su, sv = (0.0, 0.0, 1.0, 1.0) if rows is None else rows
    if rows is not None and jacobian:
        raise ValueError("_rolling_rows: no jacobian for per-row shifts and scales")
    au_r, av_r = au[:, None] * su, av[:, None] * sv  # (n, h)
    vc_r = v0[:, None] + shift_v
    X = (u_edges[:, None, :] - (u0[:, None] + skew[:, None] * dv + shift_u)[:, :, None]) / au_r[
        :, :, None
    ]  # (n, h, w+1)
    Yt = ((v_edges[:, :-1] - vc_r) / av_r)[:, :, None]  # (n, h, 1)
    Yb = ((v_edges[:, 1:] - vc_r) / av_r)[:, :, None]

    def D(F):
        """Sum over a box's corners: F(bottom, right) - F(bottom, left) - F(top, right) + ..."""
        Fb, Ft = F(Yb), F(Yt)
        return (Fb[..., 1:] - Fb[..., :-1]) - (Ft[..., 1:] - Ft[..., :-1])

    area = (au_r * av_r)[:, :, None] * D(lambda Y: _quadrant_area(X, Y))
    if not jacobian:
        return area, None
    sx = np.sqrt(np.clip(1.0 - X * X, 0.0, None))
    AX = lambda Y: np.sign(Y) * np.minimum(np.abs(Y), sx)  # noqa: E731
    AY = lambda Y: np.sign(X) * np.minimum(np.abs(X), np.sqrt(np.clip(1.0 - Y * Y, 0.0, None)))  # noqa: E731
    dX = D(AX)
    d_u0 = -av[:, None, None] * dX
    d_v0 = skew[:, None, None] * av[:, None, None] * dX - au[:, None, None] * D(AY)
    d_au = av[:, None, None] * D(lambda Y: 2.0 * _quadrant_area(X, Y) - X * AX(Y) - Y * AY(Y))
    d_rho = (au * au)[:, None, None] * D(lambda Y: _quadrant_area(X, Y) - Y * AY(Y))
    d_skew = d_u0 * dv[:, :, None]
    zero = np.zeros_like(area)
    G = np.stack([d_u0, d_v0, d_au, d_rho, zero, zero, d_skew], axis=-1)
    return area, G.reshape(n, -1, N_PARAMS)


def lamp_model(
    p: np.ndarray, u_edges: np.ndarray, v_edges: np.ndarray, smear_per_skew=0.0
) -> np.ndarray:
    """Expected pixel values (n, h, w) of n lamps with parameters p (n, N_PARAMS), smeared
    along u over the exposure (smear_per_skew, (n,) or one value: exposure_smear)."""
    return exposure_smear(p, u_edges, v_edges, smear_per_skew, jacobian=False)[0]


def model_and_jacobian(p: np.ndarray, u_edges, v_edges, jacobian: bool = True, rows=None):
    """Model (n, h, w) of the lamps at one instant and its derivatives in p (n, h*w,
    N_PARAMS) (None without jacobian), analytic (_rolling_rows, rows likewise)."""
    area, G = _rolling_rows(p, u_edges, v_edges, jacobian, rows)
    L = p[:, 4, None, None]
    model = p[:, 5, None, None] + L * area
    if G is None:
        return model, None
    n = p.shape[0]
    G = G * p[:, 4, None, None]
    G[:, :, 4] = area.reshape(n, -1)
    G[:, :, 5] = 1.0
    return model, G


# Exposure smear. A lamp moving in u at du/dt (px/s) moves s = du/dt * exposure during a row's
# exposure, and its rows' chord centres shift by skew = du/dt * line_time per row: s = skew *
# exposure / line_time, so the smear costs no parameter (smear_per_skew = exposure / line
# time, from the frame header; 0 for a global shutter or unknown timing). The image is the
# instantaneous one averaged over the shift t in [-s/2, s/2] (centre = the mid-exposure
# position), by Gauss-Legendre quadrature. estimate.lampfit.fit_lamps models it for lamps whose
# sharp fit's skew implies SMEAR_MIN_PX or more (below, the smear changes the pixels by ~ s^2 / 24 of the
# area's curvature, and four model evaluations per step would be wasted).
SMEAR_NODES = 4
SMEAR_MIN_PX = 0.1
_GL_X, _GL_W = np.polynomial.legendre.leggauss(SMEAR_NODES)


def smear_per_skew_of(meta) -> float:
    """exposure / line time of a frame (frames.header.FrameMeta: its declared row starts and
    exposure): the lamps' exposure smear along u per unit of skew, px per (px/row). 0 for a
    global shutter (no skew to tie the smear to) or a frame of one row."""
    starts = meta.row_start_s()
    line = abs(float(starts[1] - starts[0])) if starts.size > 1 else 0.0
    return float(meta.exposure_s) / line if line > 0 else 0.0


def exposure_smear(p: np.ndarray, u_edges, v_edges, smear_per_skew, jacobian: bool):
    """(model (n, h, w), Jacobian (n, h*w, N_PARAMS) or None) of lamps smeared along u by
        s = smear_per_skew * skew px over the exposure (see above). d/d(skew) takes the smear's
        dependence on the skew too: d m / d skew = <d m_i / d skew> + smear_per_skew <xi d m / d u0>
    (<.> the average over the quadrature's nodes xi)."""
    n = p.shape[0]
    c = np.broadcast_to(np.asarray(smear_per_skew, dtype=np.float64), (n,))
    sharp = lambda q, ue, ve: model_and_jacobian(q, ue, ve, jacobian)  # noqa: E731
    model, G = sharp(p, u_edges, v_edges)
    k = np.flatnonzero(c != 0)
    if k.size == 0:
        return model, G
    pk, ck = p[k], c[k]
    mk = 0.0
    Gk = 0.0
    for x, w in zip(0.5 * _GL_X, 0.5 * _GL_W):  # nodes on [-1/2, 1/2], weights sum 1
        q = pk.copy()
        q[:, 0] += ck * pk[:, 6] * x
        m, g = sharp(q, u_edges[k], v_edges[k])
        mk = mk + w * m
        if jacobian:
            g = g.copy()
            g[:, :, 6] += (ck * x)[:, None] * g[:, :, 0]
            Gk = Gk + w * g
    model = model.copy()
    model[k] = mk
    if jacobian:
        G = G.copy()
        G[k] = Gk
    return model, G
