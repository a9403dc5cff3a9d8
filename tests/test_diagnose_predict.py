"""The paper's model predicts what clean rendered frames show: lamp sizes and flux under a
rolling shutter that stretches, skews and grows the lamps (a high camera closing fast), and
nothing is flagged on such clean data."""

import warnings

import numpy as np
import pytest

from scenes.config import apply_overrides, load_config
from scenes.presets import preset

# Camera 1.2 m above the lamps, closing at 30 m/s on a stopped target from 10 m to 3.9 m: the
# lamps move down the image at up to a third of the readout's speed (0.1 s over 240 rows).
HIGH = [
    "sweep.ego_speeds_mps=[30]",
    "sweep.target_speeds_mps=[0]",
    "sweep.gaps_m=[8]",
    "sweep.lateral_offsets_m=[0,1.0]",
    "sweep.n_frames=4",
    "camera.mount_height_m=2.0",
]


@pytest.fixture(scope="module")
def high_camera(tmp_path_factory):
    from diagnose.data import load
    from render.dataset import render_dataset

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cfg = load_config(apply_overrides(preset("small"), HIGH))
    root = tmp_path_factory.mktemp("high") / "ds"
    assert not render_dataset(cfg, root, quiet=True).failed
    return root, load(root)


@pytest.mark.slow
def test_rolling_shutter_stretch_skew_and_flux_are_predicted(high_camera):
    from diagnose import predict as P
    from diagnose.frame_model import frame_model
    from diagnose.lamp_image import lamp_image

    _, obs = high_camera
    pr = P.predict(obs, frame_model(obs))
    measured = np.sqrt(obs.m2)  # (N, 2 lamps, u/v) px
    still = lamp_image(
        obs,
        frame_model(obs),
        pr["uv"][..., 1],
        obs.K[:, 0, None] * obs.cfg.lamps.diameter_m / 2 / pr["depth"],
        moments=True,
    )
    still_v = np.sqrt(still[4])
    # The effect is large: the closest frame's lamps are > 40 % taller than a still disk ...
    assert (measured[..., 1] / still_v).max() > 1.4
    # ... and the prediction follows it in size (u: skew, v: stretch) and flux.
    assert np.abs(measured - pr["size"]).max() < 0.04, np.abs(measured - pr["size"]).max()
    lf = np.log(obs.flux / pr["flux"])
    assert np.abs(lf - lf.mean()).max() < 0.03, lf
    assert np.abs(obs.uv - pr["uv"]).max() < 0.1


def _exact_lamp_moments(obs, n, lamp, scale=1, n_sub=16, n_exp=16):
    """Independent reference: the lamp's image as the renderer exposes it, each image row i
    from t_frame + i * readout / H for the exposure (top to bottom, first-row-start stamps,
    asserted), the disk projected at each instant from the truth trajectories (pinhole, zero
    attitude: an exact circle). Returns the continuous centroid (u, v) and the second moments
    + a pixel's 1/12 (px, px^2) of the frame at `scale` x the rendered resolution."""
    cam, sh, lp = obs.cfg.camera, obs.cfg.shutter, obs.cfg.lamps
    assert (sh.direction, sh.line_time_convention, sh.timestamp_ref) == (
        "top_to_bottom",
        "T/H",
        "first_row_start",
    )
    f = scale * cam.focal_mm / (cam.sensor_width_mm / cam.width_px)
    cx, cy, H = scale * cam.width_px / 2, scale * cam.height_px / 2, scale * cam.height_px
    ego, tgt = obs.tracks[obs.track[n]]["ego"], obs.tracks[obs.track[n]]["target"]

    def disk(t):
        Z = tgt["start_x_m"] - ego["start_x_m"] + (tgt["speed_mps"] - ego["speed_mps"]) * t
        X = -(tgt["lateral_m"] + obs.lamp_offsets[lamp, 1] - cam.mount_left_m)
        Y = cam.mount_height_m - lp.height_m
        return cx + f * X / Z, cy + f * Y / Z, f * lp.diameter_m / 2 / Z

    v = obs.uv[n, lamp, 1]  # (where to look: the rows about it)
    r = disk(obs.t_log_s[n] + v * sh.readout_s / H)[2]
    rows = np.arange(int(v - 2.5 * r) - 2, int(v + 2.5 * r) + 3)[:, None, None]
    t = (
        obs.t_log_s[n]
        + rows * sh.readout_s / H
        + (np.arange(n_exp)[:, None] + 0.5) / n_exp * sh.exposure_s
    )
    uc, vc, rad = disk(t)  # (rows, n_exp, 1)
    y = rows + (np.arange(n_sub) + 0.5) / n_sub  # (rows, 1, n_sub)
    half = np.sqrt(np.clip(rad**2 - (y - vc) ** 2, 0, None))
    w = 2 * half
    m = [
        w.sum(),
        (w * uc).sum(),
        (w * y).sum(),
        (w * (uc**2 + half**2 / 3)).sum(),
        (w * y**2).sum(),
    ]
    u_c, v_c = m[1] / m[0], m[2] / m[0]
    return np.array([u_c, v_c]), np.array([m[3] / m[0] - u_c**2, m[4] / m[0] - v_c**2]) + 1 / 12


