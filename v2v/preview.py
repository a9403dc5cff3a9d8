"""``v2v show``: look at a frame (or a whole dataset) without writing glue code.

  v2v show FRAME.exr [--out PNG]             one frame: tone-mapped, lamps marked, row timing
  v2v show --dataset DIR [--out PNG]         a contact sheet of every frame

The frame is linear radiance (W m^-2 sr^-1, docs/dataset-layout.md). The preview maps it with a
logarithm so that three decades below the brightest pixel stay visible and nothing clips
(tail lamps stay red instead of white); the same map is used for every tile of a contact sheet,
so tiles compare (frames.display). Detected lamps are marked with a cross at the centroid and
their bounding box: the drawing takes the detector as an argument, and the command passes the
one ``evaluate`` uses (estimate.detect.detect_lamps); the strip on the right is the row timing
from the header: each row's exposure start relative to the frame timestamp, with the rows each
lamp spans and their mean capture time.

Exit status: 0 written, 1 some frames of a contact sheet unreadable (shown as such, counted),
2 bad arguments or an unreadable single frame.

(The module is v2v.preview, not v2v.show: importing a submodule named show would replace
the function v2v.show on the package.)
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from frames.dataset import open_dataset
from frames.errors import DatasetError
from frames.exr import read_frame
from frames.display import DECADES, tone_map, write_png

LAMP_BGR = (255, 255, 0)  # cyan: cross and box of a detected lamp (not a colour lamps have)
TEXT_BGR = (235, 235, 235)
PANEL_BGR = (40, 40, 40)
STRIP_W = 230  # row-timing strip width, display px
HEADER_H = 66
FONT = 0  # cv2.FONT_HERSHEY_SIMPLEX


@dataclass
class LampMark:
    """One detected lamp as drawn: centroid and box in frame pixels, the rows it spans and the
    mean exposure-start of those rows relative to t_frame_s (s)."""

    u_px: float
    v_px: float
    bbox: tuple
    row_first: int
    row_last: int
    t_rows_s: float


def lamp_marks(frame, detect) -> tuple[list[LampMark], str]:
    """The lamps `detect` finds in the frame's detection channel, as drawn; returns (marks,
    status). detect: signal (H, W) -> a detection with .left, .right (or None), .blobs (each
    with .u, .v, .bbox, .rows) and .status, as estimate.detect.detect_lamps returns."""
    det = detect(frame.signal)
    starts = frame.meta.row_start_s()
    marks = []
    for b in (det.left, det.right) if det.left is not None else det.blobs[:2]:
        rows = b.rows if b.rows.size else np.array([int(round(b.v))])
        marks.append(
            LampMark(
                b.u,
                b.v,
                tuple(int(x) for x in b.bbox),
                int(rows[0]),
                int(rows[-1]),
                float(starts[rows].mean()),
            )
        )
    return marks, det.status


def _scale_for(width_px: int) -> float:
    """Display scale: small frames enlarged to >= 720 px wide, big ones shrunk to <= 1600."""
    if width_px < 720:
        return float(math.ceil(720 / width_px))
    return min(1.0, 1600 / width_px)


def _put(img, text, xy, size=0.45, color=TEXT_BGR, thick=1):
    import cv2

    cv2.putText(img, text, (int(xy[0]), int(xy[1])), FONT, size, color, thick, cv2.LINE_AA)


def frame_preview(frame, marks: list[LampMark], status: str, white: float | None = None):
    """The annotated preview of one frame, BGR uint8 (H', W', 3), and the display scale (the
    frame's pixel (u, v) is at (u * scale, HEADER_H + v * scale) in the preview)."""
    import cv2

    m = frame.meta
    scale = _scale_for(m.width_px)
    shown = cv2.cvtColor(tone_map(frame.rgb, white), cv2.COLOR_RGB2BGR)
    w, h = int(round(m.width_px * scale)), int(round(m.height_px * scale))
    shown = cv2.resize(
        shown, (w, h), interpolation=cv2.INTER_NEAREST if scale > 1 else cv2.INTER_AREA
    )
    for k, mk in enumerate(marks):
        x0, y0, bw, bh = mk.bbox
        cv2.rectangle(
            shown,
            (int(x0 * scale), int(y0 * scale)),
            (int((x0 + bw) * scale), int((y0 + bh) * scale)),
            LAMP_BGR,
            1,
        )
        c = (int(round((mk.u_px + 0.5) * scale - 0.5)), int(round((mk.v_px + 0.5) * scale - 0.5)))
        cv2.drawMarker(shown, c, LAMP_BGR, cv2.MARKER_CROSS, max(9, int(4 * scale)), 1)
    zooms = [_zoom(frame.rgb, mk, white) for mk in marks]
    zoom_h = max((z.shape[0] for z in zooms), default=0)
    canvas = np.full(
        (HEADER_H + h + 24 + (zoom_h + 24 if zooms else 0), w + STRIP_W, 3), PANEL_BGR, np.uint8
    )
    canvas[HEADER_H : HEADER_H + h, :w] = shown
    x = 8
    for side, mk, z in zip(("left", "right"), marks, zooms):
        y = HEADER_H + h + 24
        canvas[y + 20 : y + 20 + z.shape[0], x : x + z.shape[1]] = z
        _put(
            canvas,
            f"{side} lamp, zoomed: u = {mk.u_px:.2f}, v = {mk.v_px:.2f} px, rows "
            f"{mk.row_first}-{mk.row_last}",
            (x, y + 14),
            0.42,
        )
        x += max(z.shape[1], 500) + 16
    white_val = (
        white
        if white is not None
        else float(np.nanmax(np.where(np.isfinite(frame.rgb), frame.rgb, 0)))
    )
    _put(
        canvas,
        f"{m.frame_id}   t_frame = {m.t_frame_s:.6f} s ({m.timestamp_ref})   detection: {status}",
        (8, 20),
        0.5,
    )
    shutter = (
        f"rolling, readout {1e3 * m.readout_s:.2f} ms {m.readout_direction}, line "
        f"{1e6 * m.line_time_s:.2f} us"
        if m.shutter_mode == "rolling"
        else "global shutter"
    )
    _put(
        canvas,
        f"{m.width_px} x {m.height_px} px, f = {m.fx_px:g} px; {shutter}; exposure "
        f"{1e3 * m.exposure_s:.3g} ms",
        (8, 40),
    )
    _put(
        canvas,
        f"linear radiance, W m^-2 sr^-1, log display: white = {white_val:.3g}, "
        f"black < {white_val / 10**DECADES:.3g}",
        (8, 58),
    )
    _row_strip(canvas, frame.meta, marks, x0=w, y0=HEADER_H, h=h, scale=scale)
    _put(
        canvas,
        "cyan: detected lamps (centroid +, box); right: row exposure start - t_frame",
        (8, HEADER_H + h + 17),
        0.42,
    )
    return canvas, scale


def _zoom(rgb: np.ndarray, mk: LampMark, white, height_px: int = 160) -> np.ndarray:
    """One lamp enlarged (nearest neighbour) to about height_px, its centroid marked; BGR."""
    import cv2

    x0, y0, bw, bh = mk.bbox
    half = max(bw, bh) // 2 + 4
    cu, cv = int(round(mk.u_px)), int(round(mk.v_px))
    r0, c0 = max(0, cv - half), max(0, cu - half)
    crop = rgb[r0 : cv + half + 1, c0 : cu + half + 1]
    k = max(1, height_px // max(crop.shape[0], 1))
    z = cv2.cvtColor(tone_map(crop, white), cv2.COLOR_RGB2BGR)
    z = cv2.resize(z, (crop.shape[1] * k, crop.shape[0] * k), interpolation=cv2.INTER_NEAREST)
    c = (int(round((mk.u_px - c0) * k - 0.5)), int(round((mk.v_px - r0) * k - 0.5)))
    cv2.drawMarker(z, c, LAMP_BGR, cv2.MARKER_CROSS, max(9, 2 * k), 1)
    return z


def _row_strip(canvas, meta, marks, x0: int, y0: int, h: int, scale: float):
    """Row timing beside the image: a line from the first to the last row's exposure start,
    ticks every quarter of the frame, each lamp's rows as a bar with its mean time."""
    import cv2

    starts = meta.row_start_s()  # (H,) s relative to t_frame_s
    lo, hi = float(starts.min()), float(starts.max())
    span = hi - lo if hi > lo else 1.0
    gx0, gx1 = x0 + 20, x0 + STRIP_W - 20

    def gx(t):
        return int(gx0 + (gx1 - gx0) * ((t - lo) / span if hi > lo else 0.5))

    rows = np.arange(meta.height_px)
    pts = np.stack([[gx(t) for t in starts], y0 + (rows + 0.5) * scale], axis=1).astype(np.int32)
    cv2.polylines(canvas, [pts], False, (180, 180, 180), 1, cv2.LINE_AA)
    _put(canvas, "row start - t_frame, ms", (x0 + 8, y0 - 4), 0.4)
    for q in (0, 0.25, 0.5, 0.75, 1.0):
        r = min(int(q * meta.height_px), meta.height_px - 1)
        y = int(y0 + (r + 0.5) * scale)
        cv2.line(canvas, (gx0 - 6, y), (gx0 - 2, y), TEXT_BGR, 1)
        _put(canvas, f"row {r}: {1e3 * starts[r]:+.2f}", (x0 + 4, min(y + 4, y0 + h - 2)), 0.36)
    for mk in marks:
        ya, yb = int(y0 + mk.row_first * scale), int(y0 + (mk.row_last + 1) * scale)
        x = gx(mk.t_rows_s)
        cv2.rectangle(canvas, (x - 3, ya), (x + 3, max(yb, ya + 1)), LAMP_BGR, -1)
        _put(
            canvas,
            f"{1e3 * mk.t_rows_s:+.3f} ms",
            (min(x + 6, gx1 - 30), (ya + yb) // 2 + 4),
            0.36,
            LAMP_BGR,
        )


def show_frame(path: Path, out: Path, detect) -> dict:
    """Write one frame's preview PNG, the lamps `detect` finds marked (lamp_marks); returns
    what was drawn (frame id, status, lamps, scale). Raises DatasetError for an unreadable
    frame."""
    frame = read_frame(Path(path))
    marks, status = lamp_marks(frame, detect)
    img, scale = frame_preview(frame, marks, status)
    write_png(out, img)
    return {
        "frame_id": frame.meta.frame_id,
        "status": status,
        "scale": scale,
        "lamps": [(mk.u_px, mk.v_px) for mk in marks],
        "out": str(out),
    }


def contact_sheet(dataset: Path, out: Path, detect, columns: int = 6, tile_w: int = 300) -> dict:
    """Every frame of a dataset as a labelled thumbnail, one shared tone map (white = the
    brightest pixel of the dataset), the lamps `detect` finds circled (lamp_marks). An
    unreadable frame is a tile saying so, counted in the result: {"frames", "unreadable":
    {frame_id: reason}, "out"}."""
    import cv2

    ds = open_dataset(Path(dataset))
    tiles, whites, unreadable = {}, [], {}
    for fid, p in ds.frame_paths.items():
        try:
            fr = read_frame(p)
        except DatasetError as e:
            unreadable[fid] = str(e)
            continue
        marks, status = lamp_marks(fr, detect)
        tiles[fid] = (fr, marks, status)
        fin = np.isfinite(fr.rgb)
        if fin.any():
            whites.append(float(fr.rgb[fin].max()))
    white = max(whites) if whites else 1.0
    ids = list(ds.frame_paths)
    columns = max(1, min(columns, len(ids)))
    first = next(iter(tiles.values()), None)
    aspect = first[0].meta.height_px / first[0].meta.width_px if first else 2 / 3
    th = int(round(tile_w * aspect))
    label_h = 18
    rows = math.ceil(len(ids) / columns)
    sheet = np.full((rows * (th + label_h) + 24, columns * tile_w, 3), PANEL_BGR, np.uint8)
    for k, fid in enumerate(ids):
        x, y = (k % columns) * tile_w, (k // columns) * (th + label_h)
        if fid in unreadable:
            _put(sheet, f"{fid}: UNREADABLE", (x + 6, y + label_h + th // 2), 0.45, (80, 80, 255))
            _put(sheet, fid, (x + 4, y + 13), 0.42, (80, 80, 255))
            continue
        fr, marks, status = tiles[fid]
        img = cv2.cvtColor(tone_map(fr.rgb, white), cv2.COLOR_RGB2BGR)
        img = cv2.resize(img, (tile_w - 2, th - 2), interpolation=cv2.INTER_AREA)
        sx = (tile_w - 2) / fr.meta.width_px
        for mk in marks:
            cv2.circle(img, (int(mk.u_px * sx), int(mk.v_px * sx)), 7, LAMP_BGR, 1, cv2.LINE_8)
        sheet[y + label_h + 1 : y + label_h + th - 1, x + 1 : x + tile_w - 1] = img
        color = TEXT_BGR if status == "ok" else (80, 80, 255)
        _put(sheet, f"{fid}  {status}", (x + 4, y + 13), 0.42, color)
    _put(
        sheet,
        f"{ds.name}: {len(ids)} frames, {len(unreadable)} unreadable; log display, white = "
        f"{white:.3g} W m^-2 sr^-1; cyan circles = detected lamps",
        (6, sheet.shape[0] - 7),
        0.42,
    )
    write_png(out, sheet)
    return {"frames": len(ids), "unreadable": unreadable, "out": str(out), "white": white}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="v2v show",
        description=__doc__.replace("``", ""),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("frame", nargs="?", type=Path, help="an EXR frame")
    ap.add_argument("--dataset", type=Path, metavar="DIR", help="a dataset: write a contact sheet")
    ap.add_argument(
        "--out",
        type=Path,
        default=None,
        help="PNG to write (default: FRAME_ID.png, or DATASET_contact.png, here)",
    )
    ap.add_argument("--columns", type=int, default=6, help="contact sheet columns (default 6)")
    a = ap.parse_args(argv)
    if (a.frame is None) == (a.dataset is None):
        ap.error("give either FRAME.exr or --dataset DIR")
    from estimate.detect import detect_lamps  # (cv2: imported after the arguments parse)

    try:
        if a.frame is not None:
            r = show_frame(a.frame, a.out or Path(f"{a.frame.stem}.png"), detect_lamps)
            print(
                f"{r['out']}: {r['frame_id']}, detection {r['status']}, "
                f"{len(r['lamps'])} lamp(s) marked"
            )
            return 0
        r = contact_sheet(
            a.dataset,
            a.out or Path(f"{a.dataset.resolve().name}_contact.png"),
            detect_lamps,
            columns=max(1, a.columns),
        )
    except DatasetError as e:
        print(f"v2v show: error: {e}", file=sys.stderr)
        return 2
    print(f"{r['out']}: {r['frames']} frames, {len(r['unreadable'])} unreadable")
    for fid, why in r["unreadable"].items():
        print(f"unreadable: {why}", file=sys.stderr)
    return 1 if r["unreadable"] else 0


if __name__ == "__main__":
    sys.exit(main())
