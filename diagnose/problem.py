"""The residuals of a model against measurements: Problem, diagnose's FitContext (effects.fitting).

Residual vector (each block divided by its declared noise, so chi^2 ~ dof for a right model):
  uv    centroid u, v of both lamps, px;   sigma^2 = floor_px^2 + noise^2 * var (estimate.detect)
  pos   estimator position error, m;       sigma = the uv sigma propagated through the solver
  size  sqrt(second moment) per axis, px;  sigma = size_floor_px
  flux  log(measured / predicted flux), the common scale profiled out;  sigma = flux_floor
  pixel_sd  photon transfer: one pixel's sd in the lamps' flat interiors and the background,
        radiance;                          sigma = sd / sqrt(2 pairs) (+) floor (+) 10 % of sd
Floors measured on the dataset itself (diagnose.noise.measured_noise: frame-to-frame scatter no
effect can make, times a model margin, within the constants calibrated on clean 360x240 renders
(64 spp, Noise(): centroid RMS 0.013-0.018 px, size 0.01 px, flux 1 %), docs/diagnose.md).
Fitting and scoring candidate effects on a Problem: diagnose.fit, diagnose.select.
"""

from __future__ import annotations

import copy
import pickle
import threading
from collections import OrderedDict

import numpy as np

from . import predict as P
from .data import Observations, remeasure
from .frame_model import frame_model
from .lamp_image import lamp_image
from .noise import Noise, measured_noise
from .pixel_formats import format_key

# Problem.evaluate keeps its last this many results (the effects' state as the key): a fit asks
# again for a point it has (a trial step clipped back to a bound, each candidate's base model;
# 16 % of a ranking's evaluations at 96 frames, issue 28). A few MB each at 960 frames.
EVALUATIONS_KEPT = 8

# The position sigma's floor, m (added in quadrature): a frame whose lamps' centroid sigmas do
# not move the estimate (a degenerate solve) still gets a finite weight; 0.1 mm is far below any
# position error a model misses.
POS_SIGMA_FLOOR_M = 1e-4

# Problem.evaluate may run in threads at once (diagnose._numeric.jacobian's columns): the kept
# results and the re-made measurements are read and changed under these (one for all Problems,
# so a Problem still pickles and copies); an evaluation itself writes nothing shared.
_KEPT_LOCK = threading.Lock()
_REMEASURE_LOCK = threading.Lock()


