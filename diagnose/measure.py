"""What diagnose measures in one frame file, and the cache that keeps it between runs.

measure_image: both lamps' detection (estimate.detect) with intensity-weighted centroids (u, v)
px, flux, per-axis second moments (px^2) of the background-subtracted blob, centroid variance
factors, background noise, per-row weights and photon-transfer points (pixel spread in the lamps'
flat interiors and the dark background: what sensor noise changes). MeasurementCache keeps those
per frame file, so that rerunning diagnose on a dataset skips reading and measuring its frames.
Gathering them into a dataset's Observations: diagnose.data.load.
"""

from __future__ import annotations

import hashlib
import os
import pickle
import sys
from functools import partial
from pathlib import Path

import numpy as np

from frames.atomic import atomic_path
from frames.errors import DatasetError
from frames.exr import read_signal
from frames.response import linear_frame, pixel_format
from frames.sensor import saturation_threshold
from scenes.coordinates import R_world_camera

from .clipped_lamps import fitted_flux_and_moments, moment_window, window_moments


def _moments(img, blob, bg, grow=3):
    X0, Y0, X1, Y1 = moment_window(blob, img.shape, grow)
    # (not clipped at 0: zero-mean read noise in the window's tails, clipped, is a positive
    # second moment, +0.06 px^2 in a 41 px window: a blur on a null recording, issue 27)
    return window_moments(img[Y0:Y1, X0:X1].astype(np.float64) - bg, X0, Y0)


def _pair_spread(img, mask, robust=False):
    """(mean level, sd of one pixel, pairs) from horizontally adjacent pixel pairs both in mask:
    var(a - b) / 2 is one pixel's variance where both share a mean (same row: same exposure
    window, so flicker stripes cancel). robust: pairs whose difference is beyond 4 sd of the
    median |a - b| (Gaussian: 0.6745 sd) are left out, so that the few pairs that straddle a
    lamp's edge do not count (4 sd cuts 6e-5 of Gaussian pairs); not near black, where
    quantisation makes most differences 0."""
    both = mask[:, 1:] & mask[:, :-1]
    n = int(both.sum())
    if n < PTC_MIN_PAIRS:
        return np.nan, np.nan, n
    a = img[:, 1:][both].astype(np.float64)
    b = img[:, :-1][both].astype(np.float64)
    d = a - b
    if robust:
        d = d[np.abs(d) <= 4 * np.median(np.abs(d)) / 0.6745]
    return float((a + b).mean() / 2), float(np.sqrt((d * d).mean() / 2)), n


PTC_MIN_PAIRS = 4


def photon_transfer(img, det, bg, lamps) -> tuple[list, list, list]:
    """Photon-transfer points of one frame, [left lamp, right lamp, background]: each lamp's
    flat interior (pixels wholly inside the disk after blur: radius from the measured lamp
    separation, at most the lamp's own along u, blur from the measured second moments beyond a
    sharp disk's r^2/4 + 1/12) and the dark background (outside grown lamp boxes, below 5 % of
    the dimmer lamp's peak)."""
    H, W = img.shape
    r_sep = abs(det.right.u - det.left.u) * lamps.diameter_m / 2 / lamps.separation_m
    pts = []
    bgmask = np.ones((H, W), dtype=bool)
    for b in (det.left, det.right):
        mu, mv = _moments(img, b, bg)
        # The separation gives the radius only for the declared lamps: a truck's 1.6 m pair
        # declared 1.0 m made it 1.6x the disk's, its "interior" took the edge pixels and
        # the photon transfer read a spread of 0.2 x the radiance (chi2/dof 9.7 after
        # lamp_geometry). Along u (blur, motion and the rolling shutter's shear only widen
        # it; flicker's lit rows narrow it: a smaller interior) the lamp's own moment bounds
        # the disk's radius: r^2/4 + 1/12 <= mu.
        r = min(r_sep, 2.0 * np.sqrt(max(mu - 1 / 12, 0.0)))
        blur = np.sqrt(max(mu - r * r / 4 - 1 / 12, mv - r * r / 4 - 1 / 12, 0.0))
        ri = max(r - 0.75 - 2 * blur, 0.0)
        x0, y0, w, h = b.bbox
        X0, Y0 = max(0, x0), max(0, y0)
        vv, uu = np.mgrid[Y0 : min(H, y0 + h), X0 : min(W, x0 + w)] + 0.5
        # (the centroid sits off the disk's centre under flicker: the robust spread ignores
        # the edge pixels that lets in)
        pts.append(
            _pair_spread(
                img[Y0 : Y0 + vv.shape[0], X0 : X0 + vv.shape[1]],
                (uu - b.u) ** 2 + (vv - b.v) ** 2 < ri * ri,
                robust=True,
            )
        )
        g = int(max(4, 2 * r))
        bgmask[max(0, y0 - g) : y0 + h + g, max(0, x0 - g) : x0 + w + g] = False
    bgmask &= img < bg + 0.05 * min(det.left.peak, det.right.peak)
    pts.append(_pair_spread(img, bgmask))
    return [p[0] for p in pts], [p[1] for p in pts], [p[2] for p in pts]


