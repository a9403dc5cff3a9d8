"""Rolling-shutter line timing: the sensor's true readout differs from the declared one.

Physics: row k starts exposing at t_frame + k * line_time (scenes.shutter). A datasheet or
header readout T_decl that is wrong by dT makes every row's true start k * (T_decl + dT) / n
instead of k * T_decl / n (n = H or H-1 by the line-time convention), so a lamp on row k is
seen dT * k / n later than the estimator thinks: at a relative speed v_rel its compensated
position is off by v_rel * dT * k / n along the road.
Default magnitude: real sensors read out in 10-35 ms, 5-20 us per row (shared/PHYSICS.md); a
datasheet that quotes the frame period instead of the readout, or the wrong binning mode, is
wrong by a few ms: dT = 2 ms.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from effects.base import Effect, Param, register
from scenes.shutter import rendered_row_start_s


@register
class ReadoutTime(Effect):
    name = "readout_time"
    summary = "true rolling-shutter readout = declared + readout_error_s (rows start k*T/n)"
    source = "sensor readout 10-35 ms, 5-20 us/row (shared/PHYSICS.md); default error 2 ms"
    params = (
        Param(
            "readout_error_s",
            0.002,
            "s",
            -0.05,
            0.05,
            "true readout (first to last row start) minus the declared one",
        ),
    )

    def plan(self, cfg, track, plan):
        sh = cfg.shutter
        true_sh = replace(sh, readout_s=max(0.0, sh.readout_s + self["readout_error_s"]))
        starts = rendered_row_start_s(true_sh, cfg.camera.height_px)
        return plan.retimed(starts)

    def model(self, fm) -> None:
        # line time scales with the readout; the timestamp reference offset follows from it.
        ro = np.maximum(fm.readout_s, 1e-12)
        fm.line_time_s = fm.line_time_s * (ro + self["readout_error_s"]) / ro
