"""Lens radial and tangential (Brown-Conrady) distortion, in the camera's ray generation.

Physics: a point at normalised pinhole coordinates (x, y), r^2 = x^2 + y^2, is imaged at
x_d = x (1 + k1 r^2 + k2 r^4) + 2 p1 x y + p2 (r^2 + 2 x^2),
y_d = y (1 + k1 r^2 + k2 r^4) + p1 (r^2 + 2 y^2) + 2 p2 x y,  u = fx x_d + cx, v = fy y_d + cy.
Rendered by inverting it per ray in the rolling-shutter sensor (render/mitsuba_scene.py), not
by warping the image. The model side distorts the predicted centroids and undistorts the
measured ones before the solver.
Default magnitude: 35 mm lenses on full frame have k1 from -0.07 to +0.06 (lensfun database,
shared/PHYSICS.md): k1 = -0.05; k2 = 0; tangential p ~ 1e-4 for a decentred element, default 0.
"""

from __future__ import annotations

from effects.base import Effect, Param, register
from scenes.camera import brown_distort, brown_undistort


@register
class LensDistortion(Effect):
    name = "lens_distortion"
    summary = "Brown radial k1, k2 and tangential p1, p2 distortion in ray generation"
    source = "lensfun: 35 mm full-frame k1 in [-0.07, +0.06] (shared/PHYSICS.md)"
    params = (
        Param("k1", -0.05, "1", -0.5, 0.5, "r^2 radial coefficient"),
        Param("k2", 0.0, "1", -0.5, 0.5, "r^4 radial coefficient"),
        Param("p1", 0.0, "1", -0.01, 0.01, "tangential"),
        Param("p2", 0.0, "1", -0.01, 0.01, "tangential"),
    )
    fit_params = ("k1", "p1", "p2")  # k2 is not determined by lamps within |r| < 0.5

    def optics(self) -> dict:
        return dict(self.values)

    def model(self, fm) -> None:
        # The believed projection: pinhole, then this lens (scenes.camera's Brown model, the
        # same code the renderer inverts per ray); measured centroids are undistorted back.
        k = (self["k1"], self["k2"], self["p1"], self["p2"])
        dist, undist = fm.distort, fm.undistort
        fm.distort = lambda x, y: brown_distort(*dist(x, y), *k)
        fm.undistort = lambda xd, yd: undist(*brown_undistort(xd, yd, *k))
