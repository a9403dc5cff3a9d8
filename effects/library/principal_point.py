"""Principal-point offset: the lens's optical axis meets the sensor off the declared centre.

Physics: a lens decentred by (d_x, d_y) on the sensor moves every image point by the same
(d_x, d_y) / pixel pitch, so the true principal point is the declared one (the header's cx, cy)
plus (offset_u_px, offset_v_px). An estimator that uses the declared (cx, cy) sees both lamps
shifted alike: the solved position moves sideways by Z * offset_u / fx (1 px at f = 350 px and
10 m: 2.9 cm) and vertically by Z * offset_v / fy.
Rendered by translating the radiance image by the offset (bilinear: the centroids move by exactly
the offset); the header keeps declaring the nominal principal point.
Model side: the believed projection is pinhole, then the offset, u = fx x + cx + offset_u (and
undistorted back before the solver); only offset_u_px is fitted: for lamps near the image's
centre row a vertical offset is a camera pitch error (camera_attitude), which the data cannot
tell apart.
Default magnitude: 1 px at the dataset's own resolution (100 um of lens decentre on the small
preset's 0.1 mm pixels, 10 um on the paper's sensor). An assumption, not a measured tolerance:
calibrations (OpenCV calibrateCamera, which fits cx, cy unless CALIB_FIX_PRINCIPAL_POINT) commonly
return principal points a few pixels off the image centre from lens and sensor misalignment.
"""

from __future__ import annotations

import numpy as np

from effects.base import Effect, Param, register


@register
class PrincipalPoint(Effect):
    name = "principal_point"
    summary = "true principal point = declared (cx, cy) + (offset_u_px, offset_v_px)"
    source = "lens/sensor misalignment; cx, cy fitted by calibration (OpenCV calibrateCamera); 1 px assumed"
    params = (
        Param("offset_u_px", 1.0, "px", -50.0, 50.0, "true minus declared cx"),
        Param("offset_v_px", 0.0, "px", -50.0, 50.0, "true minus declared cy"),
    )
    fit_params = ("offset_u_px",)

    def image(self, rgb, meta, rng):
        import cv2

        M = np.array([[1.0, 0.0, self["offset_u_px"]], [0.0, 1.0, self["offset_v_px"]]])
        return cv2.warpAffine(
            rgb,
            M,
            (rgb.shape[1], rgb.shape[0]),
            flags=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REPLICATE,
        )

    def model(self, fm) -> None:
        # Normalised coordinates: an offset of du px is du / fx of x (per frame).
        du = self["offset_u_px"] / fm.obs.K[:, 0, None]
        dv = self["offset_v_px"] / fm.obs.K[:, 1, None]
        dist, undist = fm.distort, fm.undistort
        fm.distort = lambda x, y: (lambda a, b: (a + du, b + dv))(*dist(x, y))
        fm.undistort = lambda xd, yd: undist(xd - du, yd - dv)
