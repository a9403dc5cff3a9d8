"""Pixels as recorded -> linear light: the tone curve (pixel_response) and the colour mosaic
(cfa_pattern), in one place for the render side (encode) and every reader (linearize).

Tone curves (the header's pixel_response, frames.header.PIXEL_RESPONSES), on x = light / white,
white = the declared white level in stored units (1 where none is declared), so that a stored
value v = white * curve(x):
    linear   curve(x) = x
    srgb     IEC 61966-2-1: 12.92 x for x <= 0.0031308, else 1.055 x^(1/2.4) - 0.055
    gamma:G  x^(1/G)
    unknown  monotone, not declared: read as linear (diagnose fits a curve, effects.library.
             pixel_response)
Quantisation: a camera storing `bits` bits keeps round(curve(x) * (2^bits - 1)) / (2^bits - 1),
clipped to [0, 1]; decoding a quantised value gives the light to within half a code step's
image through the inverse curve (the step is widest in light where the curve is flattest).

Colour mosaic (the header's cfa_pattern, frames.header.CFA_PATTERNS): one plane, pixel (row i,
column j) the site of colour pattern[2 (i % 2) + (j % 2)]. A lamp of one spectrum (a red LED)
gives each site gain[site colour] times the grey image of the lamp (the site gains: the lamp's
spectrum through each filter, relative to the strongest); dividing by the site-gain map gives
that grey image back with no demosaic interpolation, so no interpolation bias (noise at a weak
site is amplified by 1 / gain). Stage order (ISETCam): the mosaic is the sensor's, the tone
curve the image processor's, so stored = curve(mosaic) and linear = mosaic(curve^-1(stored)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# The sRGB transfer's constants (IEC 61966-2-1): the linear segment below X_CUT.
SRGB_X_CUT = 0.0031308
SRGB_V_CUT = 12.92 * SRGB_X_CUT
# The smallest site gain the mosaic is divided by: a site 100x weaker than the lamp's own
# colour carries no usable signal, only amplified noise.
MIN_SITE_GAIN = 0.01
COLOURS = "RGB"


def srgb_encode(x):
    """IEC 61966-2-1 encoding of normalised linear light x (array, clipped to [0, 1])."""
    x = np.clip(np.asarray(x, dtype=np.float64), 0.0, 1.0)
    return np.where(x <= SRGB_X_CUT, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)


def srgb_decode(v):
    """The inverse of srgb_encode, v normalised (clipped to [0, 1])."""
    v = np.clip(np.asarray(v, dtype=np.float64), 0.0, 1.0)
    return np.where(v <= SRGB_V_CUT, v / 12.92, ((v + 0.055) / 1.055) ** 2.4)


def response_gamma(response: str) -> float | None:
    """G of a "gamma:G" response, None for the others."""
    return float(response[len("gamma:") :]) if response.startswith("gamma:") else None


def is_encoded(response: str) -> bool:
    """True where stored values are not linear in light (a curve to undo)."""
    return response == "srgb" or response.startswith("gamma:")


def curve(x, response: str):
    """Normalised linear light x -> normalised stored value (no quantisation)."""
    if response == "srgb":
        return srgb_encode(x)
    g = response_gamma(response)
    x = np.clip(np.asarray(x, dtype=np.float64), 0.0, None)
    return np.clip(x, 0.0, 1.0) ** (1.0 / g) if g is not None else x


def inverse_curve(v, response: str):
    """Normalised stored value v -> normalised linear light."""
    if response == "srgb":
        return srgb_decode(v)
    g = response_gamma(response)
    v = np.asarray(v, dtype=np.float64)
    return np.clip(v, 0.0, 1.0) ** g if g is not None else v


def slope_at_mid_level(response: str) -> float:
    """d(stored) / d(light), both normalised, where the stored value is half the range: the
    curve's contrast at mid-level (1 for linear; sRGB 1.08; gamma 2.2: 1.04)."""
    if not is_encoded(response):
        return 1.0
    x = float(inverse_curve(0.5, response))
    h = 1e-6 * x
    return float((curve(x + h, response) - curve(x - h, response)) / (2 * h))


def white_of(white_level) -> float:
    """The white level normalising the curve: the declared one, else 1 (stored units)."""
    w = float(white_level)
    return w if math.isfinite(w) and w > 0 else 1.0


