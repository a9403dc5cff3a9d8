"""A reference from both vehicles' nav_msgs/Odometry in one shared world frame.

An INS or a localisation stack on each car publishes nav_msgs/Odometry: the pose of its
child_frame_id in header.frame_id and the twist in child_frame_id. Where both cars' odometries
are in the same world frame (the same header.frame_id on every message of both, e.g. "map" of a
common localisation, or an RTK INS's local ENU on both cars), the difference of their positions
is the relative position a reference needs, and each car's samples become gnss.csv's
(frames/reference.py) in its level frame:
  origin     the ego's first position; x along the road = the ego's mean direction of travel
             in the world frame (its last position minus its first), y to its left, m;
  x_m, y_m   each position rotated into it;
  speed_mps  |twist.twist.linear| (child frame), m/s;
  heading_deg  the pose's yaw (the orientation's ROS Z-Y-X yaw) minus the road's angle, deg.
Times: both topics' header stamps (one clock, the stamping drivers'; offset-free only where
their clocks are synchronised, as GNSS-disciplined ones are).

Refused, with the reason: odometries in different frames (each car's own "odom" starts where
that car started: the difference is no relative position), a topic whose frame changes, an ego
that does not move (no road direction), and the ego's speed taken from the target's odometry.
`v2v export`'s /v2v/reference (the target relative to the camera) is never one of the two.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .errors import DatasetError
from .gnss_fix import pair_reference, topic_pair
from .sources.rosbag import REFERENCE_TOPIC

ODOMETRY_TYPE = "nav_msgs/Odometry"


def odometry_topics(streams) -> list[str]:
    """The source's nav_msgs/Odometry topics (ROS 1 and ROS 2 spellings), the export's
    reference topic left out."""
    return [
        s.name
        for s in streams
        if s.type.replace("/msg/", "/") == ODOMETRY_TYPE and s.name != REFERENCE_TOPIC
    ]


def odometry_pair(streams, given: tuple[str, str] | None) -> tuple[str, str]:
    """(ego topic, target topic) among the source's Odometry topics (gnss_fix.topic_pair)."""
    names = odometry_topics(streams)
    what = "nav_msgs/Odometry"
    return topic_pair(names, given, what, "--odometry-topics", "the source's odometry (one frame)")


def shared_frame(ego, target) -> str:
    """The one header.frame_id both Signals' messages are in; DatasetError else."""
    for s in (ego, target):
        if len(s.frame_ids) != 1:
            said = ", ".join(s.frame_ids) or "none"
            raise DatasetError(
                f"{s.name}: header.frame_id {said}: a reference needs each odometry in one frame"
            )
    if ego.frame_ids != target.frame_ids:
        raise DatasetError(
            f"{ego.name} is in frame {ego.frame_ids[0]!r}, {target.name} in {target.frame_ids[0]!r}"
            ": their positions' difference is no relative position (each car's own odometry "
            "frame starts where that car started); a reference needs both in one world frame "
            "(e.g. a shared map), or --gnss gnss.csv / --truth"
        )
    return ego.frame_ids[0]


def gnss_from_odometry(ego, target) -> tuple[dict, list[str]]:
    """reference.read_gnss's {"ego"|"target": {t_s, x_m, y_m, speed_mps, heading_deg}} from two
    odometry Signals (columns pos_x_m, pos_y_m, pose_yaw_deg, speed_norm_mps) in one frame."""
    frame = shared_frame(ego, target)
    for veh, s in (("ego", ego), ("target", target)):
        if s.t_s.size < 2:
            raise DatasetError(f"{s.name}: {s.t_s.size} sample(s) of the {veh}; expected >= 2")
    x0, y0 = (float(ego.columns[c][0]) for c in ("pos_x_m", "pos_y_m"))
    dx, dy = (float(ego.columns[c][-1]) - v for c, v in (("pos_x_m", x0), ("pos_y_m", y0)))
    if not math.hypot(dx, dy) > 0:
        raise DatasetError(f"{ego.name}: the ego does not move: the road's direction is unknown")
    road = math.atan2(dy, dx)  # rad, from the frame's x toward its y
    c, s_ = math.cos(road), math.sin(road)
    tables = {}
    for veh, sig in (("ego", ego), ("target", target)):
        px, py = sig.columns["pos_x_m"] - x0, sig.columns["pos_y_m"] - y0
        heading = np.degrees(np.radians(sig.columns["pose_yaw_deg"]) - road)
        tables[veh] = {
            "t_s": np.asarray(sig.t_s, float),
            "x_m": c * px + s_ * py,
            "y_m": -s_ * px + c * py,
            "speed_mps": np.asarray(sig.columns["speed_norm_mps"], float),
            "heading_deg": (heading + 180.0) % 360.0 - 180.0,
        }
    notes = [
        f"reference: ego {ego.name} ({ego.t_s.size} samples), target {target.name} "
        f"({target.t_s.size}), both in frame {frame!r}; x along the ego's travel at "
        f"{math.degrees(road):.3f} deg from {frame}'s x, origin its first position; speed "
        "|twist.linear|, heading the pose's yaw"
    ]
    return tables, notes


def odometry_reference(source, streams, roles, topics, vehicle, notes) -> dict | None:
    """The importer's reference ({"gnss", "geometry", "path", "clock"}) from the source's two
    odometries and vehicle.json, where --vehicle is given and --odometry-topics names them, or
    the source has two Odometry topics and no NavSatFix; else None."""
    from .reference import read_geometry

    given = (topics or {}).get("odometry_pair")
    if vehicle is None or not (
        given or (len(odometry_topics(streams)) >= 2 and not roles.get("reference"))
    ):
        return None
    ego_topic, target_topic = odometry_pair(streams, given)
    if roles.get("speed") == target_topic:
        raise DatasetError(
            f"the ego's speed would come from the target's odometry {target_topic}: give "
            f"--speed-topic {ego_topic} (or the ego's speed topic)"
        )
    geometry = read_geometry(Path(vehicle))
    return pair_reference(source, (ego_topic, target_topic), gnss_from_odometry, geometry, notes)
