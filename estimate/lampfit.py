"""Lamp centres without pixelisation bias: a maximum-likelihood fit of the lamp's exact
pixel-integrated image, under a Poisson-Gaussian pixel-noise model.

Why: the pixel-centre moment of a small blob is pulled towards the nearest pixel centre
("pixel locking", known from star trackers and PIV): for a disk of 1.46 px radius the moment
sits up to 0.013 px off, which at 40 m is a few centimetres of range. Fitting the image the
lamp really makes removes it.

Image frame (scenes.coordinates): pixel (row i, column j) is the box [j, j+1] x [i, i+1] in
(u, v), px. Model of one lamp's window:

    m(i, j) = B + L * |E n box(i, j)|,

E the ellipse of centre (u0, v0) and semi-axes (a_u, a_v), px, aligned with the image axes:
a round lamp seen head-on is a disk; the rolling shutter stretches a lamp moving in v (or
growing) along v, and the fit takes that stretch as a free a_v. |E n box| is the exact area
(ellipse_box_area, closed form). The skew of a lamp moving in u during the readout is a
seventh parameter: a pixel row is read at one instant, so row i shows the ellipse shifted by
skew (v_i - v0), px (_rolling_rows, exact per row; a loose prior holds it near 0 on lamps of
2-3 rows); the same motion smears the lamp along u over the exposure (_exposure_smear, tied
to the skew by the frame's exposure / line time). No PSF:
the renders use a box pixel filter (optical blur is an effect of its own).

Noise: a pixel of mean m (the frame's units, radiance) has variance
    var = read_var + shot_per_unit * max(m, 0)
(photon-transfer curve: shot_per_unit = 1 / electrons_per_radiance, read_var = (read_noise_e^2
+ gain^2 / 12) / electrons_per_radiance^2), PixelNoise. The fit is Gauss-Newton on the
Gaussian approximation of the likelihood with variances from the current model (iteratively
reweighted: the ML centre to first order); its covariance is the inverse Fisher information
G^T W G, which is also what the Cramer-Rao bound uses. Pixels at or above a declared white
level are censored (left out; the unclipped edge pixels still fix the centre).
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from frames.sensor import adc_gain, clip_electrons, erf

# Parameters of one lamp, in this order: u0, v0 (px), a_u (px), aspect = a_v / a_u, L (signal
# per unit covered area), B (background), skew (px of u per px of v: the rolling shutter's
# staircase of a lamp moving in u while its rows are read).
N_PARAMS = 7
SKEW_PRIOR_SD = 0.1               # px/row: a loose prior (a lamp of 2-3 rows shows little skew)
MIN_SEMI_AXIS_PX = 0.25
# Below this semi-axis a lamp spans two or three rows, and its row split fixes one combination
# of v0 and a_v only: the aspect is then held at its start (1 for a round lamp), else fitted.
MIN_FREE_ASPECT_PX = 2.0
SMALL_LAMP_PX = 1.6               # fitted from several starts below this semi-axis
RADIUS_PRIOR_REL = 0.15           # sd of the size prior / expected radius, when it is known
RADIUS_PRIOR_LOOSE = 0.5          # sd / start radius otherwise


@dataclass(frozen=True)
class PixelNoise:
    """Poisson-Gaussian pixel noise in the frame's units (radiance): var = read_var +
    shot_per_unit * max(mean, 0). white_level: stored value at which pixels clip (None: no
    clip). floor: stored value of the ADC's lowest code (None: none), below which the noise
    of a dark pixel is clipped (a sensor without a black-level pedestal; see observed).
    source: where the numbers come from (declared / measured)."""
    read_var: float
    shot_per_unit: float = 0.0
    white_level: float | None = None
    source: str = "declared"
    floor: float | None = None

    def variance(self, mean: np.ndarray) -> np.ndarray:
        return self.read_var + self.shot_per_unit * np.clip(mean, 0.0, None)

    def observed(self, mean: np.ndarray, floor=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(expected stored value, its variance, d expected / d mean) of pixels whose light
        gives `mean`; floor: self.floor, or one per pixel (broadcast; NaN: none there).
        Without a floor: (mean, variance(mean), 1). With one, a stored value is
        max(floor, Y), Y ~ N(mean, variance(mean)): with D = Y - floor ~ N(mu, s^2), z = mu / s,
        E max(0, D) = mu Phi(z) + s phi(z), E max(0, D)^2 = (mu^2 + s^2) Phi(z) + mu s phi(z),
        and d E / d mean = Phi(z) (s held). Why: clipped noise raises a dark pixel's mean by up
        to 0.4 s (2 e- at 5 e- read noise): a lamp's faint edge rows read brighter than its
        light. A 0.8 px lamp at 3000 e- whose disk pokes 0.02 px into a third row (the tests'
        far track) had its v centre 0.16 sigma off with the clip left out, 0.07 with it
        modelled, 0.04 on a sensor with a pedestal (4000 draws each, 2026-12-24)."""
        var = self.variance(mean)
        floor = self.floor if floor is None else floor
        if floor is None:
            return mean, var, np.ones_like(mean)
        clip = np.isfinite(floor)
        c = np.where(clip, floor, 0.0)
        s = np.sqrt(var)
        mu = mean - c
        z = np.where(clip, mu / s, np.inf)
        cdf = 0.5 * (1.0 + erf(z / math.sqrt(2.0)))
        pdf = np.exp(-0.5 * np.minimum(z * z, 1e4)) / math.sqrt(2.0 * math.pi)
        e1 = mu * cdf + s * pdf
        e2 = (mu * mu + var) * cdf + mu * s * pdf
        return (np.where(clip, c + e1, mean),
                np.where(clip, np.maximum(e2 - e1 * e1, 1e-6 * self.read_var), var), cdf)


def pixel_noise_from_sensor(electrons_per_radiance: float, read_noise_e: float,
                            full_well_e: float, adc_bits: float, gain_e_per_dn: float = 0.0,
                            black_level_dn: float = 0.0, source: str = "declared") -> PixelNoise:
    """PixelNoise of a sensor declared by its photon-transfer parameters (effects.library.
    sensor_noise's: e- per unit radiance, read noise e-, full well e-, ADC bits, gain e-/DN
    (0: the full well over the ADC range), black level DN; frames.sensor).

    The white level is where the well or the ADC clips, in radiance units; the floor is DN 0,
    -black_level_dn * gain / electrons_per_radiance (0 without a pedestal: the dark pixels'
    noise is clipped there). Raises ValueError for a non-positive conversion (no noise model
    can be built from it)."""
    k = float(electrons_per_radiance)
    if not k > 0:
        raise ValueError(f"electrons_per_radiance = {electrons_per_radiance!r}: expected > 0")
    gain = adc_gain(full_well_e, adc_bits, gain_e_per_dn)                 # e- per DN
    read_var = (float(read_noise_e) ** 2 + gain**2 / 12.0) / k**2
    return PixelNoise(read_var=read_var, shot_per_unit=1.0 / k, source=source,
                      white_level=clip_electrons(full_well_e, adc_bits, gain_e_per_dn, black_level_dn) / k,
                      floor=-float(black_level_dn) * gain / k)