IMAGE_MEASUREMENTS = (
    "uv",
    "flux",
    "m2",
    "var",
    "noise",
    "rows",
    "ptc_level",
    "ptc_sd",
    "ptc_n",
    "saturated",  # (bool: the lamps clipped, measured by their fit: "saturated_fitted")
)


def measure_image(path: Path, lamps, pixels: dict | None = None) -> dict:
    """What diagnose measures in one frame file: its header ("meta") and, when both lamps are
    usable, IMAGE_MEASUREMENTS (centroids, flux, second moments, centroid variance factors,
    background noise, per-row weights, photon-transfer points, whether the lamps clipped);
    else {"dropped": reason}. A mosaic's saturated lamps are measured by their per-site fit,
    the clipped sites censored (fitted_flux_and_moments), where estimate.detect accepts it
    ("saturated_fitted"); a grey frame's are dropped. The stored values are first made linear
    grey light as the header declares (frames.response: tone curve undone, mosaic divided by
    its site gains), or as `pixels` (PixelFormat fields: what a model believes instead) says."""
    from estimate.codec import codec_of
    from estimate.detect import detect_lamps  # (imports cv2: only where frames are measured)
    from estimate.lamp_model import smear_per_skew_of
    from estimate.pairing import geometry_of

    try:
        meta, signal = read_signal(path)
    except DatasetError as e:
        return {"dropped": f"unreadable: {e}"}
    # Lamps at the declared white level are flagged ("saturated"): on a mosaic fitted site by
    # site, the clipped sites censored, and kept where the fit is sound ("saturated_fitted");
    # else (a grey frame: no fit here) dropped, counted. Among other lights the pair is chosen
    # by its geometry for a level camera (the attitude is not part of a cached measurement),
    # an "ambiguous" frame dropped, counted.
    saturation_level = saturation_threshold(meta.white_level)
    fmt = pixel_format(meta, **(pixels or {}))
    geometry = geometry_of(meta, R_world_camera(0.0, 0.0, 0.0), lamps)
    sites = None
    if not fmt.linear_grey:  # (clipped pixels become +inf: saturated whatever the curve)
        (signal, sites), saturation_level = linear_frame(signal, fmt, saturation_level), None
    detect = partial(
        detect_lamps,
        signal,
        lamp_size_ratio=lamps.diameter_m / lamps.separation_m,
        saturation_level=saturation_level,
        geometry=geometry,
        # (a mosaic: weak-site specks and other colours' lights left out before pairing; with
        # them in, the geometric choice found no pair in one frame in four of a Bayer render)
        sites=sites,
        codec=codec_of(meta),  # (a declared codec's ringing left out: estimate.codec)
        # (a mosaic's centres from the per-site fit: site_centre)
        fit_max_radius_px=0.0 if sites is None else SITE_FIT_MAX_RADIUS_PX,
        smear_per_skew=smear_per_skew_of(meta),
    )
    det = settled_detection(detect)
    if det.status == "saturated_fitted" and sites is None:
        return {"meta": meta, "dropped": f"saturated: {det.reason}"}  # (grey: not fitted here)
    if not det.usable:  # (a clipped lamp the fit refused: "saturated", its reason)
        return {"meta": meta, "dropped": f"{det.status}: {det.reason}"}
    bl = (det.left, det.right)
    saturated = det.status == "saturated_fitted"
    if saturated:
        # A mosaic's clipped lamps, kept under estimate.detect's acceptance (`v2v evaluate`'s:
        # both fits converged, none refused, >= 8 unclipped lit pixels each): centres and
        # variances from the per-site fit (site_centre), flux and size from the fitted lamp
        # drawn unclipped, no photon-transfer point inside a clipped core (+inf there).
        flux, m2 = zip(*(fitted_flux_and_moments(b, signal.shape) for b in bl))
        if not (np.isfinite(m2).all() and min(flux) > 0):  # (one bad frame, not the batch)
            why = f"flux {flux}, second moments {m2}: no fitted light in the moments' window"
            return {"meta": meta, "dropped": f"saturated: {det.reason}; {why}"}
        with np.errstate(invalid="ignore"):
            lvl, sd, npair = photon_transfer(signal, det, det.background, lamps)
        lvl, sd, npair = [np.nan, np.nan, lvl[2]], [np.nan, np.nan, sd[2]], [0, 0, npair[2]]
    else:
        lvl, sd, npair = photon_transfer(signal, det, det.background, lamps)
        flux = [b.flux for b in bl]
        m2 = [_moments(signal, b, det.background) for b in bl]
    return {
        "meta": meta,
        "uv": [site_centre(b)[0] for b in bl],
        "flux": list(flux),
        "m2": list(m2),
        "var": [site_centre(b, det.noise)[1] for b in bl],
        "noise": det.noise,
        "rows": [(b.rows, b.row_w) for b in bl],
        "ptc_level": lvl,
        "ptc_sd": sd,
        "ptc_n": npair,
        "saturated": saturated,
    }


