"""A mis-declared rolling-shutter readout (0.085 s true, 0.1 s declared) found from frames alone
(v2v import-frames, no truth.csv; diagnose/reference_free.py).

Why it is observable here: row v is read at t_frame + v * line_time, so a readout error dT moves
a lamp's capture instant by dT * v / H. The lamps' row is cy + f (h_cam - h_lamp) / range: on a
track whose range changes fast the shift changes with 1 / range, and the target's position at
the shifted instant is off by v_rel * dT * v / H, a curve in time that the constant-speed
trajectory (start, lateral, speed per track) cannot absorb. The signal grows with the relative
speed, the camera-lamp height difference and the lamps' image motion (close range, off-centre).

The recording: a van's camera 2.0 m up (lamps 0.8 m), 360 x 240, 5 frames/s; a car 21 -> 5 m
ahead closing at 10 m/s, 1.2 m to the right; 12.4 s later one 5 -> 21 m opening at 10 m/s, 1.2 m
to the left (overtaking). The tracks span 14.0 s (0 - 1.6 s and 12.4 - 14.0 s)."""

import json
import subprocess

import numpy as np
import pytest

from _datasets import export_as_camera, render_small

pytestmark = pytest.mark.slow

TRACKS = [
    {
        "ego": {"speed_mps": 22.0},
        "target": {"start_x_m": 21.0, "lateral_m": -1.2, "speed_mps": 12.0},
        "n_frames": 9,
    },
    {
        "ego": {"speed_mps": 12.0},
        "target": {"start_x_m": -119.0, "lateral_m": 1.2, "speed_mps": 22.0},
        "n_frames": 9,
        "t0_s": 12.4,
    },
]
FRAME_RATE_HZ, CAMERA_HEIGHT_M = 5.0, 2.0
SETS = [
    f"shutter.frame_rate_hz={FRAME_RATE_HZ}",
    f"camera.mount_height_m={CAMERA_HEIGHT_M}",
    f"tracks={json.dumps(TRACKS)}",
]
DECLARED_READOUT_S, TRUE_READOUT_S = 0.1, 0.085
READOUT_ERROR_S = TRUE_READOUT_S - DECLARED_READOUT_S
# The ranking here is over the effects that move a lamp's centroid (what a readout error moves);
# left out for time: led_pwm (its 69,000-trial frequency search is 21 s of the 30 s one ranking
# pass takes on these frames), optical_blur, sensor_noise and vignetting (sizes, pixel spread,
# flux). Measured once with all 14 (2026-12-17, docs/diagnose.md): readout_time first, chosen alone.
CANDIDATES = [
    "camera_attitude",
    "camera_vibration",
    "clock_offset",
    "lens_distortion",
    "motion_blur",
    "principal_point",
    "readout_direction",
    "readout_time",
    "speedometer",
    "target_acceleration",
]


def _import(v2v_cmd, rec, out):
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
        ],
        capture_output=True,
        text=True,
    )
    assert p.returncode == 0, p.stderr
    return out


@pytest.fixture(scope="module")
def recordings(tmp_path_factory, v2v_cmd):
    root = tmp_path_factory.mktemp("noref_readout")
    out = {}
    for name, effects in (
        ("clean", []),
        ("readout", [{"name": "readout_time", "params": {"readout_error_s": READOUT_ERROR_S}}]),
    ):
        src = render_small(root / name, SETS, effects)
        cam = export_as_camera(src, root / f"rec_{name}")
        assert cam["readout_s"] == DECLARED_READOUT_S  # the camera declares 0.1 s either way
        assert not (root / f"{name}_imported" / "truth.csv").exists()
        out[name] = _import(v2v_cmd, root / f"rec_{name}", root / f"{name}_imported")
    return out


