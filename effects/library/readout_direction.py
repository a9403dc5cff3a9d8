"""Rolling-shutter readout direction: the sensor reads its rows in the opposite order to the
declared one.

Physics: declared top_to_bottom, row i starts exposing at i * line_time after the first
(scenes.shutter.row_start_at); a sensor mounted upside down with the image flipped in software,
or read with its vertical-flip mode set, reads bottom_to_top: row i starts at (H - 1 - i) *
line_time. A lamp on row i is seen (H - 1 - 2 i) * line_time later than the estimator believes:
at the paper's 0.1 s readout over 2400 rows, a lamp 300 rows below the centre is seen 25 ms
early, 0.75 m along the road at 30 m/s.
Model side: the believed row start is (1 - reversed) x declared + reversed x opposite order;
diagnose scores reversed = 0 and 1 only (fit_choices: a weight in between would mimic a clock
offset, which shifts every row alike, and has no physical meaning). A spread of lamp rows is
what tells a reversed readout from a clock offset or a readout-time error.
Default magnitude: 1, the error itself (a binary fault, not a drift).
"""

from __future__ import annotations

from dataclasses import replace

from effects.base import Effect, Param, register
from scenes.shutter import rendered_row_start_s


@register
class ReadoutDirection(Effect):
    name = "readout_direction"
    summary = "rows read in the opposite order to the declared readout direction"
    source = "sensor vertical-flip read modes; cameras mounted upside down (a binary fault)"
    params = (
        Param(
            "reversed",
            1.0,
            "1",
            0.0,
            1.0,
            "1 = true readout order opposite to the declared one (render: >= 0.5)",
        ),
    )

    fit_choices = {"reversed": (0.0, 1.0)}

    def plan(self, cfg, track, plan):
        if self["reversed"] < 0.5:
            return plan
        sh = cfg.shutter
        flipped = "bottom_to_top" if sh.direction == "top_to_bottom" else "top_to_bottom"
        starts = rendered_row_start_s(replace(sh, direction=flipped), cfg.camera.height_px)
        return plan.retimed(starts)

    def model(self, fm) -> None:
        # Believed row start: a weight w of the opposite readout order (scored at 0 and 1 only).
        w, inner = self["reversed"], fm.row_start
        if w > 0:
            fm.row_start = lambda v: (
                (1 - w) * inner(v) + w * fm.declared_row_start(v, reversed_order=True)
            )