def read_declared_sensor(path: Path) -> dict | None:
    """A camera's declared photon-transfer parameters from a JSON file (a datasheet's numbers):
    {"electrons_per_radiance", "read_noise_e", "full_well_e", "adc_bits"} and optionally
    "gain_e_per_dn" (0: the full well over the ADC range) and "black_level_dn" (the pedestal,
    0: the dark pixels' noise clips at 0), or the same under a "sensor_noise" key, as
    {field: float}. Returns None if the file does not exist; raises ValueError naming the file
    and the field for a bad one."""
    path = Path(path)
    if not path.exists():
        return None
    try:
        d = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not JSON ({e})") from None
    d = d.get("sensor_noise", d) if isinstance(d, dict) else d
    # Each field and the least value that makes a noise model (a zero full well would clip
    # every pixel; zero electrons per radiance has no shot noise to speak of).
    fields = {"electrons_per_radiance": (0.0, False), "read_noise_e": (0.0, True),
              "full_well_e": (0.0, False), "adc_bits": (1.0, True),
              "gain_e_per_dn": (0.0, True), "black_level_dn": (0.0, True)}
    optional = ("gain_e_per_dn", "black_level_dn")
    vals = {}
    for f, (least, inclusive) in fields.items():
        if f in optional and not (isinstance(d, dict) and f in d):
            continue
        v = d.get(f) if isinstance(d, dict) else None
        ok = not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v) \
            and (v >= least if inclusive else v > least)
        if not ok:
            raise ValueError(f"{path}: {f} = {v!r}: expected a finite number "
                             f"{'>=' if inclusive else '>'} {least:g}")
        vals[f] = float(v)
    return vals


def read_sensor_option(path: Path) -> dict:
    """read_declared_sensor for a file a user named on the command line: a missing file is a
    ValueError too ("PATH: no such file")."""
    vals = read_declared_sensor(path)
    if vals is None:
        raise ValueError(f"{path}: no such file")
    return vals


def read_declared_noise(path: Path) -> PixelNoise | None:
    """PixelNoise of the sensor a JSON file declares (read_declared_sensor; None if there is no
    such file)."""
    vals = read_declared_sensor(path)
    return None if vals is None else pixel_noise_from_sensor(**vals, source=f"declared ({Path(path).name})")


# ---------------------------------------------------------------------------------------------
# Exact area of an ellipse inside a pixel box.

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
    X = (u_edges - np.asarray(u0)[:, None]) / np.asarray(a_u)[:, None]     # (n, w+1)
    Y = (v_edges - np.asarray(v0)[:, None]) / np.asarray(a_v)[:, None]     # (n, h+1)
    A = _quadrant_area(X[:, None, :], Y[:, :, None])                       # (n, h+1, w+1)
    box = A[:, 1:, 1:] - A[:, :-1, 1:] - A[:, 1:, :-1] + A[:, :-1, :-1]
    return box * (np.asarray(a_u) * np.asarray(a_v))[:, None, None]


def _rolling_rows(p: np.ndarray, u_edges: np.ndarray, v_edges: np.ndarray, jacobian: bool,
                  rows=None):
    """Area (n, h, w) of each lamp's ellipse inside each pixel box under the rolling shutter,
    and with jacobian its derivatives in p (n, h*w, N_PARAMS) for L = 1, B = 0 (else None).

    A pixel row is exposed at one instant for all its height, so a lamp moving in u while the
    rows are read is a staircase, not a shear: row i shows the ellipse shifted in u by skew
    (vbar_i - v0), vbar_i the row's centre height (skew: px of u per row), exactly
    (ellipse_box_area's closed form per row). A shear about v0 taken to first order instead
    misses 0.06 of a pixel's area on a 6 px lamp at 0.08 px/row. rows: None, or per row
    (shift_u, shift_v, scale_u, scale_v), each (n, h): row i's ellipse moved by shift_u, shift_v
    and its semi-axes scaled (no jacobian then; row_time_shift).

    With X = (u - u0 - skew (vbar_i - v0)) / a_u, Y = (v - v0) / (rho a_u) at the box corners,
    area = rho a_u^2 sum_corners +-A(X, Y), dA/dX = sgn(Y) min(|Y|, sqrt(1 - X^2)) for |X| < 1
    (0 beyond), dA/dY likewise; the chain rule gives the columns."""
    n = p.shape[0]
    u0, v0, au, rho, skew = p[:, 0], p[:, 1], p[:, 2], p[:, 3], p[:, 6]
    av = au * rho
    dv = 0.5 * (v_edges[:, 1:] + v_edges[:, :-1]) - v0[:, None]                   # (n, h)
    shift_u, shift_v, su, sv = (0.0, 0.0, 1.0, 1.0) if rows is None else rows
    if rows is not None and jacobian:
        raise ValueError("_rolling_rows: no jacobian for per-row shifts and scales")
    au_r, av_r = au[:, None] * su, av[:, None] * sv                               # (n, h)
    vc_r = v0[:, None] + shift_v
    X = (u_edges[:, None, :] - (u0[:, None] + skew[:, None] * dv + shift_u)[:, :, None]) \
        / au_r[:, :, None]                                                        # (n, h, w+1)
    Yt = ((v_edges[:, :-1] - vc_r) / av_r)[:, :, None]                           # (n, h, 1)
    Yb = ((v_edges[:, 1:] - vc_r) / av_r)[:, :, None]

    def D(F):
        """Sum over a box's corners: F(bottom, right) - F(bottom, left) - F(top, right) + ..."""
        Fb, Ft = F(Yb), F(Yt)
        return (Fb[..., 1:] - Fb[..., :-1]) - (Ft[..., 1:] - Ft[..., :-1])

    area = (au_r * av_r)[:, :, None] * D(lambda Y: _quadrant_area(X, Y))
    if not jacobian:
        return area, None
    sx = np.sqrt(np.clip(1.0 - X * X, 0.0, None))
    AX = lambda Y: np.sign(Y) * np.minimum(np.abs(Y), sx)                       # noqa: E731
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


