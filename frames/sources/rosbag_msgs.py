"""ROS messages to this project's values and back: pure functions, no bag I/O
(frames/sources/rosbag.py reads the bags with rosbags and calls these on each deserialised
message; frames/export.py writes the messages MessageBuilder makes).

Pixels are carried as recorded (frames/sources/base.py): a mosaic stays one plane whose layout is
its pattern, named by the ROS encoding (``bayer_rggb8``: row 0 is R G R G ..., row 1 G B G B);
no OpenCV Bayer conversion is used for the layout (OpenCV's ``COLOR_BayerRG2RGB`` names the
pattern one pixel shifted and turns a red-only RGGB mosaic blue). BGR is reordered to RGB.

Attitude: sensor_msgs/Imu ``orientation`` is the rotation of the IMU body frame in its world
frame (REP-103/REP-145: body x forward, y left, z up; world ENU-like, z up). Assumed here: the
IMU body axes are the vehicle axes (scenes.coordinates: x forward, y left, z up) and the camera
is mounted at zero attitude on them, so the IMU's attitude is the camera's attitude, and the
IMU world's x axis is the road direction (yaw 0 = along the road). Then
R_world_camera = R_world_imu @ R_VEHICLE_CAMERA_ZERO and yaw / pitch / roll follow
scenes.coordinates.attitude_from_R: yaw = the ROS yaw, pitch = minus the ROS pitch (ROS:
positive pitch about +y left = nose down; here positive = optical axis up), roll = the ROS roll.
"""

from __future__ import annotations

import math

import numpy as np

from scenes.coordinates import R_VEHICLE_CAMERA_ZERO, attitude_from_R

from .base import CLOCK_HEADER, CLOCK_RECEIVE, KIND_IMU, KIND_SPEED, LAYOUT_GREY, LAYOUT_RGB, Signal

# ROS image encoding -> (numpy dtype (little-endian form), channels, layout, reorder BGR).
IMAGE_ENCODINGS = {
    "mono8": ("u1", 1, LAYOUT_GREY, False),
    "mono16": ("u2", 1, LAYOUT_GREY, False),
    "8UC1": ("u1", 1, LAYOUT_GREY, False),
    "16UC1": ("u2", 1, LAYOUT_GREY, False),
    "32FC1": ("f4", 1, LAYOUT_GREY, False),
    "64FC1": ("f8", 1, LAYOUT_GREY, False),
    "rgb8": ("u1", 3, LAYOUT_RGB, False),
    "bgr8": ("u1", 3, LAYOUT_RGB, True),
    "rgb16": ("u2", 3, LAYOUT_RGB, False),
    "bgr16": ("u2", 3, LAYOUT_RGB, True),
    **{
        f"bayer_{p.lower()}{bits}": ("u1" if bits == 8 else "u2", 1, p, False)
        for p in ("RGGB", "BGGR", "GRBG", "GBRG")
        for bits in (8, 16)
    },
}
FLOAT_ENCODINGS = ("32FC1", "64FC1")
# CameraInfo distortion models whose first five coefficients are k1 k2 p1 p2 k3 (OpenCV order).
TAKEN_DISTORTION = ("plumb_bob", "rational_polynomial")
DISTORTION_NAMES = ("k1", "k2", "p1", "p2", "k3")

SPEED_TYPES = ("nav_msgs/Odometry", "geometry_msgs/TwistStamped")
FLOAT_TYPES = ("std_msgs/Float32", "std_msgs/Float64")


class BadImage(ValueError):
    """An image message that cannot be turned into pixels (the reason is the message)."""


def short_type(msgtype: str) -> str:
    """'sensor_msgs/msg/Image' -> 'sensor_msgs/Image' (ROS 1 and ROS 2 spell types alike)."""
    return msgtype.replace("/msg/", "/")


def stamp_s(header) -> float:
    """A std_msgs/Header stamp in seconds (float64: ~0.2 us resolution at Unix times)."""
    return header.stamp.sec + header.stamp.nanosec * 1e-9


