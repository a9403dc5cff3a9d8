"""End-to-end estimation on analytic rolling-shutter datasets: the physics checks of issue 3,
the per-frame statuses, the results files and the CLI."""

import json
import subprocess
import sys

import numpy as np
import pytest

from estimate import cli
from estimate.detect import detect_lamps
from estimate.evaluate import evaluate
from estimate.measure import observe_frame
from estimate.synthetic import SynthSetup, SynthTrack, render_signal, write_synthetic_dataset
from estimate.track import continuous_track

FPS = 36.0


def centred(ve, vt, gap=8.0, n=5):
    """A track whose gap is ``gap`` at its middle frame (closing and opening alike)."""
    tmid = (n - 1) / 2 / FPS
    return SynthTrack(ve, vt, gap - (vt - ve) * tmid, 0.0, n)


SPEEDS = [(0, 0), (0, 0), (15, 0), (0, 15), (30, 0), (30, 0)]


def _run(tmp_path, name, setup, tracks, **kw):
    ds = tmp_path / name
    write_synthetic_dataset(ds, setup, tracks, name=name)
    summary, out = evaluate(ds, tmp_path / f"res-{name}", **kw)
    import csv

    with open(out / "frames.csv") as f:
        rows = list(csv.DictReader(f))
    return summary, out, rows


def _f(r, k):
    return float(r[k])


def _analytic_capture_offset(setup, gap_fn, t_frame, readout_dir):
    """Mid-exposure instant of the row the lamp centre images on, relative to t_frame, s.

    Written out for zero attitude: v = cy - f (z_lamp - z_cam) / x(t); row time from the stated
    line timing (T/H, first_row_start); fixed point since x depends on the instant."""
    H = setup.height_px
    lt = setup.readout_s / H
    dt = 0.0
    for _ in range(5):
        v = H / 2 - setup.f_px * (setup.lamp_height_m - setup.camera_height_m) / gap_fn(
            t_frame + dt
        )
        row = v - 0.5
        k = row if readout_dir == "top_to_bottom" else H - 1 - row
        dt = k * lt + setup.exposure_s / 2
    return dt


