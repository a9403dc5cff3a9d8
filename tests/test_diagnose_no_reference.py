"""Recordings without a reference: frames and vehicle logs alone (v2v import-frames with no
truth.csv), diagnosed with the target's trajectory fitted (diagnose/reference_free.py); and the
same recording with a GNSS-style reference (frames/reference.py).

The recording: two constant-speed tracks of 8 frames each at 0.5 frames/s (14 s per track; the
small preset, 360 x 240), the target 20 -> 6 m ahead closing at 1 m/s, then 8 -> 22 m in the
next lane opening at 1 m/s."""

import json
import subprocess

import numpy as np
import pytest

from _datasets import export_as_camera, render_small

TRACKS = [
    {
        "ego": {"speed_mps": 20.0},
        "target": {"start_x_m": 20.0, "lateral_m": 0.0, "speed_mps": 19.0},
        "n_frames": 8,
    },
    {
        "ego": {"speed_mps": 19.0},
        "target": {"start_x_m": -22.0, "lateral_m": 1.0, "speed_mps": 20.0},
        "n_frames": 8,
        "t0_s": 30.0,
    },
]
SETS = ["shutter.frame_rate_hz=0.5", "camera.mount_height_m=1.2", f"tracks={json.dumps(TRACKS)}"]
CLOCK_OFFSET_S = 0.05  # 5 cm at the 1 m/s relative speed: well above the position noise
# Hidden LED flicker (issue 10): its phase at frames 2 s apart repeats every 0.5 Hz, over the
# 44 s the two tracks span every 0.006 Hz: found by led_pwm's span-following search.
FLICKER = {"freq_hz": 200.0, "duty": 0.5, "phase_cycles": 0.3}
CAMERA = {"forward_m": 0.0, "left_m": 0.0, "height_m": 1.2}


def _render(root, name, effects):
    return render_small(root / name, SETS, effects)


def gnss_samples(tracks, rate_hz=10.0, margin_s=1.0, frame_rate_hz=0.5):
    """gnss.csv rows of both vehicles over each track (constant speed along +x, straight road:
    x = x0 + v t, heading 0), written here from the track list, not from the renderer."""
    rows = []
    for tr in tracks:
        t0 = tr.get("t0_s", 0.0)
        t1 = t0 + (tr["n_frames"] - 1) / frame_rate_hz
        for t in map(float, np.arange(t0 - margin_s, t1 + margin_s + 1e-9, 1 / rate_hz)):
            for veh in ("ego", "target"):
                v = tr[veh]
                rows.append(
                    f"{veh},{t!r},{v.get('start_x_m', 0.0) + v['speed_mps'] * t!r},"
                    f"{v.get('lateral_m', 0.0)!r},{v['speed_mps']!r},0.0"
                )
    return "vehicle,t_s,x_m,y_m,speed_mps,heading_deg\n" + "\n".join(rows) + "\n"


def _import(v2v_cmd, rec, out, *extra):
    p = subprocess.run(
        v2v_cmd
        + [
            "import-frames",
            "--images",
            str(rec / "images"),
            "--camera",
            str(rec / "camera.json"),
            "--logs",
            str(rec / "logs.csv"),
            "--lamps",
            str(rec / "lamps.json"),
            "--out",
            str(out),
            "--quiet",
            *extra,
        ],
        capture_output=True,
        text=True,
    )
    assert p.returncode == 0, p.stderr
    return out


def _diagnose(ds, out):
    from diagnose.pipeline import run

    r = run(ds, "paper", out, n_null=1, images=0, quiet=True)
    r["report_dir"] = str(out)
    return r