@pytest.mark.slow
@pytest.mark.parametrize("scale", [1, 10])
def test_fast_lamp_centroid_and_size_match_the_exact_rolling_image(high_camera, scale):
    # The lamps closing at 30 m/s accelerate in the image (1/Z perspective) over the rows and
    # the exposure they are seen in, and grow while exposed. The first-order model (straight
    # track, instantaneous exposure apart from a smear) was off by 0.063 px (v) here and by
    # 0.045 px (u) on the paper camera's 3600 x 2400 (scale 10: this frame model, no render).
    from dataclasses import replace
    from diagnose import predict as P
    from diagnose.frame_model import frame_model

    _, obs = high_camera
    if scale != 1:
        obs = replace(
            obs,
            K=obs.K * scale,
            W=obs.W * scale,
            H=obs.H * scale,
            uv=obs.uv * scale,
            line_time_s=obs.line_time_s / scale,
        )
    pr = P.predict(obs, frame_model(obs))
    ref = [[_exact_lamp_moments(obs, n, lamp, scale) for lamp in (0, 1)] for n in range(obs.n)]
    uv = np.array([[c for c, _ in row] for row in ref])
    size = np.sqrt(np.array([[m2 for _, m2 in row] for row in ref]))
    # (360 x 240: each row's pixels at one instant, against the predictor's continuous rows:
    # 0.005 px in v; the paper camera: 3e-4 px, sizes 2e-3 px of 34 at the closest lamp.)
    tol_uv, tol_size = (0.008, 0.01) if scale == 1 else (0.001, 0.003)
    assert np.abs(pr["uv"] - uv).max() < tol_uv, pr["uv"] - uv
    assert np.abs(pr["size"] - size).max() < tol_size, pr["size"] - size


@pytest.mark.slow
def test_still_lamp_moments_are_exact():
    # Without motion or flicker the sub-line sums give a sharp disk's r^2/4 + 1/12 and area.
    from diagnose.frame_model import FrameModel
    from diagnose.lamp_image import lamp_image

    n = 1
    fm = FrameModel(None, *(np.zeros(n) for _ in range(8)))
    r = np.array([[1.3, 7.0]])
    zero = np.zeros_like(r)
    g, dv, dt, m2u, m2v = lamp_image(
        None, fm, np.full_like(r, 100.0), r, motion=(zero, zero, zero, zero + 1e-5), moments=True
    )
    assert np.allclose(g, 1.0, atol=1e-12) and np.allclose(dv, 0, atol=1e-12)
    assert np.allclose(m2u, r**2 / 4 + 1 / 12, rtol=1e-9)
    assert np.allclose(m2v, r**2 / 4 + 1 / 12, rtol=1e-9)
    # Moving down with the readout at a third of its speed: 1.5 x taller, 1.5 x the light.
    g, dv, _, m2u, m2v = lamp_image(
        None,
        fm,
        np.full_like(r, 100.0),
        r,
        motion=(zero, zero + 1e5 / 3, zero, zero + 1e-5),
        moments=True,
    )
    assert np.allclose(g, 1.5) and np.allclose(m2v, 1.5**2 * r**2 / 4 + 1 / 12)
    assert np.allclose(m2u, r**2 / 4 + 1 / 12)