def decode_image(encoding: str, height: int, width: int, step: int, bigendian: int, data):
    """A sensor_msgs/Image's pixels, (H, W) or (H, W, 3), a fresh writable copy (the bag's data
    is a read-only view into the bag's buffer); row padding (step) removed, a big-endian 16-bit
    or float image swapped to native order, BGR reordered to RGB. Returns (pixels, layout).
    BadImage names what is wrong (unknown encoding, too few bytes, a step shorter than a row)."""
    if encoding not in IMAGE_ENCODINGS:
        raise BadImage(
            f"image encoding {encoding!r} is not read (read: {', '.join(IMAGE_ENCODINGS)})"
        )
    code, channels, layout, reorder = IMAGE_ENCODINGS[encoding]
    dtype = np.dtype((">" if bigendian else "<") + code)
    row_bytes = width * channels * dtype.itemsize
    raw = np.frombuffer(data, dtype=np.uint8)
    if height <= 0 or width <= 0:
        raise BadImage(f"image size {width} x {height}: expected a positive width and height")
    if step < row_bytes:
        raise BadImage(
            f"step {step} B is shorter than a row of {width} x {encoding} ({row_bytes} B)"
        )
    if raw.size < step * height:
        raise BadImage(
            f"data has {raw.size} B, expected step x height = {step} x {height} = {step * height} B"
        )
    rows = raw[: step * height].reshape(height, step)[:, :row_bytes]
    pixels = np.ascontiguousarray(rows).view(dtype).astype(dtype.newbyteorder("="), copy=False)
    pixels = pixels.reshape((height, width, channels) if channels > 1 else (height, width))
    if reorder:
        pixels = pixels[..., ::-1]
    return np.array(pixels, copy=True, order="C"), layout


def decode_compressed(fmt: str, data):
    """A sensor_msgs/CompressedImage's pixels via OpenCV (png or jpeg): (pixels, layout).

    ``format`` is "png", "jpeg", or image_transport's "ENC; png compressed ..." form; a colour
    image comes back from OpenCV as BGR and is reordered to RGB; a one-plane image whose ENC is
    a Bayer encoding keeps that pattern as its layout. BadImage for another format or bytes that
    do not decode."""
    import cv2

    lowered = fmt.lower()
    if not any(k in lowered for k in ("png", "jpeg", "jpg")):
        raise BadImage(f"CompressedImage format {fmt!r} is not read (read: png, jpeg)")
    raw = np.frombuffer(data, dtype=np.uint8)
    img = cv2.imdecode(raw, cv2.IMREAD_UNCHANGED) if raw.size else None
    if img is None:
        raise BadImage(f"CompressedImage format {fmt!r}: OpenCV cannot decode its {raw.size} B")
    if img.ndim == 3:
        img = img[..., 2::-1] if img.shape[2] in (3, 4) else img[..., 0]
    if img.ndim == 3:
        return np.ascontiguousarray(img), LAYOUT_RGB
    source_encoding = lowered.split(";")[0].strip()
    layout = IMAGE_ENCODINGS.get(source_encoding, (0, 0, LAYOUT_GREY))[2]
    return np.ascontiguousarray(img), layout if layout != LAYOUT_RGB else LAYOUT_GREY