def lamp_model(p: np.ndarray, u_edges: np.ndarray, v_edges: np.ndarray,
               smear_per_skew=0.0) -> np.ndarray:
    """Expected pixel values (n, h, w) of n lamps with parameters p (n, N_PARAMS), smeared
    along u over the exposure (smear_per_skew, (n,) or one value: _exposure_smear)."""
    return _exposure_smear(p, u_edges, v_edges, smear_per_skew, jacobian=False)[0]


def _model_and_jacobian(p: np.ndarray, u_edges, v_edges, jacobian: bool = True, rows=None):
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
# position), by Gauss-Legendre quadrature. fit_lamps models it for lamps whose sharp fit's
# skew implies SMEAR_MIN_PX or more (below, the smear changes the pixels by ~ s^2 / 24 of the
# area's curvature, and four model evaluations per step would be wasted).
SMEAR_NODES = 4
SMEAR_MIN_PX = 0.1
_GL_X, _GL_W = np.polynomial.legendre.leggauss(SMEAR_NODES)


def smear_per_skew_of(meta) -> float:
    """exposure / line time of a frame (frames.exr.FrameMeta: its declared row starts and
    exposure): the lamps' exposure smear along u per unit of skew, px per (px/row). 0 for a
    global shutter (no skew to tie the smear to) or a frame of one row."""
    starts = meta.row_start_s()
    line = abs(float(starts[1] - starts[0])) if starts.size > 1 else 0.0
    return float(meta.exposure_s) / line if line > 0 else 0.0


def _exposure_smear(p: np.ndarray, u_edges, v_edges, smear_per_skew, jacobian: bool):
    """(model (n, h, w), Jacobian (n, h*w, N_PARAMS) or None) of lamps smeared along u by
    s = smear_per_skew * skew px over the exposure (see above). d/d(skew) takes the smear's
    dependence on the skew too: d m / d skew = <d m_i / d skew> + smear_per_skew <xi d m / d u0>
(<.> the average over the quadrature's nodes xi)."""
    n = p.shape[0]
    c = np.broadcast_to(np.asarray(smear_per_skew, dtype=np.float64), (n,))
    sharp = lambda q, ue, ve: _model_and_jacobian(q, ue, ve, jacobian)             # noqa: E731
    model, G = sharp(p, u_edges, v_edges)
    k = np.flatnonzero(c != 0)
    if k.size == 0:
        return model, G
    pk, ck = p[k], c[k]
    mk = 0.0
    Gk = 0.0
    for x, w in zip(0.5 * _GL_X, 0.5 * _GL_W):            # nodes on [-1/2, 1/2], weights sum 1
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


# ---------------------------------------------------------------------------------------------
# The fit.

@dataclass
class LampFit:
    """One lamp's fitted image. Coordinates px, image frame; cov is the inverse Fisher
    information of (u0, v0, a_u, aspect, L, B, skew) under the noise model and the priors (absolute: px^2 for the
    centre; NaN rows for a parameter held fixed)."""
    u: float
    v: float
    a_u: float
    a_v: float
    amplitude: float
    background: float
    skew: float                   # px of u per row (rolling shutter's staircase)
    cov: np.ndarray               # (6, 6)
    chi2: float                   # sum of squared normalised residuals over the used pixels
    n_pixels: int                 # pixels in the likelihood (censored ones left out)
    n_censored: int               # pixels at or above the white level, left out
    converged: bool
    iterations: int
    smear_per_skew: float = 0.0   # exposure / line time the model used (0: no smear modelled)
    # What row_time_shift needs (how the fitted centre answers each row showing the lamp where
    # and as large as it was when that row was read); None without an information matrix.
    row_response: "RowResponse | None" = None

    @property
    def var_u(self) -> float:
        return float(self.cov[0, 0])

    @property
    def var_v(self) -> float:
        return float(self.cov[1, 1])


def _start(win: np.ndarray, use: np.ndarray, u_edges, v_edges, bg0: np.ndarray) -> np.ndarray:
    """Moments of each window as the fit's start (n, N_PARAMS): centroid, size from the second
    moments (a uniform disk of radius r has variance r^2 / 4 + 1/12 per axis, the 1/12 being
    the pixel box), amplitude from the flux over the ellipse's area."""
    uc = 0.5 * (u_edges[:, 1:] + u_edges[:, :-1])             # (n, w)
    vc = 0.5 * (v_edges[:, 1:] + v_edges[:, :-1])             # (n, h)
    s = np.clip(win - bg0[:, None, None], 0.0, None) * use
    flux = s.sum(axis=(1, 2))
    flux = np.where(flux > 0, flux, 1.0)
    u = (s.sum(axis=1) * uc).sum(axis=1) / flux
    v = (s.sum(axis=2) * vc).sum(axis=1) / flux
    vu = (s.sum(axis=1) * (uc - u[:, None]) ** 2).sum(axis=1) / flux
    vv = (s.sum(axis=2) * (vc - v[:, None]) ** 2).sum(axis=1) / flux
    au = 2.0 * np.sqrt(np.clip(vu - 1.0 / 12.0, 0.04, None))
    av = 2.0 * np.sqrt(np.clip(vv - 1.0 / 12.0, 0.04, None))
    amp = flux / (np.pi * au * av)
    return np.stack([u, v, au, av / au, amp, bg0, np.zeros_like(u)], axis=1)