def encode(light, response: str, white_level=math.nan, bits: int = 0) -> np.ndarray:
    """Linear light (stored units, array) -> the values a camera stores with this response:
    white * curve(light / white), quantised to `bits` bits (0: not quantised), float32."""
    w = white_of(white_level)
    v = curve(np.asarray(light, dtype=np.float64) / w, response)
    if bits > 0:
        top = 2.0 ** int(bits) - 1.0
        v = np.round(np.clip(v, 0.0, 1.0) * top) / top
    return (v * w).astype(np.float32)


def decode(values, response: str, white_level=math.nan) -> np.ndarray:
    """Stored values -> linear light in stored units (the inverse of encode, up to the
    quantisation), float32. Linear and unknown responses are returned as float32 unchanged."""
    if not is_encoded(response):
        return np.asarray(values, dtype=np.float32)
    w = white_of(white_level)
    return (inverse_curve(np.asarray(values, dtype=np.float64) / w, response) * w).astype(
        np.float32
    )


def site_colours(pattern: str, shape) -> np.ndarray:
    """(H, W) int: the colour index (0 R, 1 G, 2 B) of every site of a `pattern` mosaic."""
    H, W = shape
    idx = np.array([COLOURS.index(c) for c in pattern]).reshape(2, 2)
    return idx[np.arange(H)[:, None] % 2, np.arange(W)[None, :] % 2]


def site_gain_map(pattern: str, gains, shape) -> np.ndarray:
    """(H, W) float: the site gain (R, G, B relative response to the lamp) of every pixel."""
    g = np.maximum(np.asarray(gains, dtype=np.float64), MIN_SITE_GAIN)
    return g[site_colours(pattern, shape)]


def mosaic(light, pattern: str, gains) -> np.ndarray:
    """A grey lamp image (H, W) as a `pattern` sensor sees it: light x the site gains (as
    given, 0 included), float32."""
    light = np.asarray(light, dtype=np.float64)
    g = np.asarray(gains, dtype=np.float64)
    return (light * g[site_colours(pattern, light.shape)]).astype(np.float32)


def equalise(linear, pattern: str, gains) -> np.ndarray:
    """A linear mosaic divided by its site-gain map: the grey image of the lamp at every site."""
    linear = np.asarray(linear, dtype=np.float64)
    return linear / site_gain_map(pattern, gains, linear.shape)


def lamp_neighbourhood(img, pattern: str, fraction: float, grow: int) -> np.ndarray:
    """(H, W) bool: where the 2 x 2-summed background-subtracted mosaic (one R, two G, one B in
    every window, whatever the pattern) is above `fraction` of its peak, grown by `grow` px."""
    col = site_colours(pattern, img.shape)
    bg = np.array([np.median(img[col == c]) if (col == c).any() else 0.0 for c in range(3)])
    p = img - bg[col]
    s = p[:-1, :-1] + p[1:, :-1] + p[:-1, 1:] + p[1:, 1:]
    hot = np.zeros(img.shape, dtype=bool)
    if s.size and s.max() > 0:
        hot[:-1, :-1] = s > fraction * s.max()
    for _ in range(grow):
        g = hot.copy()
        g[1:] |= hot[:-1]
        g[:-1] |= hot[1:]
        g[:, 1:] |= g[:, :-1].copy()
        g[:, :-1] |= g[:, 1:].copy()
        hot = g
    return hot


def neighbour_mean(img, use) -> np.ndarray:
    """At every pixel, the [1 2 1] x [1 2 1] weighted mean of img over the pixels `use` (bool)
    of its 3 x 3 neighbourhood (nan where none): on a Bayer mosaic, a colour's 2 or 4 sites
    around any other site, placed symmetrically about it."""
    k = np.array([1.0, 2.0, 1.0])

    def blur3(a):
        p = np.pad(a, 1)
        rows = k[0] * p[:-2] + k[1] * p[1:-1] + k[2] * p[2:]
        return k[0] * rows[:, :-2] + k[1] * rows[:, 1:-1] + k[2] * rows[:, 2:]

    w = blur3(use.astype(np.float64))
    with np.errstate(invalid="ignore", divide="ignore"):
        return blur3(np.where(use, img, 0.0)) / np.where(w > 0, w, np.nan)