def test_a_misdeclared_readout_is_found_and_fitted_from_frames_alone(recordings, tmp_path):
    from diagnose.pipeline import run

    r = run(
        recordings["readout"],
        "paper",
        tmp_path / "report",
        n_null=1,
        images=0,
        quiet=True,
        candidates=CANDIDATES,
    )
    assert r["summary"]["reference"] == "none"
    row = next(x for x in r["observability"] if x["effect"] == "readout_time")
    assert row["verdict"] != "not observable without a reference", row
    assert row["detectable_above"] < 0.5 * abs(READOUT_ERROR_S), row
    clock = next(x for x in r["observability"] if x["effect"] == "clock_offset")
    assert clock["verdict"] == "not observable without a reference", clock
    top = r["ranking"][0]
    assert top["effect"] == "readout_time", [
        (x["effect"], x["delta_bic"]) for x in r["ranking"][:3]
    ]
    fitted = top["values"]["readout_error_s"]
    assert abs(fitted - READOUT_ERROR_S) <= 0.2 * abs(READOUT_ERROR_S), top["values"]
    assert abs(DECLARED_READOUT_S + fitted - TRUE_READOUT_S) <= 0.2 * TRUE_READOUT_S
    assert r["summary"]["verdict"]["attributed"] == ["readout_time"], r["summary"]["verdict"]


def _uv_only_sigma(prob, obs):
    """Closed form, independent of diagnose.predict: the marginal 1-sigma (s) of a readout error
    from the centroids alone, the true trajectories as the expansion point. A pinhole camera
    (f px, principal point cx, cy; u right = -world y, v down = -world z), lamps at range X,
    lateral Y +- sep/2, height h_lamp below the camera by dh: u = cx - f Y / X, v = cy + f dh / X.
    A readout error dT delays the lamp on row v by dT v / H, moving it by d(u, v)/dt dT v / H
    (dX/dt = v_rel). Nuisance columns: d(u, v) / d(start, lateral, speed) per track and
    d/d(camera height); sigma = (J_e^T (1 - P_n) J_e)^-1/2 with the measured centroid sigmas."""
    f, cy = obs.K[0, 0], obs.K[0, 3]
    H, sep = obs.H, obs.cfg.lamps.separation_m
    dh = CAMERA_HEIGHT_M - obs.cfg.lamps.height_m
    rows_e, rows_n = [], []
    n_nu = 1 + 3 * len(TRACKS)
    for i in range(obs.n):
        k = int(obs.track[i])
        tr = TRACKS[k]
        t0 = tr.get("t0_s", 0.0)
        tau = obs.t_log_s[i] - t0
        v_rel = tr["target"]["speed_mps"] - tr["ego"]["speed_mps"]
        X = (
            tr["target"]["start_x_m"]
            + tr["target"]["speed_mps"] * obs.t_log_s[i]
            - tr["ego"]["speed_mps"] * obs.t_log_s[i]
        )
        for lamp, side in ((0, +1), (1, -1)):  # left lamp first (+y), as the measurements
            Y = tr["target"]["lateral_m"] + side * sep / 2
            v = cy + f * dh / X
            du_dX, dv_dX = f * Y / X**2, -f * dh / X**2
            for axis, (d_dX, d_dY, d_dh) in enumerate(((du_dX, -f / X, 0.0), (dv_dX, 0.0, f / X))):
                s = prob.sig_uv[i, lamp, axis]
                rows_e.append(d_dX * v_rel * (v / H) / s)
                col = np.zeros(n_nu)
                col[0] = d_dh / s
                col[1 + 3 * k : 4 + 3 * k] = (d_dX / s, d_dY / s, d_dX * tau / s)
                rows_n.append(col)
    je, jn = np.array(rows_e), np.array(rows_n)
    jr = je - jn @ np.linalg.lstsq(jn, je, rcond=None)[0]
    return 1.0 / np.sqrt(jr @ jr)


def test_the_readout_information_matches_a_closed_form_and_clean_data_fits_none(recordings):
    from diagnose import data, fit, reference_free as RF

    obs = data.load(recordings["clean"], without_reference=True)
    prob = RF.Problem(obs)
    (row,) = RF.observability(prob, ["readout_time"])
    closed = _uv_only_sigma(prob, obs)
    # The centroids carry most of it (the size and position blocks add the rest; the position
    # block re-uses the centroids through the estimator): the table's sigma is within 2 x.
    assert 0.5 * closed <= row["sigma_without_reference"] <= closed, (row, closed)
    assert row["verdict"] == "observable", row
    fr = fit.fit_effect(prob, "readout_time")
    err = fr.errors["readout_error_s"]
    assert abs(fr.values["readout_error_s"]) < 3 * max(err, row["sigma_without_reference"]), (
        fr.values,
        err,
    )
    assert fr.rescored().p_F > 1e-3, fr.row()  # no significant chi^2 reduction either