def fit_lamps(windows: np.ndarray, origins: np.ndarray, noise: PixelNoise,
              start: np.ndarray | None = None, valid: np.ndarray | None = None,
              radius_px: float | None = None, censored: np.ndarray | None = None,
              censor_level: np.ndarray | None = None, n_iter: int = 40,
              tol_px: float = 1e-4, smear_per_skew=0.0,
              same_size_as: np.ndarray | None = None) -> list[LampFit]:
    """Maximum-likelihood fit of n lamp windows at once.

    windows: (n, h, w) pixel values (the frame's units); origins: (n, 2) image (u, v) of each
    window's top-left pixel corner, px (integers for windows cut from a frame). noise: the
    pixel-noise model. start: (n, N_PARAMS) starting parameters (image frame), or None for the
    windows' moments. valid: (n, h, w) bool, pixels that belong to the window (False: outside
    the frame or another light's), or None for all. radius_px may be one value, (n,) values
    (NaN: unknown) or None. censored: (n, h, w) bool, clipped pixels,
    known only to lie at or above censor_level (n,) (the frame's units); with
    noise.white_level the pixels at or above it are censored too. A censored pixel adds to the
    likelihood only where the model falls below its level (one-sided: the fitted lamp must be
    at least that bright there). radius_px: the lamps' expected radius
    (from their known size and separation), a Gaussian prior of RADIUS_PRIOR_REL on a_u; None:
    a loose prior (RADIUS_PRIOR_LOOSE) at the start's size. Why a prior: a lamp under ~1 px
    whose image stays inside 2 x 2 pixels shows its flux, not its size, and an unconstrained
    size makes the information singular (and the centre's variance with it).
    A lamp under SMALL_LAMP_PX is fitted from several starts and the best likelihood kept: its
    edge touches neighbouring pixels by slivers only, and a pixel the model does not touch
    gives no gradient, so a single start can stop in a local minimum (a smaller disk, shifted).
    smear_per_skew: exposure / line time of the frame (one value or (n,)): the lamps' exposure
    smear along u follows from their skew (_exposure_smear); 0: not modelled.
    noise.floor: the dark pixels' clipped noise is modelled (PixelNoise.observed) in every
    window with no used pixel below the floor (_window_floors).
    same_size_as: (n,) int, the window of a lamp whose image has this one's size (-1: none),
    e.g. the other tail lamp of the same frame: lamps under MIN_FREE_ASPECT_PX then borrow
    its size (_shared_size_prior).
    Returns one LampFit per window. Never raises for a bad window: a fit that cannot proceed
    (no signal, singular information) comes back with converged=False and NaN covariance.
    """
    win = np.asarray(windows, dtype=np.float64)
    n, h, w = win.shape
    org = np.asarray(origins, dtype=np.float64)
    use = np.ones_like(win, dtype=bool) if valid is None else np.asarray(valid, bool).copy()
    use &= np.isfinite(win)
    cens = np.zeros_like(use) if censored is None else np.asarray(censored, bool) & use
    level = np.full(n, np.inf) if censor_level is None else np.asarray(censor_level, float).copy()
    if noise.white_level is not None:
        clipped = use & (win >= noise.white_level)
        level = np.where(clipped.any(axis=(1, 2)), np.minimum(level, noise.white_level), level)
        cens |= clipped
    use &= ~cens
    win = np.where(use, win, 0.0)
    cl = np.where(np.isfinite(level), level, 0.0)
    floor = _window_floors(win, use, noise)
    if start is None:
        u_edges = org[:, 0:1] + np.arange(w + 1)[None, :]
        v_edges = org[:, 1:2] + np.arange(h + 1)[None, :]
        # Background: the median of the window's border pixels (the lamp sits inside).
        border = np.concatenate([win[:, 0, :], win[:, -1, :], win[:, :, 0], win[:, :, -1]], axis=1)
        start = _start(win, use, u_edges, v_edges, np.median(border, axis=1))
    start = np.array(start, dtype=np.float64)
    rad = np.full(n, np.nan) if radius_px is None else \
        np.broadcast_to(np.asarray(radius_px, dtype=np.float64), (n,))
    known = np.isfinite(rad) & (rad > 0)
    prior = np.where(known[:, None], np.stack([rad, RADIUS_PRIOR_REL * rad], 1),
                     np.stack([start[:, 2], RADIUS_PRIOR_LOOSE * start[:, 2]], 1))
    fits = _fit_sharp(win, org, use, cens, cl, floor, noise, start, prior, n_iter, tol_px)
    # Lamps whose skew implies a smear of SMEAR_MIN_PX or more: fitted again, from the sharp
    # fit, with the smear on throughout (a model switched on and off by the skew inside one fit
    # would be discontinuous there, and the fit could hop across the switch).
    smear = np.broadcast_to(np.asarray(smear_per_skew, dtype=np.float64), (n,))
    redo = np.array([i for i, f in enumerate(fits)
                     if f.converged and smear[i] > 0 and abs(smear[i] * f.skew) >= SMEAR_MIN_PX],
                    dtype=int)
    if redo.size:
        again = _fit_from(win[redo], org[redo], use[redo], cens[redo], cl[redo], floor[redo],
                          noise, np.array([_params(fits[i]) for i in redo]), prior[redo],
                          n_iter, tol_px, smear[redo])
        for i, f in zip(redo, again):
            if f.converged:
                fits[i] = f
    if same_size_as is not None:
        fits = _refit_with_shared_size(fits, np.asarray(same_size_as, dtype=int), win, org, use,
                                       cens, cl, floor, noise, prior, n_iter, tol_px)
    for f, e in zip(fits, smear):          # the exposure in line times, for row_time_shift
        if f.row_response is not None:
            f.row_response = replace(f.row_response, exposure_rows=float(e))
    return fits


# Two lamps of one frame have one image size: a disk parallel to the image plane projects to
# a circle of radius f r / Z, and the tail lamps share their depth Z and their rows' instant
# (to 0.1 % at a 5 degree yaw beyond 20 m). A lamp under ~1 px that lies within 2 x 2 pixels
# shows its flux and its row and column splits, not its size; its v centre follows the split
# only given the size, and the size prior alone leaves it free to grow until the disk touches
# a third row, which noise there favours: 0.44 sigma of v bias at 0.8 px, 3000 e- (the v
# centre 0.1 px from a row edge, u on a column edge). Such a lamp takes as its size prior its
# own prior combined with what the other lamp's pixels alone say of the size, and is refitted:
# one block step of the fit with a shared size, exact for the Gaussian approximation (a prior
# on one parameter adds its precision to that parameter's marginal precision, so the data's
# share of the posterior is 1 / var_post - 1 / var_prior, at mean (a_post / var_post -
# a_prior / var_prior) / that). Only a lamp within 2 x 2 pixels borrows, and only from a
# partner that is not (both judged at the expected radius). Elsewhere a lamp's own pixels show
# its size (a disk 0.02 px into a third row: to 1 %), and two well-sized lamps' fitted sizes
# differ by what the model leaves out for each (side-lane lamps' skews and exposure smears
# differ with their lateral offsets): sharing between those moved the paper's compensated
# side-lane 7-frame track 0.07 -> 0.19 sigma and the far one's z from +0.08 to -0.15 sigma
# (1000 draws, 2026-12-24). A precision test cannot tell the cases apart: at the grown disk's
# mode a flat likelihood looks precise. A lamp whose pixels refuse the shared size (chi^2,
# priors included, up by more than SHARED_SIZE_MAX_CHI2: a lamp occluded in part, a different
# lamp) keeps its own fit.
SHARED_SIZE_MAX_CHI2 = 25.0