class Problem:
    """Observations + noise model; residuals of any list of effects (effects.fitting.FitContext:
    what an effect's fit hooks may use). noise: the floors, by default measured on obs about the
    base model (diagnose.noise.measured_noise); Noise() for the constants calibrated at 360 x 240.
    THREAD_SAFE: evaluate may be called from several threads at once (diagnose.fit)."""

    THREAD_SAFE = True

    def __init__(self, obs: Observations, noise: Noise | None = None, base_effects=()):
        self.obs = obs
        self.noise = noise if noise is not None else measured_noise(obs, base_effects)
        self.sig_uv = self._uv_sigma(obs)
        self.base = list(base_effects)
        self.sig_pos = self._pos_sigma()
        self.pos_offset = 0.0  # noise-only simulations subtract the model's own error here
        # Measurements re-made under a pixel format a model believes (FrameModel.pixels: a
        # tone curve, a mosaic), with their sigmas; only for obs measured from frame files.
        self.remeasured, self.frames_measured = {}, True
        self._kept = OrderedDict()  # (evaluate's last results)

    def _uv_sigma(self, obs):
        nz = np.nan_to_num(obs.noise)[:, None, None]
        return np.sqrt(self.noise.floor_px**2 + nz**2 * obs.var_uv)

    def _pos_sigma(self, obs=None, sig_uv=None):
        obs = self.obs if obs is None else obs
        sig_uv = self.sig_uv if sig_uv is None else sig_uv
        fm = frame_model(obs, self.base)
        e0 = P.estimate(obs, fm)["mid"]
        var = np.zeros_like(e0)
        for lamp in range(2):
            for a in range(2):
                uv = obs.uv.copy()
                uv[:, lamp, a] += sig_uv[:, lamp, a]
                var += (P.estimate(obs, fm, uv)["mid"] - e0) ** 2
        return np.sqrt(var + POS_SIGMA_FLOOR_M**2)

    def measured(self, pixels: dict) -> tuple:
        """(obs, sig_uv, sig_pos): the measurements as the frames declare their pixels ({}), or
        re-made under `pixels` (diagnose.data.remeasure; kept per pixel format). Observations
        not measured from frame files (a noise-only simulation) are what they are."""
        if not pixels or not self.frames_measured:
            return self.obs, self.sig_uv, self.sig_pos
        key = format_key(pixels)
        with _REMEASURE_LOCK:  # (made once: two threads asking for one format get the same)
            if key not in self.remeasured:
                obs = remeasure(self.obs, pixels)
                sig_uv = self._uv_sigma(obs)
                self.remeasured[key] = (obs, sig_uv, self._pos_sigma(obs, sig_uv))
            return self.remeasured[key]

    def evaluate(self, effects) -> dict:
        """The residuals of base-free `effects` (a list of Effects) against the measurements:
        each block whitened, "r" all of them, "chi2" its square; "pred", "est", "fm", "obs" what
        they came from. The same effects (by their pickled state) on the same measurements,
        sigmas and offsets give the result kept from before (EVALUATIONS_KEPT): the same
        numbers, the dict a fresh copy of it (its arrays shared: read them, do not write).
        Whatever changes self.obs in place evaluates through _evaluate (diagnose.reference_free:
        the trajectories applied to obs)."""
        try:
            key = pickle.dumps(list(effects), protocol=pickle.HIGHEST_PROTOCOL)
        except Exception:  # (an effect that does not pickle: evaluated every time)
            return self._evaluate(effects)
        state = (self.obs, self.noise, self.sig_uv, self.sig_pos, self.pos_offset)
        with _KEPT_LOCK:
            kept = self._kept.get(key)
            if kept is not None and all(a is b for a, b in zip(kept[0], state)):
                self._kept.move_to_end(key)
                return dict(kept[1])
        out = self._evaluate(effects)  # (outside the lock: evaluations run at once)
        with _KEPT_LOCK:
            self._kept[key] = (state, out)
            if len(self._kept) > EVALUATIONS_KEPT:
                self._kept.popitem(last=False)
        return dict(out)

    def __getstate__(self):  # (sent to a Dask worker without the results kept)
        return {**self.__dict__, "_kept": OrderedDict()}

    def _evaluate(self, effects) -> dict:
        fm = frame_model(self.obs, effects)
        obs, sig_uv, sig_pos = self.measured(fm.pixels)
        if obs is not self.obs:
            fm = frame_model(obs, effects)
        pr = P.predict(obs, fm)
        est = P.estimate(obs, fm, motion=pr["motion"])
        out = {
            "obs": obs,  # (the measurements scored: re-made where fm.pixels says so)
            "pred": pr,
            "est": est,
            "fm": fm,
            "uv": (obs.uv - pr["uv"]) / sig_uv,
            "pos": (est["err"] - self.pos_offset) / sig_pos,
            "size": (np.sqrt(obs.m2) - pr["size"]) / self.noise.size_floor_px,
            "flux": self.flux_residual(obs.flux, pr["flux"]) / self.noise.flux_floor,
            # (before the common scale is profiled out: diagnose.nuisance_jacobian's blocks)
            "flux_uncentred": self.log_flux_ratio(obs.flux, pr["flux"]) / self.noise.flux_floor,
        }
        out["pixel_sd"] = self._pixel_sd_residual(obs, pr["pixel_sd"])
        out["r"] = np.concatenate([out[b].ravel() for b in self.noise.blocks])
        with np.errstate(over="ignore"):  # (an absurd trial's chi^2 is inf: rejected)
            out["chi2"] = float(out["r"] @ out["r"])
        return out

    @staticmethod
    def flux_residual(measured, predicted):
        """log(measured / predicted flux) with the dataset's common log scale profiled out: no
        model knows a lamp's brightness in a camera's units (radiance x exposure x gain, DN for a
        real camera) to a percent, only how it changes from lamp to lamp and frame to frame."""
        lf = Problem.log_flux_ratio(measured, predicted)
        return lf - lf.mean()

    @staticmethod
    def log_flux_ratio(measured, predicted):
        """log(measured / predicted flux), the scale not profiled out."""
        return np.log(np.maximum(measured, 1e-30) / predicted)

    def lamp_image(self, fm, v_px, r_px, motion=None, n_sub=None, moments: bool = False):
        """diagnose.lamp_image.lamp_image on these observations (FitContext.lamp_image)."""
        return lamp_image(self.obs, fm, v_px, r_px, motion, n_sub, moments)

    def time_span_s(self, track: int | None = None) -> float:
        """Last minus first frame time (s, vehicle clock), of the recording or of one track."""
        t = (
            self.obs.t_log_s
            if track is None
            else self.obs.t_log_s[np.asarray(self.obs.track) == track]
        )
        return float(np.ptp(t))

    def pixel_sd_sigma(self, obs, sd_pred):
        """sigma of a measured pixel sd: from n pairs (sd / sqrt(2 n)), the floor and the
        relative uncertainty of what the spread measures."""
        floor = self.noise.pixel_sd_floor * obs.radiance
        sd = np.maximum(np.nan_to_num(obs.ptc_sd), sd_pred)
        return np.sqrt(
            floor**2
            + sd_pred**2 / (2.0 * np.maximum(obs.ptc_n, 1))
            + (self.noise.pixel_sd_rel * sd) ** 2
        )

    def _pixel_sd_residual(self, obs, sd_pred):
        """Photon transfer: measured minus predicted pixel sd; 0 where too few pairs."""
        ok = np.isfinite(obs.ptc_sd)
        r = (np.where(ok, obs.ptc_sd, 0.0) - sd_pred) / self.pixel_sd_sigma(obs, sd_pred)
        return np.where(ok, r, 0.0)

    def with_obs(self, obs):
        q = copy.copy(self)
        q.obs = obs
        q.remeasured, q.frames_measured = {}, False
        q._kept = OrderedDict()
        return q
