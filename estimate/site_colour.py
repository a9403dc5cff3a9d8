"""A colour mosaic's own colours in detection: which bright components are the target's lamps'
light and which are noise or another light (issue 25, item 2; estimate.detect calls it).

On a mosaic (frames.response: one plane, pixel (i, j) the site of colour pattern[2 (i % 2) +
(j % 2)]) a lamp of the target's spectrum gives each site g x its grey image, g the site gain
(a red LED: R 1, G ~0.1, B ~0.03, relative to the strongest). Detection runs on the equalised
image (mosaic / g, weak sites' background quieted), where two things that are not the target's
lamps can stand above the threshold:
- a weak site's noise, amplified 1 / g (33 x at B 0.03): one site above the threshold with no
  strong site of the target's colour lit beside it. A real lamp, of any size, lights the
  strong sites most (their gain is the largest): a component with no strong site above the
  threshold is not one (`weak_only`). So is a white lamp where the weakest gain is under the
  detection threshold's 5 % of the peak: its strongest sites then stay below the threshold
  its amplified weakest ones set;
- a light of another colour (a white street lamp, a headlamp): it lights every site about
  alike, so on the stored mosaic its second-strongest colour reads about what its strongest
  does, where the target's reads g_2 of it (0.1). A component whose ratio, over its box grown
  by one pixel, background subtracted, lies above sqrt(g_2) (the geometric midpoint between
  the target's g_2 and a grey light's 1) is `off_colour`. Where its strongest sites clip
  (+inf: their mean is only a floor), it is `off_colour` if its second-strongest clip too (the
  target's read g_2 of its strongest) outside the clipped strongest sites' columns, else kept:
  a saturated lamp is fitted, not judged. (A bloomed lamp fills its column's sites of every
  colour to the well, the G sites between a red lamp's clipped R ones included: 13 of 32 bloomed
  mosaic frames were judged another colour before, tools/mosaic_costs.py; a white light clips
  its G sites in the columns with no R site too.)
Both are left out of the pairing and counted in the detection's reason.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# A gain within this fraction of the largest is a strongest site.
STRONG_TOL = 1e-6


@dataclass(frozen=True)
class ColourVerdicts:
    """Which components (labels 1..n-1) are kept, and how many of each kind were left out."""

    keep: tuple
    weak_only: int
    off_colour: int

    def note(self) -> str:
        parts = []
        if self.weak_only:
            parts.append(
                f"{self.weak_only} blob(s) lit at the weaker sites only (a light of another "
                "colour, or a weak site's noise amplified 1 / gain) left out"
            )
        if self.off_colour:
            parts.append(
                f"{self.off_colour} blob(s) of another colour (its weaker sites lit like its "
                "strongest: not the lamps' spectrum) left out"
            )
        return "; ".join(parts)


def colour_ratio_limit(gains_present: np.ndarray) -> float:
    """sqrt(g_2): the second-strongest site gain's geometric midpoint with a grey light's 1
    (gains relative to the strongest); inf when every site has the strongest gain (a grey
    light cannot be told from the target)."""
    g = np.unique(np.round(np.asarray(gains_present, dtype=np.float64), 9))[::-1]
    if g.size < 2:
        return float("inf")
    return float(np.sqrt(g[1] / g[0]))


def judge_components(labels, stats, n, equalised, site_gain, background):
    """ColourVerdicts for the n - 1 components of labels (cv2 connected components of the
    detection image above its threshold; stats their (x, y, w, h, area) rows), equalised the mosaic / site
    gain (frames.response.SiteSampling, cut to the same box as labels), site_gain the gains
    there, background the equalised image's background."""
    gmax = float(site_gain.max())
    strong = site_gain >= gmax * (1 - STRONG_TOL)
    limit = colour_ratio_limit(site_gain)
    second = site_gain < gmax * (1 - STRONG_TOL)
    if second.any():
        second &= site_gain >= site_gain[second].max() * (1 - STRONG_TOL)
    # The stored mosaic above its background: g (equalised - background).
    raw = np.where(np.isfinite(equalised), (equalised - background) * site_gain, 0.0)
    H, W = labels.shape
    keep, weak_only, off = [], 0, 0
    for c in range(1, n):
        x, y, w, h = (int(v) for v in stats[c][:4])
        # (labels mark the pixels above the threshold: a strong one among them is lit)
        if not ((labels[y : y + h, x : x + w] == c) & strong[y : y + h, x : x + w]).any():
            weak_only += 1
            continue
        y0, y1, x0, x1 = max(0, y - 1), min(H, y + h + 1), max(0, x - 1), min(W, x + w + 1)
        r, s, t = raw[y0:y1, x0:x1], strong[y0:y1, x0:x1], second[y0:y1, x0:x1]
        clipped = equalised[y0:y1, x0:x1] == np.inf
        if (clipped & s).any():
            # Strong sites clipped: their mean is a floor, not their light. The target's
            # second sites read g_2 of it, so a light that clips them too is another colour,
            # unless they clip only in the clipped strong sites' columns: there the charge
            # above the well runs (frames.sensor.bloom), whatever the site's own gain.
            bloom_path = (clipped & s).any(axis=0)[None, :]
            if (clipped & t & ~bloom_path).any():
                off += 1
            else:
                keep.append(c)
            continue
        lit_strong = r[s].mean() if s.any() else 0.0
        if np.isfinite(limit) and t.any() and lit_strong > 0 and r[t].mean() > limit * lit_strong:
            off += 1
            continue
        keep.append(c)
    return ColourVerdicts(tuple(keep), weak_only, off)