def estimate_site_gains(linear, pattern: str, lamp_colour: str = "") -> tuple[float, float, float]:
    """The lamps' site gains (R, G, B, the largest 1) measured on a linear mosaic: over the lamps
    (where the 2 x 2-summed image, one R, two G and one B in every window, is above a quarter of
    its peak, grown by one pixel), each colour's background-subtracted sum against the sum, at
    the same sites, of the brightest colour's neighbour mean (neighbour_mean): both sample the
    lamp at the same places. lamp_colour ("R", "G", "B"; "": the brightest measured): the
    colour the lamp lights most, whose gain is 1. On a lamp 1.6 px in sd the neighbour mean under-reads the peak:
    G +4 %, B +8 % (tests/test_pixel_chain.py).
    (1, 1, 1) where nothing stands out."""
    img = np.nan_to_num(np.asarray(linear, dtype=np.float64), nan=0.0, posinf=0.0)
    col = site_colours(pattern, img.shape)
    bg = np.array([np.median(img[col == c]) for c in range(3)])
    p = img - bg[col]
    grown = lamp_neighbourhood(img, pattern, 0.25, 1)
    if not grown.any():
        return (1.0, 1.0, 1.0)
    sums = np.array([p[grown & (col == c)].sum() for c in range(3)])
    strong = int(np.argmax(sums / np.maximum([np.sum(grown & (col == c)) for c in range(3)], 1)))
    ref = neighbour_mean(p, col == strong)
    g = np.ones(3)
    for c in range(3):
        at = grown & (col == c) & np.isfinite(ref)
        if c != strong and at.any() and ref[at].sum() > 0:
            g[c] = p[at].sum() / ref[at].sum()
    g = np.clip(g, MIN_SITE_GAIN, None)
    # A lamp of a known colour (a red LED: R) lights its own sites most: gains relative to
    # those, at most 1 (a pattern that puts them elsewhere then equalises nothing: it fails).
    ref = g[COLOURS.index(lamp_colour)] if lamp_colour else g.max()
    return tuple(float(x) for x in np.clip(g / ref, MIN_SITE_GAIN, 1.0))


# Where a lamp is, on the linear mosaic: 2 x 2 sums above this fraction of the peak, grown by
# LAMP_GROW_PX. (On the mosaic, not on the equalised image: there a weak site's amplified read
# noise alone would cross it.)
LAMP_FRACTION = 0.02
LAMP_GROW_PX = 2


# Near the lamps, a weak site's equalised value within this many of its colour's noise sd of
# the background is noise, not lamp light: set to the background.
QUIET_SD = 3.0


# A colour is weak where its site gain is below this fraction of the strongest: its noise, once
# equalised, is amplified more than 2 x (on a grey sensor every colour reads alike: none is).
WEAK_SITE_GAIN = 0.5


def quiet_weak_sites(equalised, pattern: str, gains, near_lamps) -> np.ndarray:
    """The equalised mosaic (mosaic / site-gain map) with the weak sites' background noise
    removed: a site of a weak colour (gain below WEAK_SITE_GAIN of the strongest) is set to its
    colour's background (median away from the lamps) where it is away from them (near_lamps
    False), and, near them, where its value is within QUIET_SD of that colour's noise sd (RMS away from the lamps; not
    a MAD: near black most of a weak site's values are one quantised level) of it. Their read
    noise, amplified 1 / gain (33 x for B at 0.03), would otherwise dominate a small lamp's
    centroid and size (its second moments clip noise at 0: a bias) and the frame's noise; the
    lamp's own light above the gate keeps every site's value. Measured alternatives: no gate
    near the lamps gave sizes 3x further off; filling gated sites from the strong colour's
    neighbours lit the dark sites outside a sharp edge (twice the position error)."""
    img = np.asarray(equalised, dtype=np.float64)
    col = site_colours(pattern, img.shape)
    g = np.asarray(gains, dtype=np.float64)
    finite = np.isfinite(img)
    out = img.copy()
    for c in range(3):
        away = (col == c) & ~near_lamps & finite
        if g[c] >= WEAK_SITE_GAIN * g.max() or not away.any():
            continue  # (not weak: its noise is the sensor's, kept as it is)
        bg = np.median(img[away])
        sd = float(np.sqrt(np.mean((img[away] - bg) ** 2)))
        quiet = (col == c) & finite & (~near_lamps | (np.abs(img - bg) <= QUIET_SD * sd))
        out[quiet] = bg
    return out