def camera_info_fields(msg) -> dict:
    """camera.json intrinsics from a sensor_msgs/CameraInfo (ROS 1 spells K, D; ROS 2 k, d).

    ROS's K puts pixel centres at integer coordinates; this project's image origin is the
    top-left pixel's corner (scenes.coordinates), so cx_px = K[0,2] + 0.5, cy_px = K[1,2] + 0.5.
    Distortion: plumb_bob and rational_polynomial give k1 k2 p1 p2 k3 (the first five of D;
    rational_polynomial's k4 k5 k6 are reported, not taken); other models are reported as
    recorded ("distortion_model", "distortion") and not taken."""
    K = np.asarray(msg.k if hasattr(msg, "k") else msg.K, dtype=float)  # (9,) row-major 3 x 3
    D = np.asarray(msg.d if hasattr(msg, "d") else msg.D, dtype=float)
    model = str(msg.distortion_model)
    out = {
        "width_px": int(msg.width),
        "height_px": int(msg.height),
        "fx_px": float(K[0]),
        "fy_px": float(K[4]),
        "cx_px": float(K[2]) + 0.5,
        "cy_px": float(K[5]) + 0.5,
        "distortion_model": model,
        "distortion": [float(x) for x in D],
    }
    notes = []
    if model in TAKEN_DISTORTION and D.size >= 5:
        out.update({n: float(v) for n, v in zip(DISTORTION_NAMES, D[:5])})
        if D.size > 5 and np.any(D[5:] != 0):
            notes.append(f"distortion {model}: coefficients beyond k3 ({D[5:].tolist()}) not taken")
    elif D.size and np.any(D != 0):
        notes.append(
            f"distortion model {model!r} is reported, not taken (taken: "
            f"{', '.join(TAKEN_DISTORTION)} -> {' '.join(DISTORTION_NAMES)})"
        )
    if not (K[0] > 0 and K[4] > 0):  # an uncalibrated camera publishes K = 0
        for name in ("fx_px", "fy_px", "cx_px", "cy_px"):
            del out[name]
        notes.append(f"CameraInfo K = {K.tolist()}: not calibrated; intrinsics not taken")
    out["notes"] = notes
    return out


def quaternion_matrix(x: float, y: float, z: float, w: float) -> np.ndarray:
    """The rotation matrix (3, 3) of a unit quaternion (x, y, z, w), normalised first."""
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not n > 0:
        raise ValueError(f"quaternion ({x}, {y}, {z}, {w}) has no length")
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def imu_attitude_deg(x: float, y: float, z: float, w: float) -> tuple[float, float, float]:
    """(imu_yaw_deg, imu_pitch_deg, imu_roll_deg) of the camera from an Imu orientation, under
    the mount assumption in this module's docstring."""
    return attitude_from_R(quaternion_matrix(x, y, z, w) @ R_VEHICLE_CAMERA_ZERO)


def attitude_quaternion(yaw_deg: float, pitch_deg: float, roll_deg: float) -> tuple:
    """Inverse of imu_attitude_deg: the Imu orientation (x, y, z, w) of a camera attitude,
    q = q_z(yaw) q_y(-pitch) q_x(roll) (R_world_imu = Rz(yaw) Ry(-pitch) Rx(roll))."""
    hy, hp, hr = (math.radians(a) / 2 for a in (yaw_deg, -pitch_deg, roll_deg))
    cy, sy, cp, sp, cr, sr = (f(a) for a in (hy, hp, hr) for f in (math.cos, math.sin))
    return (
        cy * cp * sr - sy * sp * cr,
        cy * sp * cr + sy * cp * sr,
        sy * cp * cr - cy * sp * sr,
        cy * cp * cr + sy * sp * sr,
    )


def speed_values(msg, msgtype: str) -> tuple[float, float]:
    """(forward speed, speed norm) in m/s: Odometry twist.twist.linear (in its child frame, x
    forward) or TwistStamped twist.linear (in header.frame_id) x and |v|; a Float32 / Float64
    speed topic's data (taken as m/s) for both."""
    t = short_type(msgtype)
    if t in FLOAT_TYPES:
        return float(msg.data), abs(float(msg.data))
    lin = msg.twist.twist.linear if t == "nav_msgs/Odometry" else msg.twist.linear
    return float(lin.x), math.sqrt(lin.x**2 + lin.y**2 + lin.z**2)


def order_notes(name: str, t: np.ndarray, clock: str) -> list[str]:
    back = np.nonzero(np.diff(t) <= 0)[0]
    if back.size == 0:
        return []
    return [
        f"{name}: {clock} does not increase at {back.size} message(s) (first at message "
        f"#{back[0] + 1}: {t[back[0]]!r} -> {t[back[0] + 1]!r} s)"
    ]