@pytest.mark.slow
def test_clean_data_from_a_high_camera_flags_nothing(high_camera):
    from diagnose.pipeline import run

    root, _ = high_camera
    r = run(root, "paper", root.parent / "report", n_null=2, images=0, quiet=True)
    v = r["summary"]["verdict"]
    assert r["summary"]["chi2_dof"] < 2.0, r["summary"]["chi2_dof_by_block"]
    assert not v["model_fails"] and v["attributed"] == [] and r["chosen"] == []


@pytest.mark.slow
def test_ranking_is_the_same_for_any_number_of_workers(high_camera):
    # rank fits the candidates and their null runs in forked workers: every fit is
    # deterministic, so one worker and two give the same table, flicker search included.
    import multiprocessing
    from diagnose.problem import Problem
    from diagnose.select import rank

    assert "fork" in multiprocessing.get_all_start_methods()  # the pool path, not the fallback
    _, obs = high_camera
    prob = Problem(obs)
    names = ["clock_offset", "led_pwm", "readout_time"]
    one, two = ([f.row() for f in rank(prob, [], n_null=1, names=names, workers=w)] for w in (1, 2))
    assert one == two


@pytest.mark.slow
def test_noise_only_runs_only_for_effects_significant_before_them(high_camera):
    # Calibration divides dchi2 by a factor >= 1, so it can only raise p: an effect that is not
    # significant before it is reported with a lower bound and no noise-only fits; running them
    # anyway raises its p (never lowers it) and leaves it not significant.
    from diagnose import select
    from diagnose.fit import make_effect
    from diagnose.joint_fit import fit_candidate
    from diagnose.problem import Problem

    _, obs = high_camera
    rng = np.random.default_rng(3)
    clock = make_effect("clock_offset", {"offset_s": 0.004})
    q = select.simulate_null(Problem(obs), [clock], rng)  # data with a clock offset
    ranked = {f.name: f for f in select.rank(q, [], n_null=1, names=["clock_offset", "vignetting"])}
    co, vig = ranked["clock_offset"], ranked["vignetting"]
    assert select.significant(co) and co.calibrated and len(co.null_dchi2) == 1
    assert not select.significant(vig) and not vig.calibrated and vig.null_dchi2 == []
    assert vig.row()["p_calibrated_is_lower_bound"] and not co.row()["p_calibrated_is_lower_bound"]
    sim = select.simulate_null(q, [], np.random.default_rng(0))
    lower = vig.p_cal
    select.calibrate(vig, [fit_candidate(sim, "vignetting", [], ()).dchi2])
    assert vig.p_cal >= lower and not select.significant(vig)


@pytest.mark.slow
def test_background_tasks_run_in_other_processes_and_return_in_order(monkeypatch):
    import os
    from diagnose.parallel import Background

    monkeypatch.setenv("V2V_DIAGNOSE_WORKERS", "2")
    with Background([(pow, (2, 10)), (os.getpid, ()), (divmod, (7, 2))]) as b:
        out = b.result()
    assert out[0] == 1024 and out[2] == (3, 1) and out[1] != os.getpid()
    with pytest.raises(ValueError, match="invalid literal"):  # a task's error reaches here
        Background([(pow, (2, 3)), (int, ("x",))]).result()
    monkeypatch.setenv("V2V_DIAGNOSE_WORKERS", "1")  # one worker: here, at once
    assert Background([(os.getpid, ())]).result() == [os.getpid()]


def test_bad_worker_count_is_a_clear_error(monkeypatch, tmp_path):
    import subprocess
    import sys
    from diagnose.parallel import WorkersError, workers

    for bad in ("0", "two", "-1"):
        monkeypatch.setenv("V2V_DIAGNOSE_WORKERS", bad)
        with pytest.raises(
            WorkersError, match=f"V2V_DIAGNOSE_WORKERS='{bad}': expected a whole number >= 1"
        ):
            workers()
    # the CLI says so in one line, exit 2, before reading anything (the dataset does not exist)
    p = subprocess.run(
        [sys.executable, "-m", "v2vcli", "diagnose", "--dataset", str(tmp_path / "none")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert (
        p.returncode == 2
        and p.stderr.strip()
        == "v2v diagnose: error: V2V_DIAGNOSE_WORKERS='-1': expected a whole number >= 1"
    ), p.stderr
    monkeypatch.setenv("V2V_DIAGNOSE_WORKERS", "3")
    assert workers() == 3