@pytest.fixture(scope="module")
def recordings(tmp_path_factory, v2v_cmd):
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    root = tmp_path_factory.mktemp("noref")
    rendered = {
        "clean": _render(root, "clean", []),
        "clock": _render(
            root, "clock", [{"name": "clock_offset", "params": {"offset_s": CLOCK_OFFSET_S}}]
        ),
        "flicker": _render(root, "flicker", [{"name": "led_pwm", "params": FLICKER}]),
    }
    ds = {}
    for name, src in rendered.items():
        export_as_camera(src, root / f"rec_{name}")
        ds[name] = _import(v2v_cmd, root / f"rec_{name}", root / f"{name}_imported")
    rec = root / "rec_clock"
    (rec / "gnss.csv").write_text(gnss_samples(TRACKS))
    (rec / "vehicle.json").write_text(
        json.dumps({"camera": CAMERA, "lamps": {"forward_m": 0.0, "left_m": 0.0}})
    )
    ds["gnss"] = _import(
        v2v_cmd,
        rec,
        root / "gnss_imported",
        "--gnss",
        str(rec / "gnss.csv"),
        "--vehicle",
        str(rec / "vehicle.json"),
    )
    with ProcessPoolExecutor(
        max_workers=2, mp_context=multiprocessing.get_context("spawn")
    ) as pool:
        # the flicker recording (its per-track search) is the longest: first, not left alone last
        order = ["flicker"] + [n for n in ds if n != "flicker"]
        futures = {n: pool.submit(_diagnose, ds[n], root / f"report_{n}") for n in order}
        out = {n: f.result() for n, f in futures.items()}
    out["rendered"] = rendered
    return out


@pytest.mark.slow
def test_clean_recording_without_a_reference_flags_nothing(recordings):
    r = recordings["clean"]
    assert r["summary"]["reference"] == "none"
    v = r["summary"]["verdict"]
    assert not v["model_fails"] and v["attributed"] == [] and v["unexplained"] is None
    assert r["chosen"] == [] and r["ranking"], r["ranking"]
    assert r["summary"]["chi2_dof"] < 2.0
    # the table is computed, written and shown
    from pathlib import Path

    out = Path(r["report_dir"])
    table = json.loads((out / "diagnosis.json").read_text())["observability"]
    assert {row["effect"] for row in table} >= {"clock_offset", "readout_time", "led_pwm"}
    # On constant-speed tracks a readout error shifts each lamp's capture time by the nearly
    # constant row it sits on: the fitted start absorbs it (a reference would pin it).
    readout = next(row for row in table if row["effect"] == "readout_time")
    assert readout["verdict"] == "not observable without a reference", readout
    assert readout["sigma_without_reference"] > 10 * readout["sigma_with_reference"]
    html = (out / "report.html").read_text()
    assert "<h2>Observability</h2>" in html and "not observable without a reference" in html


@pytest.mark.slow
def test_hidden_clock_offset_is_not_observable_and_not_attributed(recordings):
    r = recordings["clock"]
    v = r["summary"]["verdict"]
    assert "clock_offset" in v["not_observable_without_reference"]
    assert v["attributed"] == [] and not v["model_fails"]
    assert "clock_offset" not in [x["effect"] for x in r["ranking"]]
    row = next(x for x in r["observability"] if x["effect"] == "clock_offset")
    assert row["unabsorbed_share"] < 0.05 and not row["observable"]
    # ... while a reference would pin it: its sigma with the trajectory known is small
    assert row["sigma_with_reference"] < 0.1 * CLOCK_OFFSET_S


@pytest.mark.slow
def test_hidden_flicker_on_a_sparse_long_recording_is_found_without_a_reference(recordings):
    r = recordings["flicker"]
    assert r["summary"]["reference"] == "none"
    top = r["ranking"][0]
    assert top["effect"] == "led_pwm", [(x["effect"], x["delta_bic"]) for x in r["ranking"][:3]]
    assert abs(top["values"]["freq_hz"] - FLICKER["freq_hz"]) <= 0.2 * FLICKER["freq_hz"], top[
        "values"
    ]
    assert top["search_trials"] > 1e5  # the search's own size, counted against it
    assert "led_pwm" in [c["effect"] for c in r["chosen"]]
    # chi^2/dof 257 -> 14 measured; not attributed (the verdict wants < 2): at the true waveform
    # it is 12.6 on these frames (lamps cut to slivers of 2-4 rows, the trajectory fitted)
    assert r["ladder"][1]["chi2_dof"] < 0.1 * r["ladder"][0]["chi2_dof"]


