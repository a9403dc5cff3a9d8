"""A reference from a recording's own GNSS fixes: two sensor_msgs/NavSatFix topics (the ego's
and the target's, e.g. RTK receivers on both cars, the target's fixes relayed over V2V) turned
into the per-vehicle samples frames/reference.py reads from a gnss.csv, so that `v2v import
drive.mcap --vehicle vehicle.json` needs no gnss.csv.

Coordinates. Latitude, longitude (deg) and altitude (m) on WGS84 go to Earth-centred
Earth-fixed (ECEF) and into the local east-north-up (ENU) frame at the ego's first fix (the
exact rotation, no small-angle map: a flat-road scene of a few km is then exact to the
Earth's curvature, d^2 / 2R = 0.08 mm at 1 km, in "up", which is dropped). ENU is turned into
reference.py's level frame by the road's bearing beta (compass, deg clockwise from north):
x = e sin(beta) + n cos(beta) along the road, y = -e cos(beta) + n sin(beta) to its left. The
bearing is the ego's mean direction of travel (the sum of its displacements) unless given.

Speed and heading. NavSatFix carries neither: speed over ground and heading (deg from +x toward
+y) are the fixes' finite differences (numpy.gradient: second order inside, exact for a
constant velocity) within each run of fixes without a gap (a step over GAP_FACTOR x the median
step ends a run). A vehicle slower than STILL_MPS has no direction of travel from its fixes: it
is taken to face along the road (heading 0), and a note says how many samples that was.
"""

from __future__ import annotations

import math

import numpy as np

from .errors import DatasetError

WGS84_A_M = 6378137.0  # semi-major axis
WGS84_F = 1 / 298.257223563  # flattening
GAP_FACTOR = 5.0
STILL_MPS = 0.3
TARGET_WORD = "target"


def ecef_m(lat_deg, lon_deg, alt_m) -> np.ndarray:
    """WGS84 geodetic to ECEF, (N, 3) m."""
    lat, lon = np.radians(lat_deg), np.radians(lon_deg)
    e2 = WGS84_F * (2 - WGS84_F)
    n = WGS84_A_M / np.sqrt(1 - e2 * np.sin(lat) ** 2)  # prime-vertical radius of curvature
    h = np.asarray(alt_m, dtype=float)
    return np.stack(
        [
            (n + h) * np.cos(lat) * np.cos(lon),
            (n + h) * np.cos(lat) * np.sin(lon),
            (n * (1 - e2) + h) * np.sin(lat),
        ],
        -1,
    )


def level_xy(lat_deg, lon_deg, alt_m, origin, road_bearing_deg: float) -> np.ndarray:
    """(N, 2) m in the road frame (x along the road, y left) about origin = (lat, lon, alt)."""
    lat0, lon0 = math.radians(origin[0]), math.radians(origin[1])
    d = ecef_m(lat_deg, lon_deg, alt_m) - ecef_m(*origin)
    east = -math.sin(lon0) * d[:, 0] + math.cos(lon0) * d[:, 1]
    north = (
        -math.sin(lat0) * math.cos(lon0) * d[:, 0]
        - math.sin(lat0) * math.sin(lon0) * d[:, 1]
        + math.cos(lat0) * d[:, 2]
    )
    b = math.radians(road_bearing_deg)
    return np.stack(
        [east * math.sin(b) + north * math.cos(b), -east * math.cos(b) + north * math.sin(b)], 1
    )


def runs(t: np.ndarray) -> list[slice]:
    """The runs of samples without a gap (a step > GAP_FACTOR x the median step)."""
    if t.size < 2:
        return [slice(0, t.size)]
    steps = np.diff(t)
    cuts = np.flatnonzero(steps > GAP_FACTOR * np.median(steps)) + 1
    edges = [0, *cuts.tolist(), t.size]
    return [slice(a, b) for a, b in zip(edges[:-1], edges[1:])]