def _size_from_data(f: LampFit, prior: np.ndarray) -> tuple[float, float]:
    """(mean, precision) of a fit's size a_u from its pixels alone, px and 1/px^2: its
    posterior marginal with the size prior (prior = (mean, sd)) taken out."""
    var = float(f.cov[2, 2])
    if not (f.converged and np.isfinite(var) and var > 0):
        return float("nan"), 0.0
    prec = max(1.0 / var - 1.0 / prior[1] ** 2, 0.0)
    if prec == 0.0:
        return float("nan"), 0.0
    return (f.a_u / var - prior[0] / prior[1] ** 2) / prec, prec


def _within_2x2(u: float, v: float, r: float) -> bool:
    """A disk of radius r px centred at (u, v) lies within two columns and two rows."""
    return (math.floor(u + r) - math.floor(u - r) <= 1
            and math.floor(v + r) - math.floor(v - r) <= 1)


def _shared_size_prior(fits: list[LampFit], partner: np.ndarray, prior: np.ndarray):
    """The lamps that borrow their partner's size (indices) and their new size priors
    ((k, 2) mean, sd, px); see above."""
    idx, new = [], []
    for i, j in enumerate(partner):
        if j < 0 or j == i or not (fits[i].converged and fits[j].converged):
            continue
        r = prior[i, 0]                       # both judged at the expected size
        if not _within_2x2(fits[i].u, fits[i].v, r) or _within_2x2(fits[j].u, fits[j].v, r):
            continue
        aj, pj = _size_from_data(fits[j], prior[j])
        if not pj > 0.0:
            continue
        p0 = 1.0 / prior[i, 1] ** 2
        prec = p0 + pj
        idx.append(i)
        new.append(((prior[i, 0] * p0 + aj * pj) / prec, 1.0 / math.sqrt(prec)))
    return np.array(idx, dtype=int), np.array(new).reshape(-1, 2)


def _refit_with_shared_size(fits, partner, win, org, use, cens, cl, floor, noise, prior, n_iter,
                            tol_px) -> list[LampFit]:
    """fits with each small lamp refitted under its partner's size (_shared_size_prior), from
    its own fit at that size; a refit that does not converge, or that its pixels refuse,
    keeps the first."""
    idx, new_prior = _shared_size_prior(fits, partner, prior)
    if idx.size == 0:
        return fits
    start = np.array([_params(fits[i]) for i in idx])
    start[:, 2] = new_prior[:, 0]            # the size the pair agrees on, flux kept
    start[:, 4] *= (np.array([fits[i].a_u for i in idx]) / new_prior[:, 0]) ** 2
    again = _fit_from(win[idx], org[idx], use[idx], cens[idx], cl[idx], floor[idx], noise, start,
                      new_prior, n_iter, tol_px, np.array([fits[i].smear_per_skew for i in idx]))
    fits = list(fits)
    for i, f in zip(idx, again):
        if f.converged and f.chi2 <= fits[i].chi2 + SHARED_SIZE_MAX_CHI2:
            fits[i] = f
    return fits


def _window_floors(win: np.ndarray, use: np.ndarray, noise: PixelNoise) -> np.ndarray:
    """The noise's floor for each window (n,), NaN where there is none or where a used pixel
    lies below it (the frame cannot come from that ADC: a float render with its noise
    unclipped, say, judged by its own pixels rather than by what was declared)."""
    n = win.shape[0]
    if noise.floor is None:
        return np.full(n, np.nan)
    tol = 1e-3 * math.sqrt(noise.read_var) + 1e-9 * abs(noise.floor)
    below = (use & (win < noise.floor - tol)).any(axis=(1, 2))
    return np.where(below, np.nan, float(noise.floor))


def _params(f: LampFit) -> np.ndarray:
    """A fit's parameter vector (N_PARAMS,), in lamp_model's order."""
    return np.array([f.u, f.v, f.a_u, f.a_v / f.a_u, f.amplitude, f.background, f.skew])


def _fit_sharp(win, org, use, cens, cl, floor, noise, start, prior, n_iter,
               tol_px) -> list[LampFit]:
    """fit_lamps without the exposure smear: small lamps from several starts, the best kept."""
    n = win.shape[0]
    smear = np.zeros(n)
    small = np.flatnonzero(start[:, 2] < SMALL_LAMP_PX)
    if small.size == 0:
        return _fit_from(win, org, use, cens, cl, floor, noise, start, prior, n_iter, tol_px, smear)
    # Extra starts for the small lamps: pushed away from the nearest pixel centre (the moments
    # are pulled towards it), and smaller or larger.
    extra, owner = [], []
    for du, dv, scale in ((1, 1, 1.0), (1, 1, 0.8)):
        q = start[small].copy()
        q[:, 0] += du * 0.06 * np.sign(q[:, 0] - np.floor(q[:, 0]) - 0.5)
        q[:, 1] += dv * 0.06 * np.sign(q[:, 1] - np.floor(q[:, 1]) - 0.5)
        q[:, 2] *= scale
        q[:, 4] /= scale**2
        extra.append(q)
        owner.append(small)
    owner = np.concatenate([np.arange(n)] + owner)
    fits = _fit_from(win[owner], org[owner], use[owner], cens[owner], cl[owner], floor[owner],
                     noise, np.concatenate([start] + extra), prior[owner], n_iter, tol_px,
                     smear[owner])
    best = list(fits[:n])
    for f, i in zip(fits[n:], owner[n:]):
        if f.converged and (not best[i].converged or f.chi2 < best[i].chi2):
            best[i] = f
    return best