@pytest.mark.slow
def test_a_clock_offset_is_a_time_shift_no_frame_can_see(recordings):
    # Closed form: the camera's frames are the same images (same seed), its logs are the clean
    # ones shifted by the offset; on constant-speed tracks x(t - d) = (x0 - v d) + v t, so the
    # fitted trajectory absorbs it and the model fits both recordings alike.
    from frames.exr import read_frame
    from frames.tables import read_logs

    a, b = (recordings["rendered"][n] for n in ("clean", "clock"))
    for f in sorted((a / "frames").glob("*.exr")):
        assert np.array_equal(read_frame(f).rgb, read_frame(b / "frames" / f.name).rgb), f.name
    la, lb = read_logs(a / "logs.csv"), read_logs(b / "logs.csv")
    assert np.allclose(lb["t_frame_s"] - la["t_frame_s"], CLOCK_OFFSET_S, atol=1e-12)
    ca, cb = (recordings[n]["summary"]["chi2_dof"] for n in ("clean", "clock"))
    assert abs(ca - cb) <= 1e-6 * ca, (ca, cb)


@pytest.mark.slow
def test_a_gnss_reference_finds_the_clock_offset_again(recordings):
    r = recordings["gnss"]
    assert r["summary"]["reference"] == "truth.csv"
    top = r["ranking"][0]
    assert top["effect"] == "clock_offset", [
        (x["effect"], x["delta_bic"]) for x in r["ranking"][:3]
    ]
    assert abs(top["values"]["offset_s"] - CLOCK_OFFSET_S) <= 0.2 * CLOCK_OFFSET_S, top["values"]
    assert "clock_offset" in r["summary"]["verdict"]["attributed"]


def test_gnss_rows_follow_the_vehicle_geometry():
    # A target heading +y (90 deg) at (10, 2): its lamps' midpoint 1 m behind its point is at
    # (10, 1); the lamps lie across its heading, left (+y of the vehicle) = -x of the world.
    from frames.reference import truth_rows

    def tab(x, y, h):
        return {
            "t_s": np.array([0.0, 1.0]),
            "x_m": np.array([x, x]),
            "y_m": np.array([y, y]),  # noqa: E731
            "speed_mps": np.zeros(2),
            "heading_deg": np.array([h, h]),
        }

    geo = {
        "camera": {"forward_m": 1.5, "left_m": 0.2, "height_m": 1.3},
        "lamps": {"forward_m": -1.0, "left_m": 0.0},
    }
    logs = {"frame_id": np.array(["a", "late"], dtype=object), "t_frame_s": np.array([0.5, 2.0])}
    rows, skipped = truth_rows(
        {"ego": tab(0.0, 0.0, 0.0), "target": tab(10.0, 2.0, 90.0)},
        geo,
        {"separation_m": 1.0, "height_m": 0.8},
        logs,
    )
    assert list(skipped) == ["late"] and "outside the reference samples" in skipped["late"]
    (r,) = rows
    assert (r["cam_x_m"], r["cam_y_m"], r["cam_z_m"]) == pytest.approx((1.5, 0.2, 1.3))
    assert (r["lamp_left_x_m"], r["lamp_left_y_m"]) == pytest.approx((9.5, 1.0))
    assert (r["lamp_right_x_m"], r["lamp_right_y_m"]) == pytest.approx((10.5, 1.0))
    assert (r["rel_x_m"], r["rel_y_m"], r["rel_z_m"]) == pytest.approx((8.5, 0.8, -0.5))


@pytest.mark.parametrize(
    "text, message",
    [
        ("vehicle,t_s,x_m,y_m,speed_mps\n", "missing column(s) heading_deg"),
        ("vehicle,t_s,x_m,y_m,speed_mps,heading_deg\nbus,0,0,0,0,0\n", "vehicle = 'bus'"),
        ("vehicle,t_s,x_m,y_m,speed_mps,heading_deg\nego,0,nan,0,0,0\n", "column x_m = 'nan'"),
        (
            "vehicle,t_s,x_m,y_m,speed_mps,heading_deg\nego,0,0,0,0,0\nego,1,0,0,0,0\ntarget,0,0,0,0,0\n",
            "1 sample(s) of vehicle 'target'",
        ),
    ],
)
def test_bad_gnss_file_is_a_clear_error(tmp_path, text, message):
    from frames.errors import DatasetError
    from frames.reference import read_gnss

    p = tmp_path / "gnss.csv"
    p.write_text(text)
    with pytest.raises(DatasetError, match=message.replace("(", r"\(").replace(")", r"\)")):
        read_gnss(p)