def velocity(t: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """(N, 2) m/s by finite differences within each run; 0 for a run of one sample."""
    v = np.zeros_like(xy)
    for r in runs(t):
        if r.stop - r.start >= 2:
            v[r] = np.gradient(xy[r], t[r], axis=0)
    return v


def road_bearing_deg(ego_enu_velocity: np.ndarray) -> float:
    """Compass bearing of the ego's mean velocity (east, north), deg."""
    e, n = ego_enu_velocity.sum(0)
    if not math.hypot(e, n) > 0:
        raise DatasetError(
            "the ego's GNSS fixes do not move: the road's direction is unknown (give it)"
        )
    return math.degrees(math.atan2(e, n)) % 360.0


def fix_topics(streams, given: tuple[str, str] | None) -> tuple[str, str]:
    """(ego topic, target topic) among the source's gnss streams (topic_pair)."""
    names = [s.name for s in streams if s.kind == "gnss"]
    return topic_pair(names, given, "NavSatFix", "--gnss-topics", "the source's GNSS")


def topic_pair(names, given, what: str, option: str, source: str) -> tuple[str, str]:
    """(ego topic, target topic) among names (topics of type `what`): given (`option`), or the
    two there are, the target's the one whose name contains "target". DatasetError says what
    there is."""
    if given:
        missing = [g for g in given if g not in names]
        if missing:
            raise DatasetError(
                f"{option}: no {what} topic {', '.join(missing)} (the source has "
                f"{', '.join(names) or 'none'})"
            )
        return given[0], given[1]
    target = [n for n in names if TARGET_WORD in n.lower()]
    if len(names) != 2 or len(target) != 1:
        raise DatasetError(
            f"a reference from {source} needs two {what} topics, the target's named "
            f"'{TARGET_WORD}' (found: {', '.join(names) or 'none'}); choose them with "
            f"{option} EGO,TARGET, or give --gnss gnss.csv or --truth"
        )
    return next(n for n in names if n != target[0]), target[0]


def gnss_from_fixes(ego, target, bearing_deg: float | None = None) -> tuple[dict, list[str]]:
    """reference.read_gnss's {"ego"|"target": {t_s, x_m, y_m, speed_mps, heading_deg}} from two
    NavSatFix Signals (columns lat_deg, lon_deg, alt_m), and notes on what was derived."""
    sigs = {"ego": ego, "target": target}
    for veh, s in sigs.items():
        if s.t_s.size < 2:
            raise DatasetError(f"{s.name}: {s.t_s.size} fix(es) of the {veh}; expected at least 2")
    origin = tuple(float(ego.columns[c][0]) for c in ("lat_deg", "lon_deg", "alt_m"))
    north_up = {v: level_xy(s.columns["lat_deg"], s.columns["lon_deg"], s.columns["alt_m"],
                            origin, 90.0) for v, s in sigs.items()}  # fmt: skip
    # (at bearing 90 the level frame is (east, north))
    if bearing_deg is None:
        bearing_deg = road_bearing_deg(velocity(ego.t_s, north_up["ego"]))
        how = "the ego's mean direction of travel"
    else:
        how = "given"
    tables, notes = {}, []
    for veh, s in sigs.items():
        xy = level_xy(s.columns["lat_deg"], s.columns["lon_deg"], s.columns["alt_m"], origin,
                      bearing_deg)  # fmt: skip
        v = velocity(s.t_s, xy)
        speed = np.hypot(v[:, 0], v[:, 1])
        still = speed < STILL_MPS
        heading = np.where(still, 0.0, np.degrees(np.arctan2(v[:, 1], v[:, 0])))
        tables[veh] = {"t_s": np.asarray(s.t_s, float), "x_m": xy[:, 0], "y_m": xy[:, 1],
                       "speed_mps": speed, "heading_deg": heading}  # fmt: skip
        notes.append(
            f"reference {veh}: {s.name} ({s.t_s.size} fixes, {len(runs(s.t_s))} run(s)); speed "
            "and heading from the fixes' finite differences"
            + (
                f"; {int(still.sum())} sample(s) below {STILL_MPS} m/s face along the road"
                if still.any()
                else ""
            )  # fmt: skip
        )
    notes.append(
        f"reference frame: ENU at the ego's first fix {origin[0]:.8f}, {origin[1]:.8f} deg, "
        f"x along the road at bearing {bearing_deg:.3f} deg ({how})"
    )
    return tables, notes


def source_reference(source, streams, roles, topics, vehicle, truth, notes) -> dict | None:
    """The importer's reference (frames/importer.py: {"gnss", "geometry", "path", "clock"})
    from the source's ego and target NavSatFix topics (topics["gnss_pair"], or fix_topics'
    choice) and vehicle.json; None, with a note when the source has fixes, without vehicle.
    Notes on what was derived are appended to notes."""
    from pathlib import Path

    from .reference import read_geometry

    if vehicle is None or truth:
        if roles.get("reference"):
            notes.append(
                f"{roles['reference']} (GNSS) not used: a reference needs both vehicles' motion "
                "(--vehicle vehicle.json with the source's ego and target fixes, --gnss gnss.csv "
                "--vehicle vehicle.json, or --truth)"
            )
        return None
    if not roles.get("reference"):
        raise DatasetError(
            f"--vehicle {vehicle}: the source has no NavSatFix topic; a reference needs --gnss "
            "gnss.csv with --vehicle, or --truth"
        )
    pair = fix_topics(streams, (topics or {}).get("gnss_pair"))
    # (both fixes are taken: choose_streams' "took the one with most messages" does not apply)
    return pair_reference(source, pair, gnss_from_fixes, read_geometry(Path(vehicle)), notes)


def pair_reference(source, pair: tuple[str, str], tables_of, geometry: dict, notes) -> dict:
    """The importer's reference from the ego's and the target's topics (pair): tables_of(ego,
    target Signals) -> (read_gnss's tables, notes on what was derived); notes gets those and
    the signals' own, in place of choose_streams' "reference: " ones."""
    ego, target = source.signal(pair[0]), source.signal(pair[1])
    tables, derived = tables_of(ego, target)
    notes[:] = [n for n in notes if not n.startswith("reference: ")]
    notes.extend([*ego.notes, *target.notes, *derived])
    return {
        "gnss": tables,
        "geometry": geometry,
        "path": f"{pair[0]} + {pair[1]}",
        "clock": f"{ego.clock} ({pair[0]}, {pair[1]})",
    }