def _fit_from(win, org, use, cens, level, floor, noise, start, prior, n_iter, tol_px,
              smear) -> list[LampFit]:
    """The fit of fit_lamps from given starts: win (n, h, w) with unused pixels zeroed, use
    (n, h, w) bool, cens (n, h, w) bool censored pixels at or above level (n,), floor (n,)
    the noise's floor per window (NaN: none; PixelNoise.observed), start (n, N_PARAMS), prior
    (n, 2) the size prior's mean and sd, px; smear (n,) exposure / line time
    (_exposure_smear)."""
    n, h, w = win.shape
    u_edges = org[:, 0:1] + np.arange(w + 1)[None, :]
    v_edges = org[:, 1:2] + np.arange(h + 1)[None, :]
    p = np.array(start, dtype=np.float64)
    free = np.ones((n, N_PARAMS), dtype=bool)
    free[:, 3] = p[:, 2] * np.minimum(p[:, 3], 1.0) >= MIN_FREE_ASPECT_PX
    p[~free[:, 3], 3] = 1.0
    conv = np.zeros(n, dtype=bool)
    x = win.reshape(n, -1)
    wmask = use.reshape(n, -1).astype(np.float64)
    cmask = cens.reshape(n, -1)
    n_cens = cmask.sum(axis=1)
    lam = np.full(n, 1e-3)

    def residual(m, k):
        """Residuals, weights and d(expected stored value)/d(model) (len(k), h*w) of lamps k
        (the noise's floor: PixelNoise.observed): a censored pixel counts only while the
        model is below its level."""
        expected, var, slope = noise.observed(m, floor[k, None])
        below = cmask[k] & (m < level[k, None])
        r = np.where(cmask[k], np.where(below, level[k, None] - m, 0.0), x[k] - expected)
        return r, (wmask[k] + below) / var, np.where(cmask[k], 1.0, slope)

    # Gaussian priors: the size (prior (n, 2)) and the skew (0 +- SKEW_PRIOR_SD).
    prior_mean = np.zeros((n, N_PARAMS))
    prior_prec = np.zeros((n, N_PARAMS))
    prior_mean[:, 2], prior_prec[:, 2] = prior[:, 0], 1.0 / prior[:, 1] ** 2
    prior_prec[:, 6] = 1.0 / SKEW_PRIOR_SD**2

    def prior_chi2(q, k):
        return (prior_prec[k] * (q - prior_mean[k]) ** 2).sum(axis=1)

    prior_info = prior_prec[:, :, None] * np.eye(N_PARAMS)[None]

    eye = np.eye(N_PARAMS)[None]
    it = 0
    for it in range(1, n_iter + 1):
        k = np.flatnonzero(~conv)                 # only the lamps still moving
        pk, ue, ve = p[k], u_edges[k], v_edges[k]
        m0, G = _exposure_smear(pk, ue, ve, smear[k], jacobian=True)
        r, W, slope = residual(m0.reshape(k.size, -1), k)
        G = G * free[k, None, :] * slope[:, :, None]                    # fixed columns zeroed
        JtW = G.transpose(0, 2, 1) * W[:, None, :]
        # The priors: information on a_u and the skew, pulling towards their means.
        J = JtW @ G + prior_info[k]                                     # (k, 7, 7)
        g = np.einsum("npk,nk->np", JtW, r) + prior_prec[k] * (prior_mean[k] - pk)
        chi0 = (r * r * W).sum(axis=1) + prior_chi2(pk, k)
        # Levenberg-Marquardt, all lamps at once: damp the diagonal (a fixed parameter's is
        # 1 with a zero gradient, so it does not move); a step that raises chi^2 is refused
        # and the damping raised for the next iteration.
        D = np.einsum("npp->np", J)
        D = np.where(D > 0, D, 1.0)
        A = J + lam[k, None, None] * D[:, :, None] * eye + (~free[k])[:, :, None] * eye
        bad = ~np.isfinite(A).all(axis=(1, 2))
        A[bad] = eye[0]
        g[bad] = 0.0
        try:
            dp = np.linalg.solve(A, g[:, :, None])[:, :, 0]
        except np.linalg.LinAlgError:
            dp = np.zeros_like(pk)
            for i in range(k.size):
                try:
                    dp[i] = np.linalg.solve(A[i], g[i])
                except np.linalg.LinAlgError:
                    bad[i] = True
        q = pk + dp
        q[:, 2] = np.maximum(q[:, 2], MIN_SEMI_AXIS_PX)
        q[:, 3] = np.maximum(q[:, 3], 0.2)
        rq, Wq, _ = residual(lamp_model(q, ue, ve, smear[k]).reshape(k.size, -1), k)
        # The step is judged with this iteration's weights (iteratively reweighted least
        # squares): chi^2 with the proposal's own weights is another objective, whose minimum
        # is not the likelihood equations' root where the variance changes fast with the
        # model (the floor's clipped dark pixels: 8.6 e-^2 at 0, 25 above), and the fit
        # crawled there. A censored pixel's weight switches with its own residual.
        chi = (rq * rq * np.where(cmask[k], Wq, W)).sum(axis=1) + prior_chi2(q, k)
        accepted = ~bad & (chi <= chi0 * (1 + 1e-12))
        step = np.where(accepted[:, None], q - pk, 0.0)
        lam[k] = np.where(accepted, np.maximum(lam[k] / 10.0, 1e-9), lam[k] * 10.0)
        p[k] += step
        # Converged: the proposed step moves the geometry by less than tol_px, accepted or
        # not (at the minimum chi^2's round-off refuses steps of nothing). A refused large
        # step proves nothing.
        prop = q - pk
        geo = np.abs(prop[:, :3]).max(axis=1) + (np.abs(prop[:, 3]) + np.abs(prop[:, 6])) * pk[:, 2]
        conv[k] = ~bad & (geo < tol_px)
        if conv.all():
            break
    m0, G = _exposure_smear(p, u_edges, v_edges, smear, jacobian=True)
    every = np.arange(n)
    r, W, slope = residual(m0.reshape(n, -1), every)
    G = G * slope[:, :, None]
    J = (G.transpose(0, 2, 1) * W[:, None, :]) @ G + prior_info
    pchi = prior_chi2(p, every)
    covs = np.full((n, N_PARAMS, N_PARAMS), np.nan)
    for i in range(n):
        f = free[i]
        try:
            covs[i][np.ix_(f, f)] = np.linalg.inv(J[i][np.ix_(f, f)])
        except np.linalg.LinAlgError:
            pass
    # Each pixel's influence on (u0, v0), Gauss-Newton (rows u0, v0 of the inverse information
    # times G^T W; a held parameter's NaN row and column are zeros here), per unit change of
    # the model's pixel (times the floor's slope), and the pixels the lamp's rows can change
    # (its box + ROW_MARGIN_PX), for row_time_shift.
    has_cov = np.array([np.isfinite(covs[i][np.ix_(free[i], free[i])]).all() for i in range(n)])
    influence = np.einsum("nkp,nxp,nx->nkx", np.nan_to_num(covs[:, 0:2, :]), G, W * slope)
    influence = influence.reshape(n, 2, h, w)
    rv = p[:, 2] * p[:, 3] + ROW_MARGIN_PX
    ru = p[:, 2] + np.abs(p[:, 6]) * rv + np.abs(smear * p[:, 6]) + ROW_MARGIN_PX
    box = np.stack([np.floor(p[:, 1] - rv - org[:, 1]), np.floor(p[:, 1] + rv + 1 - org[:, 1]),
                    np.floor(p[:, 0] - ru - org[:, 0]), np.floor(p[:, 0] + ru + 1 - org[:, 0])], 1)
    box = np.clip(box, 0, [h, h, w, w]).astype(int)
    out = []
    for i in range(n):
        cov = covs[i]
        rr = None
        if has_cov[i]:
            i0, i1, j0, j1 = box[i]
            rr = RowResponse(p[i].copy(), org[i] + np.array([j0, i0]), m0[i, i0:i1, j0:j1].copy(),
                             influence[i, :, i0:i1, j0:j1].copy(), bool(free[i, 3]))
        ok = bool(conv[i]) and np.isfinite(cov[0, 0]) and cov[0, 0] > 0 and cov[1, 1] > 0
        out.append(LampFit(u=float(p[i, 0]), v=float(p[i, 1]), a_u=float(p[i, 2]),
                           a_v=float(p[i, 2] * p[i, 3]), amplitude=float(p[i, 4]),
                           background=float(p[i, 5]), skew=float(p[i, 6]), cov=cov,
                           chi2=float((r[i] ** 2 * W[i]).sum() + pchi[i]), n_pixels=int(wmask[i].sum()),
                           n_censored=int(n_cens[i]), converged=ok, iterations=it,
                           smear_per_skew=float(smear[i]), row_response=rr))
    return out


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
ROW_MARGIN_PX = 1.5               # beyond a lamp's semi-axes, where its rows can change pixels
ROW_EXPOSURE_NODES = 3            # Gauss-Legendre instants over a row's exposure (1e-5 px)