def increasing(t: np.ndarray) -> np.ndarray:
    """Mask of the samples kept so that t is strictly increasing: each sample later than every
    one kept before it (a stamp that goes backwards, or repeats, is dropped)."""
    keep = np.zeros(t.size, dtype=bool)
    last = -math.inf
    for i, v in enumerate(t):
        if v > last:
            keep[i], last = True, v
    return keep


def signal_row(msg, msgtype: str, kind: str) -> dict | None:
    if kind == "reference":  # frames/export.py: position in world axes, target speed
        p = msg.pose.pose.position
        return {"rel_x_m": p.x, "rel_y_m": p.y, "rel_z_m": p.z,
                "target_speed_mps": msg.twist.twist.linear.x}  # fmt: skip
    if kind == KIND_SPEED:
        fwd, norm = speed_values(msg, msgtype)
        if short_type(msgtype) != "nav_msgs/Odometry":
            return {"speedometer_mps": fwd, "speed_norm_mps": norm}
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        # the pose too, in header.frame_id (frames/odometry_ref.py: a reference from two of them)
        return {"speedometer_mps": fwd, "speed_norm_mps": norm, "pos_x_m": p.x, "pos_y_m": p.y,
                "pose_yaw_deg": math.degrees(math.atan2(2 * (q.w * q.z + q.x * q.y),
                                                        1 - 2 * (q.y**2 + q.z**2)))}  # fmt: skip
    if kind == KIND_IMU:
        q = msg.orientation
        if msg.orientation_covariance[0] == -1:  # sensor_msgs/Imu: no orientation estimate
            return None
        try:
            yaw, pitch, roll = imu_attitude_deg(q.x, q.y, q.z, q.w)
        except ValueError:  # an all-zero quaternion: no orientation either
            return None
        return {"imu_yaw_deg": yaw, "imu_pitch_deg": pitch, "imu_roll_deg": roll}
    if msg.status.status < 0 or not (math.isfinite(msg.latitude) and math.isfinite(msg.longitude)):
        return None
    return {"lat_deg": msg.latitude, "lon_deg": msg.longitude, "alt_m": msg.altitude}


def make_signal(topic: str, msgtype: str, rows: list, skipped: dict, notes: list) -> Signal:
    has_header = short_type(msgtype) not in FLOAT_TYPES
    t = np.array([r[0] for r in rows], dtype=float)
    notes = list(notes)
    if has_header and t.size and not t.any():  # a driver that leaves its stamps at 0
        has_header, t = False, np.array([r[1] for r in rows], dtype=float)
        notes.append(f"{topic}: every header stamp is 0: timed by the bag's receive time")
    elif not has_header:
        notes.append(
            f"{topic}: {msgtype} has no header: timed by the bag's receive time; taken as m/s"
        )
    clock = CLOCK_HEADER if has_header else CLOCK_RECEIVE
    keep = increasing(t)
    notes += order_notes(topic, t, clock)
    if not keep.all():
        notes.append(
            f"{topic}: {int((~keep).sum())} sample(s) whose {clock} went backwards dropped"
        )
    for why, n in skipped.items():
        if n:
            what = (
                "do not deserialise"
                if why == "undecodable"
                else "carry no value (no fix, no orientation)"
            )
            notes.append(f"{topic}: {n} message(s) {what}: dropped")
    names = list(rows[0][2]) if rows else []
    columns = {n: np.array([r[2][n] for r in rows], dtype=float)[keep] for n in names}
    columns["receive_t_s"] = np.array([r[1] for r in rows], dtype=float)[keep]
    return Signal(name=topic, t_s=t[keep], clock=clock, columns=columns, notes=tuple(notes))


