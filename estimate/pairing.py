"""Which two of a frame's bright blobs are the target's tail lamps: chosen by geometry, a lamp
belonging to one vehicle only, and track continuity; ambiguous frames reported, never guessed.

Frames and units: scenes.coordinates (world W: x forward along the road, y left, z up; image
(u, v) px). Pure functions of blob centroids; estimate.detect calls choose_pair when a frame
shows more than two blobs.

Geometry (the pinhole closed form). A blob at (u, v) lies on the ray d = R_world_cam K^-1
(u, v, 1); scaled to a unit forward component, d = (1, y, z). Two lamps of one vehicle sit side
by side at one height, S = lamps.json separation_m apart along y, at one range X ahead of the
camera, so for the pair (left a, right b):
    X = S / (y_a - y_b),   lateral Y = X (y_a + y_b) / 2,   height above the camera
    dz = X (z_a + z_b) / 2,   level misfit X (z_a - z_b) (m; 0 for a true pair).
The baseline gives the range; the range and the row must then agree with the lamps' height:
dz = lamps.json height_m - the camera's height above the road. The camera's height is not in the
frames: it is taken as PairGeometry.camera_height_m within height_tol_m. That rejects
- a street lamp (metres above the camera: dz too high for the range its baseline implies),
- the wet road's mirror image of a lamp pair (scenes.other_lights: the mirror point (x, y, -z),
  so its dz = -(height_m + camera height), below the road's horizon by 2 height_m / X),
- two lamps of different vehicles (their spacing is not S: the implied range is wrong, so the
  implied height and lamp size are too, unless the camera is at the lamps' height; then the
  one-vehicle-one-pair matching below takes them apart).
A blob lies on one vehicle only: among the geometrically consistent pairs the largest set of
disjoint pairs is kept (maximum matching, least misfit on ties); a pair with another level blob
between its two lamps is no pair.

Choosing the target among the vehicles found: with the previous frame's pair of the same track
(previous), the pair nearest it in the image (within a gate of half its baseline); without, the
nearest vehicle (largest baseline: the one ahead, which hides what is behind it). Two
candidates that do equally well - within AMBIGUOUS_RANGE_RATIO in range, or nearly equidistant
from the previous pair - make the frame "ambiguous": reported and left out, not fitted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# Two vehicles whose ranges differ by less than this fraction are the same "nearest".
AMBIGUOUS_RANGE_RATIO = 0.10
# With a previous pair: the runner-up must be this many times farther from it than the winner.
CONTINUITY_MARGIN = 2.0
MAX_CANDIDATES = 24  # the brightest blobs looked at (as estimate.detect's level-pair search)


@dataclass(frozen=True)
class PairGeometry:
    """What the pair must satisfy: intrinsics (px), camera attitude R_world_cam (3, 3, from the
    logs' IMU angles), the lamps' separation, height and diameter (m, lamps.json), the camera's
    assumed height above the road (m) and the tolerances.

    height_tol_m: |dz - (lamp_height_m - camera_height_m)| allowed (m): a camera mount between
        0.3 and 1.3 m passes for lamps at 0.8 m; their mirror images (1.6 m lower) do not.
    level_tol_m: |X (z_a - z_b)| allowed (m), plus level_tol_px at the range (centroid noise).
    size_ratio, size_slack_px, size_min_px: each blob's diameter (seen_diameter_px) within
        [d / size_ratio, d size_ratio + size_slack_px] of the lamps' expected d = f D / X,
        judged where d >= size_min_px (the measured diameter of rendered lamps is within 5 %
        of d there; the slack leaves room for optical blur). Two street lamps that happen to
        lie on one row imply a short range, where lamps would look several times larger.
    """

    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    R_world_cam: np.ndarray
    separation_m: float
    lamp_height_m: float
    diameter_m: float
    camera_height_m: float = 0.8
    height_tol_m: float = 0.5
    level_tol_m: float = 0.15
    level_tol_px: float = 1.5
    max_flux_ratio: float = 4.0
    size_ratio: float = 1.6
    size_slack_px: float = 2.0
    size_min_px: float = 2.5


@dataclass(frozen=True)
class PairCandidate:
    """Two blobs (indices into the blob list, left first) seen as one vehicle's lamps."""

    left: int
    right: int
    range_m: float  # X, forward from the camera
    lateral_m: float  # Y, world y of the pair's midpoint relative to the camera
    dz_m: float  # height of the pair above the camera
    misfit: float  # sum of squared (residual / tolerance): 0 = exactly the lamps' geometry


@dataclass(frozen=True)
class PairChoice:
    """choose_pair's answer: status "ok" (pair set), "ambiguous" or "no_pair"; a reason."""

    status: str
    reason: str
    pair: tuple[int, int] | None = None
    candidates: tuple[PairCandidate, ...] = ()


def forward_rays(g: PairGeometry, uv: np.ndarray) -> np.ndarray:
    """World-axis rays of image points uv (N, 2) px, scaled to a unit forward (x) part: (N, 3).
    A point behind the camera's forward plane gets NaN."""
    uv = np.asarray(uv, dtype=float).reshape(-1, 2)
    c = np.stack(
        [(uv[:, 0] - g.cx_px) / g.fx_px, (uv[:, 1] - g.cy_px) / g.fy_px, np.ones(len(uv))], -1
    )
    d = c @ np.asarray(g.R_world_cam, dtype=float).T
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(d[:, :1] > 1e-9, d / d[:, :1], np.nan)


def seen_diameter_px(blob) -> float:
    """A blob's diameter from its intensity-weighted row variance (px): a uniform disk of
    diameter d box-sampled by pixel rows has var(v) = d^2 / 16 + 1 / 12. Rows, not columns: the
    rolling shutter's skew and the exposure smear of a moving lamp act mostly along u. Unlike
    the area above the threshold, it hardly depends on the threshold."""
    return 4.0 * math.sqrt(max(float(blob.spread_v) - 1.0 / 12.0, 0.0))


def pair_candidate(g: PairGeometry, blobs, i: int, j: int) -> PairCandidate | None:
    """Blobs i and j as one vehicle's lamps, or None when the geometry rules them out."""
    a, b = blobs[i], blobs[j]
    if not (a.flux > 0 and b.flux > 0):
        return None
    if max(a.flux, b.flux) / min(a.flux, b.flux) > g.max_flux_ratio:
        return None
    ra, rb = forward_rays(g, [(a.u, a.v), (b.u, b.v)])
    if ra[1] < rb[1]:  # the left lamp (+y) first
        (a, ra, i), (b, rb, j) = (b, rb, j), (a, ra, i)
    dy = ra[1] - rb[1]
    if not (dy > 0 and np.isfinite(dy)):
        return None
    X = g.separation_m / dy
    dz = X * (ra[2] + rb[2]) / 2.0
    level = X * (ra[2] - rb[2])
    level_tol = g.level_tol_m + g.level_tol_px * X / g.fy_px
    dz_expected = g.lamp_height_m - g.camera_height_m
    if abs(level) > level_tol or abs(dz - dz_expected) > g.height_tol_m:
        return None
    d_px = g.fy_px * g.diameter_m / X  # the lamps' expected image diameter
    if d_px >= g.size_min_px:
        for blob in (a, b):
            seen = seen_diameter_px(blob)
            if not (d_px / g.size_ratio <= seen <= d_px * g.size_ratio + g.size_slack_px):
                return None
    misfit = (level / level_tol) ** 2 + ((dz - dz_expected) / g.height_tol_m) ** 2
    return PairCandidate(i, j, float(X), float(X * (ra[1] + rb[1]) / 2.0), float(dz), misfit)


def _blob_between(blobs, c: PairCandidate, g: PairGeometry) -> bool:
    """Whether another blob lies between the pair's lamps on their row (within the level
    tolerance at the range): then the two are not one vehicle's neighbouring lamps."""
    a, b = blobs[c.left], blobs[c.right]
    lo, hi = sorted((a.u, b.u))
    tol_px = g.fy_px * (g.level_tol_m / c.range_m) + g.level_tol_px
    v_mid = (a.v + b.v) / 2.0
    return any(
        k not in (c.left, c.right) and lo < x.u < hi and abs(x.v - v_mid) <= tol_px
        for k, x in enumerate(blobs)
    )


def candidate_pairs(g: PairGeometry, blobs) -> list[PairCandidate]:
    """Every pair of the brightest MAX_CANDIDATES blobs that passes the geometry."""
    cand = blobs[:MAX_CANDIDATES]
    out = []
    for i in range(len(cand)):
        for j in range(i + 1, len(cand)):
            c = pair_candidate(g, cand, i, j)
            if c is not None and not _blob_between(cand, c, g):
                out.append(c)
    return out


def disjoint_pairs(cands: list[PairCandidate], max_search: int = 40) -> list[PairCandidate]:
    """The largest set of candidates sharing no blob (each lamp on one vehicle), least total
    misfit among equally large sets; exhaustive up to max_search candidates, else greedy by
    misfit. Ordered as cands."""
    if len(cands) > max_search:
        chosen, used = [], set()
        for c in sorted(cands, key=lambda c: c.misfit):
            if c.left not in used and c.right not in used:
                chosen.append(c)
                used |= {c.left, c.right}
        return [c for c in cands if c in chosen]

    def best(k: int, used: frozenset) -> tuple[int, float, tuple]:
        if k == len(cands):
            return 0, 0.0, ()
        skip = best(k + 1, used)
        c = cands[k]
        if c.left in used or c.right in used:
            return skip
        n, m, rest = best(k + 1, used | {c.left, c.right})
        take = (n + 1, m + c.misfit, (k,) + rest)
        return take if (take[0], -take[1]) > (skip[0], -skip[1]) else skip

    return [cands[k] for k in best(0, frozenset())[2]]


def choose_pair(g: PairGeometry, blobs, previous=None) -> PairChoice:
    """The target's pair among blobs (brightest first, estimate.blob.Blob or anything with u, v,
    flux, area_px). previous: ((u_left, v_left), (u_right, v_right)) px, the pair chosen in the
    previous frame of the same track, or None. See the module doc for the rules."""
    vehicles = disjoint_pairs(candidate_pairs(g, blobs))
    if not vehicles:
        return PairChoice(
            "no_pair",
            f"{len(blobs)} blobs and no two of them at the lamps' spacing, height and size "
            "for one range",
        )
    desc = ", ".join(f"{c.range_m:.1f} m" for c in vehicles)
    if previous is not None:
        prev = np.asarray(previous, dtype=float)
        gate = max(4.0, 0.5 * abs(prev[1, 0] - prev[0, 0]))
        dist = [
            max(
                math.hypot(blobs[c.left].u - prev[0, 0], blobs[c.left].v - prev[0, 1]),
                math.hypot(blobs[c.right].u - prev[1, 0], blobs[c.right].v - prev[1, 1]),
            )
            for c in vehicles
        ]
        order = np.argsort(dist)
        if dist[order[0]] <= gate:
            c = vehicles[order[0]]
            runner_up = dist[order[1]] if len(vehicles) > 1 else math.inf
            if runner_up <= min(gate, CONTINUITY_MARGIN * dist[order[0]] + 1.0):
                return PairChoice(
                    "ambiguous",
                    f"{len(vehicles)} lamp pairs ({desc}); two are equally near the previous "
                    f"frame's pair ({dist[order[0]]:.1f} and {dist[order[1]]:.1f} px)",
                    candidates=tuple(vehicles),
                )
            return PairChoice(
                "ok",
                f"{len(blobs)} blobs, {len(vehicles)} lamp pair(s) ({desc}); the one "
                f"{dist[order[0]]:.1f} px from the previous frame's pair",
                (c.left, c.right),
                tuple(vehicles),
            )
    ranked = sorted(vehicles, key=lambda c: c.range_m)
    c = ranked[0]
    if len(ranked) > 1 and ranked[1].range_m <= c.range_m * (1.0 + AMBIGUOUS_RANGE_RATIO):
        return PairChoice(
            "ambiguous",
            f"{len(vehicles)} lamp pairs ({desc}); the nearest two at {c.range_m:.1f} and "
            f"{ranked[1].range_m:.1f} m, within {AMBIGUOUS_RANGE_RATIO:.0%}: either could be "
            "the target",
            candidates=tuple(vehicles),
        )
    lost = "" if previous is None else "; none near the previous frame's pair"
    return PairChoice(
        "ok",
        f"{len(blobs)} blobs, {len(vehicles)} lamp pair(s) ({desc}); the nearest{lost}",
        (c.left, c.right),
        tuple(vehicles),
    )


def geometry_of(meta, R_world_cam: np.ndarray, lamps, **kw) -> PairGeometry:
    """PairGeometry from a frame header (frames.header.FrameMeta: fx_px, fy_px, cx_px, cy_px),
    the camera attitude and the lamps' geometry (lamps.json's dict, or an object with
    separation_m, height_m, diameter_m such as scenes.config.LampsConfig)."""
    if not isinstance(lamps, dict):
        lamps = {k: getattr(lamps, k) for k in ("separation_m", "height_m", "diameter_m")}
    return PairGeometry(
        fx_px=float(meta.fx_px),
        fy_px=float(meta.fy_px),
        cx_px=float(meta.cx_px),
        cy_px=float(meta.cy_px),
        R_world_cam=np.asarray(R_world_cam, dtype=float),
        separation_m=float(lamps["separation_m"]),
        lamp_height_m=float(lamps.get("height_m", 0.8)),
        diameter_m=float(lamps["diameter_m"]),
        **kw,
    )