def site_centre(blob, noise: float = 1.0) -> tuple:
    """A lamp's centre ([u, v] px) and its centroid variance factors ([var_u, var_v] per unit
    pixel noise: estimate.detect's): the per-site fit's (estimate.lampfit, blob.fit: a mosaic's
    every site weighed by its own gain) where it converged, else the blob's moments. On a mosaic
    the moments of the grey image (its weak sites quieted: frames.response.quiet_weak_sites)
    keep the gate's bias and the weak sites' amplified noise near the lamp: on the small
    preset's 32 RGGB frames (tools/mosaic_costs.py) diagnose's position error was 1.49x a grey
    sensor's with them, 0.93x with the fit (its noise scaled: site_fit_noise). The fit's
    centre carries no pixelisation bias, which diagnose's prediction (diagnose.lamp_image: the
    lamp's own centroid) does not model either; noise: the frame's background noise, the unit
    of the variance factors."""
    f = blob.fit
    if f is None or not f.converged or not (noise > 0):
        return [blob.u, blob.v], [blob.var_u, blob.var_v]
    return [f.u, f.v], [f.var_u / noise**2, f.var_v / noise**2]


# A mosaic's lamps up to this radius (px) get the per-site fit (site_centre); larger ones keep
# the moments (a lamp fit's window grows as r^2).
SITE_FIT_MAX_RADIUS_PX = 64.0


# Lamp fits after the first on a mosaic whose noise is scaled to the fit's residuals (each
# pass's residuals are the last fit's: a fit held near skew 0 by too strong priors misfits the
# pixels, and its residuals overstate the noise), and the change in scale that ends them.
SITE_NOISE_PASSES = 2
SITE_NOISE_SETTLED = 0.1


def settled_detection(detect):
    """detect() (estimate.detect.detect_lamps with its frame and settings bound), then again
    under site_fit_noise's scaled model while that changes (at most SITE_NOISE_PASSES more):
    a grey frame's or a mosaic's with its noise measured is the first."""
    det = detect()
    for _ in range(SITE_NOISE_PASSES):
        if (noise := site_fit_noise(det)) is None:
            break
        det = detect(pixel_noise=noise)
    return det


def site_fit_noise(det):
    """A mosaic frame's noise model for its next lamp fit (estimate.detect's pixel_noise), or
    None to keep the last: where no background noise was measured (a sensor without a
    pedestal: its dark sites read 0, their MAD is 0) the fit weighs its sites by a relative
    shot-noise model (estimate.frame_fit.relative_shot_noise, 1 at the lamps' peak); its scale
    from the lamps' residuals (estimate.frame_fit.residual_scale), None once it changes by less
    than SITE_NOISE_SETTLED. Unscaled, the fit's absolute priors (size, skew) outweighed the
    pixels: a 30 m/s lamp at 8 m held near skew 0, its v 0.3 px off, diagnose's position error
    1.12x a grey sensor's on the small preset's 32 RGGB frames; scaled, 0.9x
    (tools/mosaic_costs.py). (`v2v evaluate`'s fit keeps the relative model: its row timing
    answers the once-scaled fit worse, 2.1x -> 3.9x the compensated error.)"""
    from estimate.frame_fit import residual_scale
    from estimate.pixel_noise import PixelNoise

    n = det.pixel_noise
    fits = [b.fit for b in (det.left, det.right) if b is not None]
    if n is None or not n.source.startswith("relative") or len(fits) < 2 or None in fits:
        return None
    scale = residual_scale(fits)
    if scale is None or abs(scale - 1.0) < SITE_NOISE_SETTLED:
        return None
    source = n.source.split(", scaled")[0] + ", scaled to the lamp fits' residuals"
    return PixelNoise(n.read_var * scale, n.shot_per_unit * scale, source=source)