class MessageBuilder:
    """The messages `v2v export` writes (frames/export.py documents their content), built
    from one typestore (ROS 1 Noetic or ROS 2 Humble): the inverse of the readers above."""

    def __init__(self, ros1: bool):
        from rosbags.typesys import Stores, get_typestore

        self.ros1 = ros1
        self.ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
        self.T = self.ts.types
        self.serialize = self.ts.serialize_ros1 if ros1 else self.ts.serialize_cdr

    def _header(self, t_ns: int, frame_id: str):
        stamp = self.T["builtin_interfaces/msg/Time"](sec=t_ns // 10**9, nanosec=t_ns % 10**9)
        seq = {"seq": 0} if self.ros1 else {}
        return self.T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id, **seq)

    def _vector(self, x=0.0, y=0.0, z=0.0, name="geometry_msgs/msg/Vector3"):
        return self.T[name](x=float(x), y=float(y), z=float(z))

    def image(self, t_ns: int, pixels: np.ndarray, encoding: str):
        h, w = pixels.shape
        little = np.ascontiguousarray(pixels.astype(pixels.dtype.newbyteorder("<")))
        return self.T["sensor_msgs/msg/Image"](
            header=self._header(t_ns, "camera"), height=h, width=w, encoding=encoding,
            is_bigendian=0, step=w * pixels.itemsize, data=little.view(np.uint8).ravel(),
        )  # fmt: skip

    def camera_info(self, t_ns: int, meta):
        fx, fy = meta.fx_px, meta.fy_px
        cx, cy = meta.cx_px - 0.5, meta.cy_px - 0.5  # ROS: pixel centres at integers
        arrays = {
            "d": np.zeros(5),
            "k": np.array([fx, 0, cx, 0, fy, cy, 0, 0, 1], float),
            "r": np.eye(3).ravel(),
            "p": np.array([fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1, 0], float),
        }
        if self.ros1:
            arrays = {k.upper(): v for k, v in arrays.items()}
        roi = self.T["sensor_msgs/msg/RegionOfInterest"](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        )
        return self.T["sensor_msgs/msg/CameraInfo"](
            header=self._header(t_ns, "camera"), height=meta.height_px, width=meta.width_px,
            distortion_model="plumb_bob", binning_x=0, binning_y=0, roi=roi, **arrays,
        )  # fmt: skip

    def _twist(self, vx: float):
        return self.T["geometry_msgs/msg/Twist"](linear=self._vector(vx), angular=self._vector())

    def speed(self, t_ns: int, speed_mps: float):
        return self.T["geometry_msgs/msg/TwistStamped"](
            header=self._header(t_ns, "base_link"), twist=self._twist(speed_mps)
        )

    def imu(self, t_ns: int, yaw_deg: float, pitch_deg: float, roll_deg: float):
        x, y, z, w = attitude_quaternion(yaw_deg, pitch_deg, roll_deg)
        unknown = np.zeros(9)
        unknown[0] = -1.0  # sensor_msgs/Imu: "no estimate" of this quantity
        return self.T["sensor_msgs/msg/Imu"](
            header=self._header(t_ns, "imu"),
            orientation=self.T["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w),
            orientation_covariance=np.zeros(9),
            angular_velocity=self._vector(), angular_velocity_covariance=unknown,
            linear_acceleration=self._vector(), linear_acceleration_covariance=unknown.copy(),
        )  # fmt: skip

    def reference(self, t_ns: int, rel_m, target_speed_mps: float):
        pose = self.T["geometry_msgs/msg/Pose"](
            position=self._vector(*rel_m, name="geometry_msgs/msg/Point"),
            orientation=self.T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
        )
        return self.T["nav_msgs/msg/Odometry"](
            header=self._header(t_ns, "camera_centre_world_axes"),
            child_frame_id="target_lamps_midpoint",
            pose=self.T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
            twist=self.T["geometry_msgs/msg/TwistWithCovariance"](
                twist=self._twist(target_speed_mps), covariance=np.zeros(36)
            ),
        )

    def text(self, text: str):
        return self.T["std_msgs/msg/String"](data=text)