def _rows_at_their_instants(p, aspect_free, v_edges, y0, alpha, gamma, s) -> list:
    """(shift_u, shift_v, scale_u, scale_v), each (n, h), of _rolling_rows for fitted lamps p
    (n, N_PARAMS) whose rows show them at their own instants (see above), s rows after each
    row's mid-exposure, about the rows y0 (n,) px; alpha, gamma, s: (n,); aspect_free: (n,)
    bool."""
    dv = 0.5 * (v_edges[:, 1:] + v_edges[:, :-1]) - p[:, 1:2]                    # (n, h)
    d = dv + (p[:, 1] - y0)[:, None]
    dd = d + s[:, None]
    grow = 1.0 / (1.0 - gamma[:, None] * dd)
    unstretch = np.where(aspect_free, 1.0 - alpha, 1.0)[:, None]
    return [p[:, 6:7] * (dd * grow - d), (y0 - p[:, 1])[:, None] + alpha[:, None] * dd * grow,
            grow, grow * unstretch]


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
    p: np.ndarray                 # (n, N_PARAMS)
    u_edges: np.ndarray           # (n, w + 1) px
    v_edges: np.ndarray           # (n, h + 1) px
    aspect_free: np.ndarray       # (n,) bool
    exposure_rows: np.ndarray     # (n,)
    m0: np.ndarray                # (n, h, w)
    influence: np.ndarray         # (n, 2, h, w)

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
        return cls(np.array([r.p for r in resp]), org[:, 0:1] + np.arange(w + 1)[None, :],
                   org[:, 1:2] + np.arange(h + 1)[None, :],
                   np.array([r.aspect_free for r in resp]),
                   np.array([r.exposure_rows for r in resp]), m0, influence)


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
    tile = lambda x: np.concatenate([x] * nodes)                               # noqa: E731
    s = np.concatenate([0.5 * x * expo for x in gx])        # (nodes * n,) rows after mid-exposure
    P, U, V = tile(p), tile(u_edges), tile(v_edges)

    def answer(y0):
        # All exposure instants in one model evaluation (lamps repeated per instant).
        rows = _rows_at_their_instants(P, tile(free), V, tile(y0), tile(alpha), tile(gamma), s)
        m = _model_and_jacobian(P, U, V, False, rows)[0].reshape(nodes, len(p), *m0.shape[1:])
        m = np.tensordot(0.5 * gw, m, axes=1)
        return np.einsum("nkij,nij->nk", influence, m - m0)

    y0 = p[:, 1] - gamma * (p[:, 2] * p[:, 3]) ** 2       # the rows of zero height's y0
    ans = answer(y0)
    for _ in range(n_newton):
        y0 -= ans[:, 1]
        ans = answer(y0)
    d = p[:, 1] - y0
    return np.stack([ans[:, 0], d - alpha * d / (1.0 - gamma * d)], axis=1)


