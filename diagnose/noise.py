"""Noise floors of a dataset's residual blocks, measured from the dataset itself.

The floors (Noise) are the part of each measurement's sigma that the detector's own pixel-noise
propagation (estimate.detect's var_uv x background noise^2) does not cover: the renderer's
Monte Carlo noise, pixel locking of a few-pixel lamp, a real camera's shimmer. They scale with
the resolution (a 3600 x 2400 lamp is 10 x wider than a 360 x 240 one and its centroid scatter
far smaller), so a constant calibrated at one resolution hides effects at another.

Measured (measured_noise) from scatter no physical effect of the library can make:
  * second differences along a track (frames in time order, any spacing: weights that cancel a
    constant and a straight line in time): a smooth residual, whatever effect it comes from
    (a clock offset, a lens, a braking target), cancels; frame-to-frame scatter does not;
  * of the right-minus-left lamp difference: whatever moves both lamps alike (an attitude or
    timing error, camera vibration, flicker bands on the rows both lamps share) cancels; each
    lamp's own scatter (its sub-pixel phase, its sampling noise) does not.
  The scatter is the MAD of those combinations (each scaled to unit variance for independent
  noise, 1.4826 MAD = sd for a normal) over the tracks, lamp axes and the frame triples whose
  lamps move least in the image (lamp_difference_scatter), divided by sqrt(2) for one lamp; the
  centroid's share that the detector's pixel noise already accounts for is taken out
  (quadrature).
The floor is MARGIN x that scatter (a MAD of 4-32 combinations is uncertain by 15-40 %: a
floor read low makes a clean dataset fail, one read high only costs sensitivity), and for the
centroid PREDICTOR_PX in quadrature on top. It was the predictor's own smooth error against
the renderer on fast lamps (0.012 px RMS at 3600 x 2400, to 0.045 px), which the differences
cancel as they cancel an effect; that is fixed (diagnose.predict.track_moments: 3e-4 px centroid,
1e-3 px size against the exact rolling-shutter image, docs/diagnose.md, 2026-12-17). What is
left of a clean 3600 x 2400 residual is the render's sampling noise, 0.0059 px (u) and
0.0036 px (v) per lamp and frame at 64 spp against that reference, which the scatter of a few
frames reads low (0.0014 and 0.0038 px for two seeds of one 4-frame track): the two terms stay
as the floors' allowance for that, until the scatter is better conditioned. The flux residual's
RMS is at its scatter.
Units: centroid and size floors in px (size: sqrt of the second moment per axis), flux floor in
natural-log units (0.01 = 1 %). Each floor is at least its lower bound (*_MIN: below what the
model's prediction is computed to, so a noise-free render does not give zero floors and
infinite chi^2), and at most the constant calibrated on 360 x 240 renders (Noise defaults,
CONSTANT): a dataset's scatter can only make the test stricter than that calibration, never
laxer (a frame-to-frame effect the differences cannot cancel must not widen the floors it is
tested against). A block with fewer than MIN_SAMPLES combinations (tracks of under three
frames) keeps its constant, said in the source.
A declared lossy codec (the headers' codec, Observations.codec): its centroid, size and flux
noise for the lamps' median radius and level, stored through the headers' pixel response
(diagnose.codec; the moments this package's diagnosis measures; its mean widening of the lamps
and a lamp interior's pixel spread go into the model, diagnose.codec.codec_model) is added in
quadrature to the floors, above their
cap: it is the frames' own noise, not an allowance, and a still lamp keeps its block phase, so
the second differences cancel most of it and the scatter cannot read it.
The pixel-spread floor (photon transfer) stays a constant: it bounds a noise-free render's
spread in a "flat" lamp interior (glow gradients), and measuring it from the spread would
absorb the sensor noise it is there to find.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from . import predict as P
from .codec import codec_floors
from .frame_model import frame_model


@dataclass
class Noise:
    floor_px: float = 0.02
    size_floor_px: float = 0.035
    flux_floor: float = 0.03
    # One pixel's spread, as a fraction of the lamp radiance: a noise-free render's flat lamp
    # interior and dark background spread by < 1e-4 (glow gradients); 3e-4 leaves room for them.
    pixel_sd_floor: float = 3e-4
    # ... and relative to the spread itself: what else spreads the pixels of a "flat" interior
    # (edge pixels that a 2-4 px lamp, or a centroid pulled toward lit rows by flicker, lets
    # in) is known to about 10 %.
    pixel_sd_rel: float = 0.1
    blocks: tuple = ("uv", "pos", "size", "flux", "pixel_sd")
    # Where the floors came from ("constant ..." or "measured ..."), and what was measured.
    source: str = "constant (calibrated on 360 x 240 renders)"
    measured: dict = field(default_factory=dict)

    def describe(self) -> dict:
        """The floors, their units and origin (diagnosis.json's summary.noise_floors)."""
        return {
            "centroid_px": self.floor_px,
            "size_px": self.size_floor_px,
            "flux_log": self.flux_floor,
            "pixel_sd_per_radiance": self.pixel_sd_floor,
            "source": self.source,
            "measured": dict(self.measured),
        }

    @classmethod
    def described(cls, floors: dict) -> "Noise":
        """The Noise that describe() wrote (diagnosis.json's summary.noise_floors), back: the
        floors and their origin; what describe() does not write keeps its default."""
        return replace(
            cls(),
            floor_px=floors["centroid_px"],
            size_floor_px=floors["size_px"],
            flux_floor=floors["flux_log"],
            pixel_sd_floor=floors["pixel_sd_per_radiance"],
            source=floors["source"],
            measured=dict(floors["measured"]),
        )

    def text(self) -> str:
        return (
            f"noise floors: centroid {self.floor_px:.3g} px, size {self.size_floor_px:.3g} px, "
            f"flux {100 * self.flux_floor:.3g} % ({self.source})"
        )


CONSTANT = Noise()
# Lower bounds: the predictor's rolling-shutter fixed point and undistortion converge to
# < 1e-4 px; a clean 3600 x 2400 render scatters by ~1e-3 px (docs/diagnose.md).
FLOOR_MIN_PX = 5e-4
SIZE_FLOOR_MIN_PX = 5e-4
FLUX_FLOOR_MIN = 1e-3
# Combinations a floor needs (MAD of 4 normal samples: about +-40 %); fewer: the constant.
MIN_SAMPLES = 4
MARGIN = 2.5
# (module docstring: no longer the predictor's error but the sampling noise a few frames'
# scatter under-reads: 0.005 px per frame at 3600 x 2400, 64 spp)
PREDICTOR_PX = 0.01
# ... and for the size (sqrt second moment): a clean 3600 x 2400 render's size residual RMS is
# 0.0017 px (8 m track; 0.0046 px before the predictor's fix), its scatter 0.0011-0.0052 px.
PREDICTOR_SIZE_PX = 0.005


def second_differences(t: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Unit-variance second differences of x (n, ...) sampled at increasing times t (n,): for
    each consecutive triple, c0 x0 + c1 x1 + c2 x2 with c = (t2 - t1, -(t2 - t0), t1 - t0) (zero
    on a constant and on a straight line in t) divided by |c|. Returns (n - 2, ...)."""
    a, b = t[2:] - t[1:-1], t[1:-1] - t[:-2]
    c = np.stack([a, -(a + b), b])  # (3, n - 2)
    c = c / np.linalg.norm(c, axis=0)
    c = c.reshape(c.shape + (1,) * (x.ndim - 1))
    return c[0] * x[:-2] + c[1] * x[1:-1] + c[2] * x[2:]


def robust_sd(x: np.ndarray) -> float:
    x = np.asarray(x, dtype=float).ravel()
    x = x[np.isfinite(x)]
    return float(1.4826 * np.median(np.abs(x - np.median(x)))) if x.size else float("nan")


def lamp_difference_scatter(obs, residual: np.ndarray) -> tuple[float, int]:
    """One lamp's frame-to-frame scatter of a per-lamp residual (N, 2 lamps, ...): robust sd of
    the second differences along each track of right minus left, / sqrt(2), over the frame
    triples whose lamps move least in the image (at most the median step, at least
    MIN_SAMPLES combinations): an effect fixed to the image (a lens, vignetting) is smooth in
    the image position, so what it leaves in a second difference grows as the step squared.
    Returns (sd, number of combinations used)."""
    d = residual[:, 1] - residual[:, 0]
    combos, steps = [], []
    for k in np.unique(obs.track):
        idx = np.flatnonzero(obs.track == k)
        idx = idx[np.argsort(obs.t_log_s[idx])]
        if idx.size >= 3 and np.all(np.diff(obs.t_log_s[idx]) > 0):
            c = second_differences(obs.t_log_s[idx], d[idx]).reshape(idx.size - 2, -1)
            move = np.abs(np.diff(obs.uv[idx], axis=0)).reshape(idx.size - 1, -1).max(axis=1)
            combos.append(c)
            steps.append(np.repeat(np.maximum(move[:-1], move[1:])[:, None], c.shape[1], axis=1))
    if not combos:
        return float("nan"), 0
    D, S = np.concatenate(combos).ravel(), np.concatenate(steps).ravel()
    ok = np.isfinite(D)
    D, S = D[ok], S[ok]
    if not D.size:
        return float("nan"), 0
    keep = np.argsort(S, kind="stable")[: max(MIN_SAMPLES, int(np.sum(S <= np.median(S))))]
    return robust_sd(D[keep]) / np.sqrt(2.0), int(keep.size)


def measured_noise(obs, base_effects=(), default: Noise = CONSTANT) -> Noise:
    """Noise with the centroid, size and flux floors measured from obs (module docstring),
    the residuals taken about the base model's prediction (its smooth errors cancel anyway)."""
    fm = frame_model(obs, list(base_effects))
    pr = P.predict(obs, fm)
    # Centroid: less the detector's own propagated pixel noise (already in the sigma).
    sd_uv, n_uv = lamp_difference_scatter(obs, obs.uv - pr["uv"])
    pix = (
        float(np.median(np.nan_to_num(obs.noise)[:, None, None] ** 2 * obs.var_uv))
        if obs.n
        else 0.0
    )
    sd_uv = float(np.sqrt(max(sd_uv**2 - pix, 0.0))) if np.isfinite(sd_uv) else sd_uv
    sd_size, n_size = lamp_difference_scatter(obs, np.sqrt(obs.m2) - pr["size"])
    sd_flux, n_flux = lamp_difference_scatter(obs, np.log(np.maximum(obs.flux, 1e-30) / pr["flux"]))
    measured = {
        "centroid_px": sd_uv,
        "size_px": sd_size,
        "flux_log": sd_flux,
        "pixel_noise_centroid_px": float(np.sqrt(pix)),
        "combinations": {"centroid": n_uv, "size": n_size, "flux": n_flux},
        "margin": MARGIN,
        "predictor_px": PREDICTOR_PX,
        "predictor_size_px": PREDICTOR_SIZE_PX,
    }
    floors, kept = {}, []
    for key, sd, n, lo, model, name in (
        ("floor_px", sd_uv, n_uv, FLOOR_MIN_PX, PREDICTOR_PX, "centroid"),
        ("size_floor_px", sd_size, n_size, SIZE_FLOOR_MIN_PX, PREDICTOR_SIZE_PX, "size"),
        ("flux_floor", sd_flux, n_flux, FLUX_FLOOR_MIN, 0.0, "flux"),
    ):
        hi = getattr(default, key)
        if n < MIN_SAMPLES or not np.isfinite(sd):
            floors[key] = hi
            kept.append(name)
        else:
            floors[key] = float(np.clip(np.hypot(MARGIN * sd, model), lo, hi))
    source = (
        f"measured: {MARGIN:g} x the robust scatter of second differences along "
        f"{len(np.unique(obs.track))} track(s) of the right-left lamp residual (centroid: "
        f"(+) {PREDICTOR_PX:g} px, size (+) {PREDICTOR_SIZE_PX:g} px: for noise a few frames' "
        f"scatter under-reads), within "
        f"[{FLOOR_MIN_PX:g}, {default.floor_px:g}] px (centroid), [{SIZE_FLOOR_MIN_PX:g}, "
        f"{default.size_floor_px:g}] px (size), [{FLUX_FLOOR_MIN:g}, {default.flux_floor:g}] (flux)"
    )
    if kept:
        source += (
            f"; {', '.join(kept)}: constant, too few frame triples along the tracks "
            f"(< {MIN_SAMPLES} combinations)"
        )
    codec = codec_floors(obs)
    if codec is not None:
        floors["floor_px"] = float(np.hypot(floors["floor_px"], codec["centroid_px"]))
        floors["size_floor_px"] = float(np.hypot(floors["size_floor_px"], codec["size_px"]))
        floors["flux_floor"] = float(np.hypot(floors["flux_floor"], codec["flux_log"]))
        measured["codec"] = codec
        source += (
            f"; (+) the declared codec {obs.codec}'s noise: centroid {codec['centroid_px']:.3g} px,"
            f" size {codec['size_px']:.3g} px, flux {100 * codec['flux_log']:.3g} %"
        )
    return replace(default, **floors, measured=measured, source=source)