# The code measure_image runs: a change to any of these files makes every cached measurement stale.
_MEASURING_MODULES = (
    "diagnose/measure.py",
    "diagnose/clipped_lamps.py",
    "estimate/detect.py",
    "estimate/pairing.py",
    "estimate/site_colour.py",
    "frames/exr.py",
    "frames/signal_stats.py",
    "frames/sensor.py",
    "frames/response.py",
    "estimate/frame_fit.py",  # (a mosaic's centres: the per-site lamp fit)
    "estimate/lampfit.py",
    "estimate/lampfit_core.py",
    "estimate/lampfit_bloom.py",
    "estimate/lampfit_clipped.py",
    "estimate/row_response.py",
    "estimate/lamp_model.py",
    "estimate/pixel_noise.py",
)


# Fewer frames to measure than this are measured in this process, one by one.
PARALLEL_MIN = 64
# Modules whose thread pools a forked child cannot use (they hang in it): once loaded here,
# frames are measured in this process.
FORK_UNSAFE = {"OpenEXR", "cv2"}


class MeasurementCache:
    """measure_image's results per frame file, kept between diagnose runs on a dataset (the
    loop "add an effect, rerun" then skips reading and measuring every frame). A frame is
    measured again when its file's size or modification time, the lamps' geometry or the
    measuring code changed. Stored atomically under $V2V_CACHE_DIR (default ~/.cache/v2v),
    one pickle per dataset folder; V2V_CACHE_DIR=off turns it off."""

    def __init__(self, root: Path, lamps):
        self.lamps = lamps
        where = os.environ.get("V2V_CACHE_DIR", str(Path.home() / ".cache" / "v2v"))
        self.path = (
            None
            if where == "off"
            else Path(where)
            / "diagnose"
            / (hashlib.sha256(str(Path(root).resolve()).encode()).hexdigest()[:20] + ".pkl")
        )
        code = hashlib.sha256()
        base = Path(__file__).resolve().parents[1]
        for m in _MEASURING_MODULES:
            code.update((base / m).read_bytes())
        self.stamp = (code.hexdigest(), float(lamps.diameter_m), float(lamps.separation_m))
        self.entries, self.changed = {}, False
        self.measured = 0  # frames read and measured now (not answered from the cache)
        if self.path is not None and self.path.is_file():
            try:
                stored = pickle.loads(self.path.read_bytes())
                if stored.get("stamp") == self.stamp:
                    self.entries = stored["entries"]
            except Exception:  # a damaged cache is only a slower run
                self.entries = {}

    @staticmethod
    def _key(path: Path):
        try:
            st = Path(path).stat()
            return (st.st_size, st.st_mtime_ns)
        except OSError:
            return None

    def _hit(self, fid: str, key):
        hit = self.entries.get(fid)
        return hit[1] if key is not None and hit is not None and hit[0] == key else None

    def _store(self, fid: str, key, got: dict) -> dict:
        self.measured += 1
        if key is not None:
            self.entries[fid], self.changed = (key, got), True
        return got

    def measure(self, fid: str, path: Path) -> dict:
        key = self._key(path)
        hit = self._hit(fid, key)
        return hit if hit is not None else self._store(fid, key, measure_image(path, self.lamps))

    def prefetch(self, frames: dict, workers: int) -> None:
        """Measure the frames {fid: path} the cache cannot answer for in `workers` forked
        processes, when there are at least PARALLEL_MIN of them and this process has not loaded
        OpenEXR or OpenCV yet (a forked child cannot use the thread pools of a parent that
        has: diagnose.parallel; otherwise they are measured one by one here, as before). Each
        child reads one frame at a time and sends back only its measurements, so frames are
        never all in memory."""
        todo = [(f, p, self._key(p)) for f, p in frames.items()]
        todo = [(f, p, k) for f, p, k in todo if self._hit(f, k) is None]
        if workers <= 1 or len(todo) < PARALLEL_MIN or FORK_UNSAFE & set(sys.modules):
            return
        from .parallel import fork_map

        got = fork_map(measure_image, [(p, self.lamps) for _, p, _ in todo], workers)
        for (f, _, k), g in zip(todo, got):
            self._store(f, k, g)

    def save(self) -> None:
        if self.path is None or not self.changed:
            return
        try:
            with atomic_path(self.path) as tmp:
                tmp.write_bytes(pickle.dumps({"stamp": self.stamp, "entries": self.entries}))
        except OSError:  # a read-only home: no cache, same results
            pass