def cut_windows(img: np.ndarray, boxes: list[tuple[int, int, int, int]], margin_px: int,
                size: tuple[int, int] | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Equal-sized windows around boxes (x0, y0, w, h) of an image, for fit_lamps.

    Each window is the box grown by margin_px, all padded to the largest (or to size = (h, w)
    px); pixels outside the image are marked invalid. Returns (windows (n, H, W), origins
    (n, 2) px, valid (n, H, W))."""
    Himg, Wimg = img.shape
    hh = max(b[3] for b in boxes) + 2 * margin_px
    ww = max(b[2] for b in boxes) + 2 * margin_px
    if size is not None:
        hh, ww = max(hh, size[0]), max(ww, size[1])
    wins = np.zeros((len(boxes), hh, ww))
    valid = np.zeros((len(boxes), hh, ww), dtype=bool)
    origins = np.zeros((len(boxes), 2))
    for k, (x0, y0, w, h) in enumerate(boxes):
        # Centre the padded window on the box.
        X0 = x0 - margin_px - (ww - w - 2 * margin_px) // 2
        Y0 = y0 - margin_px - (hh - h - 2 * margin_px) // 2
        xs, ys = max(0, X0), max(0, Y0)
        xe, ye = min(Wimg, X0 + ww), min(Himg, Y0 + hh)
        wins[k, ys - Y0:ye - Y0, xs - X0:xe - X0] = img[ys:ye, xs:xe]
        valid[k, ys - Y0:ye - Y0, xs - X0:xe - X0] = True
        origins[k] = (X0, Y0)
    return wins, origins, valid


# ---------------------------------------------------------------------------------------------
# One frame's two lamps (called by estimate.detect.detect_lamps).

FIT_MARGIN_PX = 3                 # pixels around a lamp's above-threshold box in its window
MIN_UNCLIPPED_PX = 8              # a clipped lamp needs this many unclipped lit pixels to fit


def frame_partners(n_lamps: int) -> np.ndarray:
    """fit_lamps' same_size_as for windows that come two per frame (lamps 2k and 2k + 1: a
    frame's two lamps have one size, _shared_size_prior)."""
    return np.arange(n_lamps) ^ 1


def measured_noise(read_var: float, fits: list[LampFit], windows: np.ndarray,
                   origins: np.ndarray, valid: np.ndarray) -> float:
    """Shot-noise slope (variance per unit signal) from the residuals of fits made with
    variance read_var: least squares of (r^2 - read_var) = slope * s over the lamps' lit pixels
    (s = fitted signal above the background), clipped at 0. The photon-transfer curve measured
    on the lamps themselves, one frame at a time."""
    n, h, w = windows.shape
    num = den = 0.0
    for i, f in enumerate(fits):
        p = _params(f)[None]
        u_e = origins[i:i + 1, 0:1] + np.arange(w + 1)[None, :]
        v_e = origins[i:i + 1, 1:2] + np.arange(h + 1)[None, :]
        m = lamp_model(p, u_e, v_e, f.smear_per_skew)[0]
        s = (m - f.background)[valid[i]]
        r2 = (windows[i] - m)[valid[i]] ** 2
        lit = s > 0
        num += float((s[lit] * (r2[lit] - read_var)).sum())
        den += float((s[lit] ** 2).sum())
    return max(num / den, 0.0) if den > 0 else 0.0


def fit_frame_lamps(img: np.ndarray, det, noise: PixelNoise | None, max_radius_px: float,
                    censor: np.ndarray | None = None, radius_px: float | None = None,
                    smear_per_skew: float = 0.0) -> str:
    """Fit the detection's two lamps (det.left, det.right: estimate.detect.Blob) in place:
    each gets .fit (a converged LampFit) or keeps None; det.pixel_noise is set.

    img: (H, W) the frame (non-finite pixels already replaced); noise: declared PixelNoise, or
    None to measure it (read variance from the frame's background noise, shot slope from the
    lamps' residuals, measured_noise); censor: (H, W) bool of clipped pixels, left out of the
    likelihood; radius_px: the lamps' expected radius (fit_lamps); smear_per_skew: the frame's
    exposure / line time (fit_lamps). Lamps larger than max_radius_px (half their box's larger side) are left to the
    moments. Returns a note for the detection's reason ("" when there is nothing to say)."""
    lamps = [det.left, det.right]
    radius = [0.5 * max(b.bbox[2], b.bbox[3]) for b in lamps]
    if max(radius) > max_radius_px:
        return ""
    boxes = [b.bbox for b in lamps]
    wins, org, valid = cut_windows(img, boxes, FIT_MARGIN_PX)
    cens = level = None
    if censor is not None:
        cw, _, _ = cut_windows(censor.astype(np.float64), boxes, FIT_MARGIN_PX)
        cens = (cw > 0.5) & valid
        # A clipped pixel lies at or above the lowest clipped value in its window.
        level = np.array([wins[k][cens[k]].min() if cens[k].any() else np.inf
                          for k in range(len(boxes))])
    start = None
    if noise is None:
        sigma = det.noise
        read_var = sigma**2 if np.isfinite(sigma) and sigma > 0 else 0.0
        if read_var > 0:
            noise = PixelNoise(read_var, source="measured (background spread)")
        else:
            noise = PixelNoise(1.0, source="unit weights (no background noise measured)")
        fits = fit_lamps(wins, org, noise, valid=valid, radius_px=radius_px, censored=cens,
                         censor_level=level, smear_per_skew=smear_per_skew,
                         same_size_as=frame_partners(2))
        if read_var > 0 and all(f.converged for f in fits):
            slope = measured_noise(read_var, fits, wins, org,
                                   valid if cens is None else valid & ~cens)
            if slope > 0:
                noise = PixelNoise(read_var, slope, source="measured (background spread, "
                                                           "lamps' residuals)")
                start = np.array([_params(f) for f in fits])
                fits = fit_lamps(wins, org, noise, start=start, valid=valid, radius_px=radius_px,
                                 censored=cens, censor_level=level, smear_per_skew=smear_per_skew,
                                 same_size_as=frame_partners(2))
    else:
        fits = fit_lamps(wins, org, noise, valid=valid, radius_px=radius_px, censored=cens,
                         censor_level=level, smear_per_skew=smear_per_skew,
                         same_size_as=frame_partners(2))
    det.pixel_noise = noise
    notes = []
    for k, (side, b, f) in enumerate(zip(("left", "right"), lamps, fits)):
        unclipped = valid[k] if cens is None else valid[k] & ~cens[k]
        lit = int(((wins[k] > det.threshold) & unclipped).sum()) \
            if np.isfinite(det.threshold) else f.n_pixels
        if not f.converged:
            notes.append(f"{side} lamp fit did not converge in {f.iterations} iterations: "
                         "moments used")
        elif b.n_saturated and lit < MIN_UNCLIPPED_PX:
            notes.append(f"{side} lamp: {lit} unclipped lit pixel(s) (< {MIN_UNCLIPPED_PX}): "
                         "too few to fit")
        else:
            b.fit = f
    return "; ".join(notes)


def fit_detections(images: list[np.ndarray], dets: list, noise: PixelNoise,
                   radius_px: list[float | None], smear_per_skew: float = 0.0) -> None:
    """Fit the two lamps of many detections (e.g. noise draws of one frame) in one batch, in
    place (Blob.fit, Detection.pixel_noise): what fit_frame_lamps does for one frame with a
    declared noise model, with the per-call overhead shared. images: the frames (H, W); dets:
    their estimate.detect.Detection (usable, no clipped pixels); radius_px: expected lamp
    radius per detection (None: unknown); smear_per_skew: the frames' exposure / line time."""
    boxes = [[d.left.bbox, d.right.bbox] for d in dets]
    hh = max(b[3] for bb in boxes for b in bb) + 2 * FIT_MARGIN_PX
    ww = max(b[2] for bb in boxes for b in bb) + 2 * FIT_MARGIN_PX
    cut = [cut_windows(img, bb, FIT_MARGIN_PX, (hh, ww)) for img, bb in zip(images, boxes)]
    wins = np.concatenate([c[0] for c in cut])
    org = np.concatenate([c[1] for c in cut])
    valid = np.concatenate([c[2] for c in cut])
    rad = np.repeat([np.nan if r is None else r for r in radius_px], 2)
    fits = fit_lamps(wins, org, noise, valid=valid, radius_px=rad, smear_per_skew=smear_per_skew,
                     same_size_as=frame_partners(len(rad)))
    for k, d in enumerate(dets):
        d.pixel_noise = noise
        for b, f in zip((d.left, d.right), fits[2 * k:2 * k + 2]):
            b.fit = f if f.converged else None