@dataclass(frozen=True)
class PixelFormat:
    """How a frame's stored values relate to light: its tone curve, mosaic and site gains
    (None: measured on the frame, estimate_site_gains), and the white level normalising the
    curve (stored units, nan: 1)."""

    pixel_response: str = "linear"
    cfa_pattern: str = "none"
    site_gains: tuple | None = None
    lamp_colour: str = ""  # the colour measured gains are relative to ("": the brightest)
    white_level: float = math.nan

    @property
    def linear_grey(self) -> bool:
        return not is_encoded(self.pixel_response) and self.cfa_pattern == "none"


def pixel_format(meta, **override) -> PixelFormat:
    """A frame header's (frames.header.FrameMeta) pixel format, with `override`'s fields (what a
    model believes instead: diagnose) in place of the declared ones."""
    fields = {
        "pixel_response": meta.pixel_response,
        "cfa_pattern": meta.cfa_pattern,
        "white_level": meta.white_level,
    }
    return PixelFormat(**{**fields, **override})


@dataclass(frozen=True)
class SiteSampling:
    """A mosaic frame as the lamp fit sees it (estimate.lampfit): every site's own light, the
    linear mosaic divided by its site gain (equalised: the grey image of the lamp, no weak site
    quieted), and the site-gain map (H, W). A site of gain g reads g x the grey image with the
    sensor's noise, so its equalised value has variance var_sensor(g m) / g^2: a weak site
    carries little of the lamp's information, and is weighted by it, not set to a level."""

    equalised: np.ndarray  # (H, W) float32, +inf where clipped
    site_gain: np.ndarray  # (H, W) float32, each site's gain (MIN_SITE_GAIN at the least)
    # The stored linear value a clipped site holds (the declared white level; nan: none): a
    # bloomed lamp's fit predicts its sites up to it (estimate.lampfit_bloom.mosaic_bloomed).
    white_level: float = math.nan


def linear_frame(values, fmt: PixelFormat, saturation_level: float | None = None):
    """(linear grey light (H, W) float32, SiteSampling or None): linear_signal's image (for
    detection and moments: the weak sites' noise quieted) and, for a mosaic, the per-site
    sampling the lamp fit weighs by (None for a grey frame)."""
    stored = np.asarray(values)
    out = decode(stored, fmt.pixel_response, fmt.white_level)
    sites = None
    if fmt.cfa_pattern != "none":
        gains = fmt.site_gains or estimate_site_gains(out, fmt.cfa_pattern, fmt.lamp_colour)
        finite = np.where(np.isfinite(out), out, 0.0)
        near = lamp_neighbourhood(finite, fmt.cfa_pattern, LAMP_FRACTION, LAMP_GROW_PX)
        eq = equalise(out, fmt.cfa_pattern, gains)
        gain_map = site_gain_map(fmt.cfa_pattern, gains, eq.shape).astype(np.float32)
        out = quiet_weak_sites(eq, fmt.cfa_pattern, gains, near).astype(np.float32)
        sites = SiteSampling(eq.astype(np.float32), gain_map)
    if saturation_level is not None:
        clipped = stored >= saturation_level
        out = np.where(clipped, np.float32(np.inf), out)
        if sites is not None:
            sites = SiteSampling(
                np.where(clipped, np.float32(np.inf), sites.equalised),
                sites.site_gain,
                float(decode(np.array([fmt.white_level]), fmt.pixel_response, fmt.white_level)[0]),
            )
    return out, sites


def linear_signal(values, fmt: PixelFormat, saturation_level: float | None = None):
    """Stored values (H, W) -> linear grey light (H, W) float32 in stored units: the curve
    undone, then the mosaic divided by its site-gain map (gains measured here where fmt has
    none) and its weak sites' background noise quieted (quiet_weak_sites). Pixels at or above
    saturation_level (a stored value) become +inf: clipped, whatever the curve or the site made
    of them (estimate.detect counts +inf as saturated). The lamp fit's per-site view of the
    same frame: linear_frame."""
    return linear_frame(values, fmt, saturation_level)[0]


def linearize(values, meta, saturation_level: float | None = None):
    """linear_signal under what the frame header `meta` declares (values unchanged, no copy, for
    a linear grey frame: the default)."""
    fmt = pixel_format(meta)
    if fmt.linear_grey:
        return values
    return linear_signal(values, fmt, saturation_level)


def linearize_frame(values, meta, saturation_level: float | None = None):
    """linear_frame under what the frame header `meta` declares ((values, None) for a linear
    grey frame: no copy)."""
    fmt = pixel_format(meta)
    if fmt.linear_grey:
        return values, None
    return linear_frame(values, fmt, saturation_level)
