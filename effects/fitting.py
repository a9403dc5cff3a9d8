"""What diagnose offers an effect's model side, and what the effect's fit hooks return.

An effect's fit hooks (effects.base.Effect: fit_starts, fit_steps, with_values, profile) are
given a FitContext: the observations and the model evaluated on them, through this small
interface only. An effect file (in effects/library or a user's file on V2V_EFFECTS_PATH)
needs nothing from diagnose/ beyond this module; diagnose.problem.Problem implements it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol, Sequence, runtime_checkable

if TYPE_CHECKING:  # annotations only: the CLIs import effects for EffectError, --help stays instant
    import numpy as np


@runtime_checkable
class FitContext(Protocol):
    """The data an effect is fitted to, and the model's prediction of them.

    obs        the observations (diagnose.data.Observations): per frame (N,) track, t_log_s
               (vehicle-clock frame times, s), exposure_s, line_time_s, K (N, 4: fx, fy, cx,
               cy px), uv (N, 2 lamps, 2) measured centroids px, flux (N, 2), m2 (N, 2, 2)
               second moments px^2, and cfg (the nominal scenes.config.DatasetConfig)
    noise      the residuals' noise floors: floor_px (centroid, px), size_floor_px (px),
               flux_floor (natural-log units), pixel_sd_floor, pixel_sd_rel, blocks (the
               residual blocks scored, in order)
    sig_uv     (N, 2, 2) each measured centroid's sigma, px
    sig_pos    (N, 3) each frame's position-error sigma, m
    """

    obs: Any
    noise: Any
    sig_uv: np.ndarray
    sig_pos: np.ndarray

    def evaluate(self, effects: Sequence) -> dict:
        """The model `effects` (a list of Effect) on the observations: "fm" the frame model
        (what the estimator believes per frame, after every effect's model hook), "pred" the
        predicted frame (uv (N, 2, 2) px, depth (N, 2) m, size (N, 2, 2) px, flux (N, 2),
        t_lamp (N, 2) s, pixel_sd (N, 3), motion: the lamps' image motion), "est" the
        estimator's result, the whitened residual blocks "uv", "pos", "size", "flux",
        "pixel_sd", "r" (all blocks, flat), "chi2" (r @ r) and "obs", the observations scored:
        obs itself, or the frames measured again under the pixel format fm.pixels names (a
        tone curve or mosaic an effect's model hook believes: docs/effects.md)."""
        ...

    def flux_residual(self, measured: np.ndarray, predicted: np.ndarray) -> np.ndarray:
        """log(measured / predicted flux) with the dataset's common log scale profiled out (not
        divided by the floor)."""
        ...

    def lamp_image(
        self, fm, v_px, r_px, motion=None, n_sub: int | None = None, moments: bool = False
    ) -> tuple:
        """The model's image of each lamp (N, 2) under frame model fm (a copy of an evaluated
        "fm" whose hooks an effect may replace, e.g. its lit_window): (flux gain over a still
        disk's, v-centroid shift px, effective instant's shift s[, m2u, m2v px^2])."""
        ...

    def time_span_s(self, track: int | None = None) -> float:
        """The span of the frame times (s, vehicle clock): last minus first, over the whole
        recording or over one track's frames."""
        ...


@dataclass(frozen=True)
class Starts:
    """What an effect's fit_starts hook returns.

    vectors   start vectors of the least squares, each over the hook's `names`
    trials    independent trials of a search that chose them (look-elsewhere: the fit's p and
              BIC are penalised for picking the best of many; 1 without a search)
    template  the effect the fit moves from (Effect.with_values), where the search chose
              values beyond its Params (e.g. a phase per track); None: the effect as the fit
              made it (its defaults)
    aliases   what else the search found that fits nearly as well (dicts: kind, freq_hz,
              dchi2 above the best, ambiguous), reported with the fit (FitResult.aliases)
    """

    vectors: tuple
    trials: int = 1
    template: Any = None
    aliases: tuple = ()


def residual_frames(ev: dict, blocks) -> "np.ndarray":
    """The frame index of each entry of an evaluation's residual vector ev["r"] (FitContext.
    evaluate: the blocks concatenated in this order, each block's leading axis the frame)."""
    import numpy as np  # (here: the CLIs import effects for EffectError, --help stays instant)

    return np.concatenate(
        [np.repeat(np.arange(ev[b].shape[0]), int(np.prod(ev[b].shape[1:]))) for b in blocks]
    )