@pytest.fixture(scope="module")
def noisy(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("noisy")
    setup = SynthSetup(noise_sigma=0.02, seed=5, lamp_height_m=0.5)
    return (setup,) + _run(tmp, "noisy", setup, [centred(*s) for s in SPEEDS])


def test_uncompensated_error_is_v_rel_times_capture_delay(noisy):
    setup, summary, out, rows = noisy
    tracks = [centred(*s) for s in SPEEDS]
    checked = 0
    for r in rows:
        tr = tracks[int(r["track"])]
        v_rel = tr.target_speed_mps - tr.ego_speed_mps
        if abs(v_rel) < 10:
            continue

        def gap(t):
            return tr.gap_m + v_rel * (t - tr.t0_s)

        dt = _analytic_capture_offset(setup, gap, _f(r, "t_frame_s"), "top_to_bottom")
        predicted = abs(v_rel) * dt
        assert abs(_f(r, "err_unc_x_m")) == pytest.approx(predicted, rel=0.10)
        checked += 1
    assert checked == 20


def test_compensated_error_is_flat_with_speed(noisy):
    setup, summary, out, rows = noisy
    comp = summary["methods"]["compensated"]
    e0 = comp["0-2.5"]["position"]["rms"]
    e30 = comp["27.5-32.5"]["position"]["rms"]
    assert e30 <= 1.5 * e0
    unc = summary["methods"]["uncompensated"]
    assert unc["27.5-32.5"]["position"]["rms"] > 20 * e30  # the paper's finding
    assert unc["27.5-32.5"]["position"]["rms"] > 1.8 * unc["12.5-17.5"]["position"]["rms"]


@pytest.mark.slow
def test_continuous_time_is_within_1p5_of_its_bound_at_every_speed(tmp_path):
    """Issue 3's goal, as a statistic: 20 independent tracks per speed (the error of a track's
    frames is dominated by its one velocity estimate, so tracks, not frames, are the samples:
    the per-bin RMS ratio then scatters by ~16 %, and 1.5 is 3 of those above 1)."""
    setup = SynthSetup(noise_sigma=0.02, seed=0)
    tracks = [centred(v, 0, n=4) for v in (0, 15, 30) for _ in range(20)]
    summary, _, _ = _run(tmp_path, "many", setup, tracks, plots=False)
    ratios = {b: v["continuous_rms_over_bound"] for b, v in summary["cramer_rao_bound"].items()}
    assert set(ratios) == {"0-2.5", "12.5-17.5", "27.5-32.5", "all"}
    assert all(x is not None and x <= 1.5 for x in ratios.values()), ratios
    assert summary["goal"]["met"] is True
    # The measured pixel-noise scale is the injected one (0.02), within 10 %.
    assert summary["measured_centroid_noise"]["sigma_px"] == pytest.approx(0.02, rel=0.10)
    # Beyond the paper: the continuous-time estimator beats the per-frame compensated one.
    m = summary["methods"]
    assert m["continuous"]["all"]["position"]["rms"] < m["compensated"]["all"]["position"]["rms"]


@pytest.mark.slow
def test_swapping_readout_direction_in_data_and_model_changes_nothing(tmp_path):
    base = SynthSetup(lamp_height_m=0.5)
    tracks = [centred(0, 0), centred(30, 0)]
    _, _, a = _run(tmp_path, "t2b", base, tracks)
    _, _, b = _run(
        tmp_path, "b2t", SynthSetup(lamp_height_m=0.5, direction="bottom_to_top"), tracks
    )
    for ra, rb in zip(a, b):
        assert ra["frame_id"] == rb["frame_id"]
        for m in ("comp", "ct"):
            ea, eb = _f(ra, f"err_{m}_m"), _f(rb, f"err_{m}_m")
            assert ea < 0.006 and eb < 0.006
            da = np.array([_f(ra, f"{m}_{c}_m") - _f(rb, f"{m}_{c}_m") for c in "xyz"])
            assert np.linalg.norm(da) < 0.006
    # ... while the swap does change the raw capture times and uncompensated positions at speed.
    moving = [(ra, rb) for ra, rb in zip(a, b) if ra["track"] == "1"]
    assert all(abs(_f(ra, "unc_x_m") - _f(rb, "unc_x_m")) > 0.2 for ra, rb in moving)


def test_swapping_direction_in_the_data_only_is_detected_as_error(tmp_path):
    """Negative control: frames rendered bottom-to-top but declared top-to-bottom."""
    setup_data = SynthSetup(lamp_height_m=0.5, direction="bottom_to_top")
    tr = centred(30, 0)
    ds = tmp_path / "lie"
    write_synthetic_dataset(ds, setup_data, [tr], name="lie")
    from frames.exr import read_frame, write_frame
    import dataclasses

    for p in sorted((ds / "frames").glob("*.exr")):
        f = read_frame(p)
        write_frame(p, dataclasses.replace(f.meta, readout_direction="top_to_bottom"), f.rgb)
    summary, _ = evaluate(ds, tmp_path / "res-lie", plots=False)
    assert summary["methods"]["compensated"]["all"]["position"]["rms"] > 0.1


@pytest.mark.slow
def test_crb_matches_monte_carlo_scatter_of_the_continuous_estimator():
    """Over independent noise draws the estimator's scatter is close to its bound (efficient),
    and never far below it (the bound is a bound)."""
    setup = SynthSetup(noise_sigma=0.05)
    tr = centred(15, 0, n=4)
    lamps = {"separation_m": 1.0}
    log = {"imu_yaw_deg": 0.0, "imu_pitch_deg": 0.0, "imu_roll_deg": 0.0, "speedometer_mps": 15.0}
    rng = np.random.default_rng(11)
    est, bounds = [], []
    for _ in range(40):
        obs = []
        for k in range(tr.n_frames):
            meta = setup.meta(f"f{k}", tr.t0_s + k / FPS)
            det = detect_lamps(render_signal(setup, meta, tr, rng))
            assert det.usable
            obs.append(observe_frame(det, meta, log, lamps))
        ct = continuous_track(obs)
        from estimate.crb import measured_sigma, bound_cov

        sig, _ = measured_sigma(ct["residual_px"], ct["var_factor"], ct["n_params"])
        est.append(ct["mid"][1])
        bounds.append(bound_cov(ct["J1"] / sig**2, ct["G"][1]))
    est = np.array(est)
    scatter = np.sqrt(np.trace(np.cov(est.T)))
    bound = np.sqrt(np.mean([np.trace(b) for b in bounds]))
    # 40 draws: the ratio itself scatters by ~15 %.
    assert 0.6 < scatter / bound < 1.5, (scatter, bound)


def test_bad_frames_get_statuses_and_the_run_goes_on(tmp_path):
    setup = SynthSetup()
    ds = tmp_path / "bad"
    write_synthetic_dataset(
        ds,
        setup,
        [centred(0, 0, n=6)],
        name="bad",
        log_overrides={"t000_f00003": {"__drop__": True}},
    )
    (ds / "frames" / "t000_f00001.exr").write_bytes(b"not an exr at all")
    from frames.exr import read_frame, write_frame

    f = read_frame(ds / "frames" / "t000_f00002.exr")
    rgb = f.rgb.copy()
    rgb[120, 158, 0] = np.nan  # inside the left lamp
    write_frame(ds / "frames" / "t000_f00002.exr", f.meta, rgb)
    f = read_frame(ds / "frames" / "t000_f00004.exr")
    write_frame(ds / "frames" / "t000_f00004.exr", f.meta, np.zeros_like(f.rgb))
    (ds / "frames" / "t000_f00005.exr").unlink()
    summary, out = evaluate(ds, tmp_path / "res-bad")
    assert summary["status_counts"] == {
        "ok": 1,
        "unreadable": 1,
        "nan_pixels": 1,
        "no_log_row": 1,
        "no_lamps": 1,
        "missing_frame": 1,
    }
    assert summary["n_frames"] == 6 and summary["n_usable"] == 1
    text = (out / "frames.csv").read_text()
    assert text.count("\n") == 7
    assert "not a readable OpenEXR" in text or "not an OpenEXR" in text


def test_results_files_and_summary_layout(noisy):
    setup, summary, out, rows = noisy
    s = json.loads((out / "summary.json").read_text())
    for m in ("uncompensated", "compensated", "continuous"):
        for b in ("0-2.5", "12.5-17.5", "27.5-32.5", "all"):
            e = s["methods"][m][b]
            assert e["count"] > 0
            for comp in ("position", "longitudinal", "lateral"):
                assert set(e[comp]) == {"rms", "median", "p95"}
                assert e[comp]["median"] <= e[comp]["p95"] + 1e-15
    for png in ("fig3_error_vs_speed.png", "error_long_lat.png"):
        data = (out / png).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000
    assert not list(out.glob(".tmp-*"))


def test_summary_by_distance_with_bias_and_per_track_bias(noisy):
    """Distance bins, bias next to RMS, per-track mean error against the per-frame bound: the
    numbers recomputed here from frames.csv."""
    setup, summary, out, rows = noisy
    s = json.loads((out / "summary.json").read_text())
    use = [r for r in rows if r["usable"] == "True"]
    assert all(r["lamp_centres"] == "fit" for r in use)  # 2.2 px lamps: fitted
    d = s["by_distance"]["methods"]["continuous"]
    near = [r for r in use if abs(float(r["true_x_m"])) < 10.0]
    assert d["0-10"]["count"] == len(near) > 0
    assert d["0-10"]["bias_m"]["x"] == pytest.approx(np.mean([_f(r, "err_ct_x_m") for r in near]))
    assert s["methods"]["compensated"]["all"]["bias_m"]["y"] == pytest.approx(
        np.mean([_f(r, "err_comp_y_m") for r in use])
    )
    assert s["by_distance"]["cramer_rao_bound"]["0-10"]["frame"]["longitudinal"] > 0
    tracks = s["per_track_bias"]
    assert len(tracks) == len(SPEEDS)
    t0 = [r for r in use if r["track"] == "0"]
    b = np.sqrt(np.mean([_f(r, "crb_frame_x_m") ** 2 for r in t0]))
    assert tracks[0]["mean_err_ct_x_over_bound"] == pytest.approx(
        abs(np.mean([_f(r, "err_ct_x_m") for r in t0])) / b
    )
    assert s["track_bias_goal"]["worst_ratio"] == max(t["worst_ratio"] for t in tracks)
    data = (out / "error_vs_distance.png").read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000


def test_cli_prints_headline_and_exits_2_for_a_missing_dataset(tmp_path, capsys, noisy):
    assert cli.main(["--dataset", str(tmp_path / "nope")]) == 2
    err = capsys.readouterr().err
    assert "no such dataset folder" in err
    setup, summary, out, rows = noisy
    ds = out.parent / "noisy"
    assert cli.main(["--dataset", str(ds), "--out", str(tmp_path / "o"), "-q", "--no-plots"]) == 0
    text = capsys.readouterr().out
    assert "uncompensated" in text and "27.5-32.5" in text and "ok 30" in text


def test_cli_help_does_not_import_numpy():
    code = (
        "import sys; from estimate import cli\n"
        "try:\n    cli.main(['--help'])\nexcept SystemExit:\n    pass\n"
        "assert 'numpy' not in sys.modules and 'cv2' not in sys.modules"
    )
    subprocess.run([sys.executable, "-c", code], check=True, capture_output=True)


def test_camera_attitude_from_the_imu_and_lateral_offsets(tmp_path):
    """Yaw, pitch and roll from the IMU log and a target off-centre: still compensated."""
    setup = SynthSetup(yaw_deg=2.0, pitch_deg=-1.5, roll_deg=3.0, noise_sigma=0.01)
    tmid = 2 / FPS
    tracks = [
        SynthTrack(0, 0, 8.0, 0.5, 5),
        SynthTrack(30, 0, 8.0 + 30 * tmid, -0.4, 5),
        SynthTrack(10, 25, 8.0 - 15 * tmid, 0.3, 5),
    ]
    summary, _, rows = _run(tmp_path, "att", setup, tracks, plots=False)
    assert summary["status_counts"] == {"ok": 15}
    for m in ("compensated", "continuous"):
        assert summary["methods"][m]["all"]["position"]["p95"] < 0.012
    assert summary["methods"]["uncompensated"]["27.5-32.5"]["longitudinal"]["rms"] > 1.0


def test_estimation_never_imports_the_renderer():
    code = (
        "import sys, estimate.evaluate, estimate.plots, bench.estimation, estimate.cli\n"
        "assert not any(m.split('.')[0] in ('mitsuba', 'drjit', 'render') for m in sys.modules)"
    )
    subprocess.run([sys.executable, "-c", code], check=True, capture_output=True)


def test_dataset_without_truth_is_estimated_not_scored(tmp_path, capsys):
    ds = tmp_path / "real"
    write_synthetic_dataset(ds, SynthSetup(), [centred(30, 0, n=3)], name="real")
    (ds / "truth.csv").unlink()
    (ds / "dataset.json").unlink()  # a real camera's folder: paper lamps assumed
    assert cli.main(["--dataset", str(ds), "--out", str(tmp_path / "o")]) == 0
    text = capsys.readouterr().out
    assert "not scored" in text and "assuming the paper's lamps" in text
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["has_truth"] is False and s["status_counts"] == {"ok": 3}
    assert s["methods"]["compensated"]["27.5-32.5"]["count"] == 3  # binned by estimated v_rel


def test_declared_pixel_noise_sets_the_bounds_and_matches_the_residuals(tmp_path):
    """With the camera's noise declared (here the synthetic frames' Gaussian 0.02), the bounds
    use it, and the continuous fits' residual scale measured beside it agrees (the fitted
    centres' variances are right)."""
    from estimate.pixel_noise import PixelNoise

    setup = SynthSetup(noise_sigma=0.02, seed=3, lamp_height_m=0.5)
    summary, out, rows = _run(
        tmp_path,
        "declared",
        setup,
        [centred(15, 0, n=6), centred(0, 0, n=6)],
        pixel_noise=PixelNoise(read_var=0.02**2),
        plots=False,
    )
    b = summary["bound_noise"]
    assert b["source"] == "declared" and b["sigma_px"] == pytest.approx(0.02)
    assert b["measured_over_declared"] == pytest.approx(1.0, abs=0.25)
    assert summary["pixel_noise"]["frames_by_lamp_centres"] == {"fit": 12}


def test_pixel_noise_flag_declares_the_camera_and_names_a_bad_file(tmp_path, capsys):
    """`v2v evaluate --pixel-noise FILE`: the declared photon-transfer curve reaches the fits
    and the summary (read variance = (read noise^2 + gain^2 / 12) / k^2, gain = full well /
    (2^bits - 1)); a bad file stops the run before any frame is read, naming file and field."""
    ds = tmp_path / "cam"
    write_synthetic_dataset(
        ds,
        SynthSetup(noise_sigma=0.02, seed=5, lamp_height_m=0.5),
        [centred(15, 0, n=3)],
        name="cam",
    )
    bad = tmp_path / "bad_noise.json"
    bad.write_text(
        '{"electrons_per_radiance": 1000, "read_noise_e": 20, "full_well_e": 0, "adc_bits": 16}'
    )
    assert cli.main(["--dataset", str(ds), "--pixel-noise", str(bad), "-q"]) == 2
    err = capsys.readouterr().err
    assert "bad_noise.json" in err and "full_well_e = 0" in err, err
    assert cli.main(["--dataset", str(ds), "--pixel-noise", str(tmp_path / "nope.json")]) == 2
    assert "nope.json: no such file" in capsys.readouterr().err
    good = tmp_path / "imx.json"
    good.write_text(
        '{"electrons_per_radiance": 1000, "read_noise_e": 20, "full_well_e": 60000, "adc_bits": 16}'
    )
    out = tmp_path / "o"
    assert (
        cli.main(
            [
                "--dataset",
                str(ds),
                "--out",
                str(out),
                "--pixel-noise",
                str(good),
                "--no-plots",
                "-q",
            ]
        )
        == 0
    )
    s = json.loads((out / "summary.json").read_text())
    gain = 60000 / (2**16 - 1)
    assert s["pixel_noise"]["read_var"] == pytest.approx((20**2 + gain**2 / 12) / 1000**2)
    assert "imx.json" in s["pixel_noise"]["source"] and s["status_counts"] == {"ok": 3}
