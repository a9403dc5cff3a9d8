"""Unit tests of the effects' render and model sides (small renders where the render side is
the point)."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from effects.base import EffectError, traverse
from effects.loading import load_library

LIB = load_library()


def test_library_complete_and_documented():
    want = {
        "readout_time",
        "motion_blur",
        "lens_distortion",
        "led_pwm",
        "sensor_noise",
        "optical_blur",
        "vignetting",
        "speedometer",
        "target_acceleration",
        "camera_attitude",
        "camera_vibration",
        "clock_offset",
        "readout_direction",
    }
    assert want <= set(LIB)
    # every library file, a newly added one included, is documented and range-checked
    for c in (c for c in LIB.values() if c.__module__.startswith("effects.library.")):
        assert (
            c.summary and c.source and c.params and "Physics" in sys.modules[c.__module__].__doc__
        )
        c()  # constructible at its defaults
        for p in c.params:
            assert p.lo <= p.default <= p.hi and p.unit


def test_traverse_lists_every_parameter_once_with_its_role():
    effects = [LIB["camera_vibration"](freq_hz=22.0), LIB["readout_time"](), LIB["sensor_noise"]()]
    rows = traverse(effects)
    assert [(r["effect"], r["parameter"]) for r in rows] == [
        (e.name, p.name) for e in effects for p in e.params
    ]
    by = {(r["effect"], r["parameter"]): r for r in rows}
    # camera_vibration fits amplitude and phase, and its frequency from a search (searchable)
    assert by["camera_vibration", "freq_hz"]["role"] == "fitted"
    assert by["camera_vibration", "freq_hz"]["value"] == 22.0
    # lens_distortion holds k2 (not in fit_params)
    assert {r["parameter"]: r["role"] for r in traverse([LIB["lens_distortion"]()])}["k2"] == "held"
    assert by["camera_vibration", "amplitude_deg"]["role"] == "fitted"
    # an effect diagnose cannot score has every parameter held
    unscored = type("Unscored", (LIB["readout_time"],), {"fittable": False})()
    assert {r["role"] for r in traverse([unscored])} == {"held"}
    assert all(r["lo"] <= r["value"] <= r["hi"] and r["unit"] for r in rows)


def test_diagnose_params_lists_every_effects_parameters_one_line_each(capsys):
    """`v2v diagnose --params`: traverse's rows for the model's effects and the rest of the
    library, one line each (effect, parameter, value, unit, range, fitted or held); exit 0."""
    from diagnose.cli import main

    assert main(["--params", "--model", "paper"]) == 0
    lines = capsys.readouterr().out.splitlines()[1:]
    rows = traverse([cls() for _, cls in sorted(LIB.items())])
    assert len(lines) == len(rows)
    for line, r in zip(lines, rows):
        effect, parameter, value = line.split()[:3]
        assert (effect, parameter, float(value)) == (r["effect"], r["parameter"], r["value"])
        assert f" {r['unit']} " in line
        assert f"[{r['lo']:g}, {r['hi']:g}]" in line and r["role"] in line.split()
    assert main(["--params", "--model", "no_such_model"]) == 2


def test_range_checked():
    with pytest.raises(EffectError):
        LIB["speedometer"](bias_mps=99.0)


def test_led_pwm_one_phase_or_a_phase_per_track_not_both():
    pwm = LIB["led_pwm"]
    assert list(pwm(freq_hz=200.0, track_phase_cycles=[0.1, 0.7]).track_phases) == [0.1, 0.7]
    with pytest.raises(EffectError, match="phase_cycles = 0.25 and track_phase_cycles"):
        pwm(freq_hz=200.0, phase_cycles=0.25, track_phase_cycles=[0.1, 0.7])


def test_speedometer_logs_and_model_invert():
    from diagnose.frame_model import FrameModel

    e = LIB["speedometer"](bias_mps=1.0, scale=0.05)
    row = e.logs(None, None, {"speedometer_mps": 20.0})
    assert row["speedometer_mps"] == pytest.approx(22.0)
    assert e.logs(None, None, {"speedometer_mps": 0.0})["speedometer_mps"] == 0.0
    fm = FrameModel(None, *(np.zeros(1) for _ in range(7)), v_ego_mps=np.array([22.0]))
    e.model(fm)
    assert fm.v_ego_mps[0] == pytest.approx(20.0)


def test_distortion_model_inverse():
    from diagnose.frame_model import FrameModel

    fm = FrameModel(None, *(np.zeros(1) for _ in range(8)))
    LIB["lens_distortion"](k1=-0.05, k2=0.0, p1=1e-3, p2=-5e-4).model(fm)
    x, y = np.array([0.3, -0.4]), np.array([0.2, 0.1])
    xd, yd = fm.distort(x, y)
    # Brown's forward model written out here (x: r^2 = 0.13, y: r^2 = 0.17).
    r2 = x * x + y * y
    assert np.allclose(xd, x * (1 - 0.05 * r2) + 2e-3 * x * y - 5e-4 * (r2 + 2 * x * x), atol=1e-15)
    assert np.allclose(yd, y * (1 - 0.05 * r2) + 1e-3 * (r2 + 2 * y * y) - 1e-3 * x * y, atol=1e-15)
    xu, yu = fm.undistort(xd, yd)
    assert np.allclose(xu, x, atol=1e-9) and np.allclose(yu, y, atol=1e-9)


def test_noise_statistics():
    from types import SimpleNamespace

    e = LIB["sensor_noise"](read_noise_e=5.0, dark_current_e_per_s=0.0, adc_bits=12)
    rng = np.random.default_rng(1)
    img = np.full((200, 200, 3), 0.5, np.float32)
    out = e.image(img, SimpleNamespace(exposure_s=1e-3), rng)
    k = e["electrons_per_radiance"]
    expect = np.sqrt(0.5 * k + 25 + (6000 / 4095) ** 2 / 12) / k
    assert out.std() == pytest.approx(expect, rel=0.05)
    sat = e.image(np.full((10, 10, 3), 10.0, np.float32), SimpleNamespace(exposure_s=1e-3), rng)
    assert sat.max() <= 6000 / k + 1e-6


@pytest.mark.parametrize("level", [0.0, 0.0005, 0.05, 1.0])
def test_pixel_stats_model_matches_the_rendered_noise(level):
    # diagnose's photon-transfer model against the render side's own noise, near black (read
    # noise through the ADC, clipped at 0) and mid-range.
    from types import SimpleNamespace
    from effects.library.sensor_noise import pixel_stats

    e = LIB["sensor_noise"]()
    out = e.image(
        np.full((300, 300, 3), level, np.float32),
        SimpleNamespace(exposure_s=1e-3),
        np.random.default_rng(2),
    )[..., 0]
    mean, sd = pixel_stats(level, 1e-3, **e.values)
    assert float(sd) == pytest.approx(out.std(), rel=0.05, abs=2e-5)
    assert float(mean) == pytest.approx(out.mean(), rel=0.01, abs=2e-5)


def test_pixel_stats_past_the_full_well():
    # 1.3 x radiance = 6240 e- > 6000 e-: almost every pixel clips to the top DN. The Gaussian
    # stand-in for the Poisson tail 3 sigma out is 20 % off there; both spreads are < 2 % of the
    # unclipped one, which is what a photon-transfer fit sees.
    from types import SimpleNamespace
    from effects.library.sensor_noise import pixel_stats

    e = LIB["sensor_noise"]()
    out = e.image(
        np.full((300, 300, 3), 1.3, np.float32),
        SimpleNamespace(exposure_s=1e-3),
        np.random.default_rng(2),
    )[..., 0]
    unclipped = np.sqrt(1.3 * 4800 + 25) / 4800
    assert out.std() < 0.02 * unclipped
    assert float(pixel_stats(1.3, 1e-3, **e.values)[1]) < 0.02 * unclipped
    assert float(pixel_stats(1.3, 1e-3, **e.values)[0]) == pytest.approx(6000 / 4800, rel=1e-3)


def test_pwm_row_gain_mean_and_stripes():
    from effects.library.led_pwm import row_gain

    t = np.arange(240) * 0.1 / 240
    g = row_gain(t, 1e-3, 200.0, 0.5, 0.0)
    assert g.mean() == pytest.approx(1.0, abs=0.05) and g.max() > 1.5 and g.min() < 0.5


def test_blur_and_vignetting_images():
    from types import SimpleNamespace

    img = np.zeros((41, 61, 3), np.float32)
    img[20, 30] = 1.0
    b = LIB["optical_blur"](sigma_px=1.5).image(img, None, None)
    assert b[..., 0].sum() == pytest.approx(1.0, rel=1e-3)
    v, u = np.mgrid[0:41, 0:61]
    var = (b[..., 0] * (u - 30) ** 2).sum()
    assert var == pytest.approx(1.5**2, rel=0.05)
    ones = np.ones((40, 60, 3), np.float32)
    g = LIB["vignetting"](falloff=0.5).image(ones, SimpleNamespace(cx_px=30.0, cy_px=20.0), None)
    assert g[20, 30, 0] == pytest.approx(1.0, abs=0.01) and g[0, 0, 0] == pytest.approx(
        0.5, abs=0.03
    )


def test_target_acceleration_is_in_the_ground_truth(tmp_path):
    # truth.csv must describe the braked motion the frames show, stopping at v = 0.
    from frames.tables import read_truth
    from render.dataset import render_dataset
    from scenes.config import apply_overrides, load_config
    from scenes.presets import preset

    cfg = load_config(
        apply_overrides(
            preset("small"),
            [
                "sweep.ego_speeds_mps=[0]",
                "sweep.target_speeds_mps=[1]",
                "sweep.n_frames=8",
                'effects=[{"name": "target_acceleration", "params": {"accel_mps2": -6.0}}]',
            ],
        )
    )
    render_dataset(cfg, tmp_path / "d", quiet=True)
    truth = read_truth(tmp_path / "d" / "truth.csv")
    t = truth["t_true_s"] - truth["t_true_s"][0]
    tau = np.minimum(t, 1 / 6.0)
    np.testing.assert_allclose(truth["target_speed_mps"], 1 - 6.0 * tau, atol=1e-12)
    x0 = truth["target_x_m"][0]
    np.testing.assert_allclose(truth["target_x_m"], x0 + tau - 3.0 * tau**2, atol=1e-12)


def test_pwm_phase_runs_on_the_true_clock_across_frames(tmp_path):
    # 200 Hz against 36 fps: 5.56 periods per frame, so consecutive frames see the lamps at
    # different PWM phases and their flux differs; a waveform restarted each frame would not.
    from frames.exr import read_frame
    from render.dataset import render_dataset
    from scenes.config import apply_overrides, load_config
    from scenes.presets import preset

    cfg = load_config(
        apply_overrides(
            preset("small"),
            [
                "sweep.ego_speeds_mps=[0]",
                "sweep.n_frames=3",
                "shutter.exposure_s=0.0005",
                'effects=[{"name": "led_pwm", "params": {"freq_hz": 200.0, "duty": 0.3}}]',
            ],
        )
    )
    render_dataset(cfg, tmp_path / "d", quiet=True)
    flux = [read_frame(p).signal.sum() for p in sorted((tmp_path / "d" / "frames").glob("*.exr"))]
    assert len(flux) == 3
    assert max(flux) - min(flux) > 0.2 * np.mean(flux), flux


def test_pwm_stripes_are_exact_row_gains_without_sampling_noise(tmp_path):
    # The renderer samples only lit instants and scales each row's lamp samples by its exact
    # mean gain: inside a lamp every pixel of a row has the same value, lit_window's gain. The
    # driver drifts (0.7031 Hz/s) and the frame is 40 s into the recording: the rows must show
    # the waveform on the true clock from t = 0 (1328 Hz by then, 562.48 cycles behind a
    # steady 1300 Hz), computed here at absolute row times, not as the renderer hands it over.
    import json
    from scenes.emission import lit_window
    from frames.exr import read_frame
    from frames.tables import read_truth
    from render.dataset import render_dataset
    from scenes.config import apply_overrides, load_config
    from scenes.presets import preset
    from scenes.shutter import exact_row_start_s

    track = {
        "ego": {"speed_mps": 0.0},
        "target": {"start_x_m": 3.0, "lateral_m": 0.0, "speed_mps": 0.0},
        "n_frames": 1,
        "t0_s": 40.0,
    }
    pwm = {"freq_hz": 1300.0, "duty": 0.4, "phase_cycles": 0.1, "drift_hz_per_s": 0.7031}
    cfg = load_config(
        apply_overrides(
            preset("small"),
            [
                f"tracks={json.dumps([track])}",
                "camera.width_px=720",
                "camera.height_px=480",
                "render.pixel_type=float",
                f"effects=[{json.dumps({'name': 'led_pwm', 'params': pwm})}]",
            ],
        )
    )
    render_dataset(cfg, tmp_path / "d", quiet=True)
    fr = read_frame(next((tmp_path / "d" / "frames").glob("*.exr")))
    img, mask = fr.signal, fr.layers["lamp_mask"]
    t_true = float(read_truth(tmp_path / "d" / "truth.csv")["t_true_s"][0])
    assert t_true == pytest.approx(40.0)
    t_rows = t_true + exact_row_start_s(cfg.shutter, 480)
    g = lit_window(t_rows, cfg.shutter.exposure_s, 1300.0, 0.4, 0.1, 0.7031)[0]
    full = mask > 0.999  # wholly lamp pixels
    rows = np.flatnonzero(full.sum(1) >= 4)
    assert len(rows) >= 10
    spread = [np.ptp(img[i][full[i]]) for i in rows]
    assert max(spread) < 1e-5, spread
    got = np.array([img[i][full[i]].mean() for i in rows])
    np.testing.assert_allclose(got, g[rows] * cfg.lamps.radiance_rgb[0], atol=1e-5)
    assert np.ptp(g[rows]) > 0.5  # the rows really are striped
    steady = lit_window(t_rows, cfg.shutter.exposure_s, 1300.0, 0.4, 0.1)[0]
    assert np.abs(steady[rows] - g[rows]).max() > 0.3  # ... and not as a steady driver's


def test_pwm_lit_window_matches_brute_force_sampling():
    # The exact on-time model against the waveform sampled densely, as the integrator sees it.
    from scenes.emission import lit_window

    rng = np.random.default_rng(1)
    for _ in range(20):
        t0, exp = rng.uniform(-0.5, 0.5), rng.uniform(1e-4, 8e-3)
        f, duty, ph = rng.uniform(50, 3000), rng.uniform(0.05, 1.0), rng.uniform(0, 1)
        s = (np.arange(200000) + 0.5) / 200000 * exp
        c = (t0 + s) * f + ph
        on = (c - np.floor(c)) < duty
        gain, t_lit = lit_window(t0, exp, f, duty, ph)
        assert gain == pytest.approx(on.mean() / duty, abs=2e-3)
        if on.any():
            assert t_lit == pytest.approx(s[on].mean(), abs=2e-3 * exp)


def test_pwm_lit_window_with_drift_matches_brute_force_sampling():
    # A drifting driver, f(t) = f0 + a t, sampled densely on its own phase f0 t + a t^2 / 2, late
    # in a long recording (t ~ 60 s), where the drift has moved the phase by tens of cycles.
    from scenes.emission import lit_window

    rng = np.random.default_rng(2)
    for _ in range(20):
        t0, exp = rng.uniform(50.0, 70.0), rng.uniform(1e-4, 8e-3)
        f, a, duty, ph = (
            rng.uniform(150, 2000),
            rng.uniform(-0.5, 0.5),
            rng.uniform(0.05, 1.0),
            rng.uniform(0, 1),
        )
        s = (np.arange(200000) + 0.5) / 200000 * exp
        t = t0 + s
        c = ph + f * t + 0.5 * a * t * t
        on = (c - np.floor(c)) < duty
        gain, t_lit = lit_window(t0, exp, f, duty, ph, a)
        assert gain == pytest.approx(on.mean() / duty, abs=2e-3)
        if on.any():
            assert t_lit == pytest.approx(s[on].mean(), abs=2e-3 * exp)
    # the drift matters there: 650 Hz drifting by -0.04 Hz/s is 60.5 cycles behind at 55 s
    assert (
        abs(
            lit_window(55.0, 1e-3, 650.0, 0.5, 0.3, -0.04)[0]
            - lit_window(55.0, 1e-3, 650.0, 0.5, 0.3)[0]
        )
        > 0.3
    )


def test_renderer_kernel_math_matches_the_numpy_model():
    # The renderer's ray generation and lit-instant sampling run scenes.camera's Brown inverse
    # and scenes.emission's on-time count on Dr.Jit arrays (float32); the model runs them on
    # numpy (float64). Same inputs, same answers to float32 precision, and both agree with
    # the closed forms: distorting the undistorted point gives the point back, and the on-time
    # of [c0, c1] summed period by period.
    import drjit as dr
    import mitsuba as mi
    from render.variant import choose_variant
    from scenes.camera import brown_distort, brown_undistort
    from scenes.emission import on_cycles, phase_at_on_cycles

    choose_variant("auto")
    rng = np.random.default_rng(5)
    xd, yd = rng.uniform(-0.5, 0.5, 64), rng.uniform(-0.35, 0.35, 64)
    k = (-0.05, 0.01, 1e-3, -5e-4)
    xn, yn = brown_undistort(xd, yd, *k, n_iter=6)
    xj, yj = brown_undistort(mi.Float(xd), mi.Float(yd), *(mi.Float(c) for c in k), n_iter=6)
    assert np.allclose(np.array(xj), xn, atol=2e-6) and np.allclose(np.array(yj), yn, atol=2e-6)
    back = brown_distort(xn, yn, *k)
    assert np.allclose(back[0], xd, atol=1e-7) and np.allclose(back[1], yd, atol=1e-7)
    c, duty = rng.uniform(0, 50, 64), 0.3
    Fn = on_cycles(c, duty)
    Fj = np.array(on_cycles(mi.Float(c), mi.Float(duty), dr.floor, dr.minimum))
    assert np.allclose(Fj, Fn, atol=1e-4)
    assert np.allclose(Fn, np.floor(c) * duty + np.clip(c - np.floor(c), 0, duty))
    inv = np.array(phase_at_on_cycles(mi.Float(Fn), mi.Float(duty), dr.floor, dr.minimum))
    lit = (c - np.floor(c)) <= duty  # a lit phase is its own first preimage
    assert np.allclose(inv[lit], c[lit], atol=1e-4)


def test_pwm_search_periodogram_is_the_least_squares_reduction():
    # led_pwm's closed-form chi^2 reduction of y = s_g + Re(B_g z) per group against a plain
    # weighted least squares of the same model, solved here lamp by lamp with numpy's lstsq.
    from effects.flicker_waveform import LampRows
    from effects.periodogram import fundamental_fit

    rng = np.random.default_rng(0)
    M, F = 40, 50
    rows = LampRows(
        W=np.ones((M, 1)),
        t=rng.uniform(0, 10, (M, 1)),
        exposure=np.full(M, 1e-3),
        y=rng.uniform(0.5, 1.5, M),
        w=rng.uniform(1, 3, M),
        track=rng.integers(0, 3, M),
    )
    z = rng.normal(size=(F, M)) + 1j * rng.normal(size=(F, M))
    red, B, s = fundamental_fit(rows, z, rows.track)
    ref = np.zeros(F)
    for g in range(3):
        sel = rows.track == g
        sw, y = np.sqrt(rows.w[sel]), rows.y[sel]
        for f in range(F):
            X = np.stack([np.ones(sel.sum()), z[f, sel].real, -z[f, sel].imag], 1)
            one = np.linalg.lstsq(X[:, :1] * sw[:, None], y * sw, rcond=None)[1][0]
            coef, full = np.linalg.lstsq(X * sw[:, None], y * sw, rcond=None)[:2]
            ref[f] += one - full[0]
            assert B[f, g] == pytest.approx(coef[1] + 1j * coef[2], rel=1e-9)
    np.testing.assert_allclose(red, ref, rtol=1e-9, atol=1e-9)


def test_pwm_phase_per_track_is_profiled_to_the_truth():
    # led_pwm's profile_phases (one grid for every track, parabola steps) on lamps whose flux and
    # v shift are written here by sampling a rectangular wave over each row's window (not the
    # closed-form on-time count): five tracks of 4 frames 10 s apart, each with its own phase.
    from effects.flicker_waveform import LampRows, profile_phases

    rng = np.random.default_rng(1)
    f0, duty, drift, exposure, line = 610.0, 0.5, -0.05, 1e-3, 4e-4
    phases = rng.uniform(0, 1, 5)
    track = np.repeat(np.arange(5), 8)  # 4 frames x 2 lamps per track
    t_frame = 10.0 * track + np.tile(np.repeat(np.arange(4) / 36.0, 2), 5)
    offsets = np.arange(5) - 2.0  # the lamp's 5 rows, px from its centre
    t = t_frame[:, None] + (rng.uniform(50, 150, 40)[:, None] + offsets) * line + exposure / 2
    s = (np.arange(4000) + 0.5) / 4000 * exposure - exposure / 2  # instants in a window
    tt = t[..., None] + s
    c = phases[track][:, None, None] + f0 * tt + 0.5 * drift * tt**2
    g = ((c % 1.0) < duty).mean(-1) / duty  # (M, R) each row's mean gain
    W = np.full((40, 5), 0.2)
    y = (W * g).sum(-1)
    rv = (W * offsets * g).sum(-1) / y - (W * offsets).sum(-1)
    rows = LampRows(
        W=W,
        t=t,
        exposure=np.full(40, exposure),
        y=y * 1.3,
        w=np.ones(40),
        track=track,
        vv=np.broadcast_to(offsets, (40, 5)).copy(),
        rv=rv,
        sv=np.full(40, 0.01),
    )
    got, chi2 = profile_phases(rows, 0.01, [f0], [duty], [drift])
    assert np.abs((got[0] - phases + 0.5) % 1.0 - 0.5).max() < 2e-3, (got, phases)
    assert chi2[0] < 1.0


def test_an_unknown_effect_says_how_a_users_own_effect_file_is_found():
    # --add and a model's entry alike: the closest name, and where an effect of one's own is
    # looked for (V2V_EFFECTS_PATH or the entry's "file").
    from diagnose.model_spec import AddError, parse_adds
    from effects.loading import load_effect

    with pytest.raises(AddError) as add:
        parse_adds(["clock_ofset"])
    with pytest.raises(EffectError) as entry:
        load_effect({"name": "clock_ofset", "params": {}})
    for message in (str(add.value), str(entry.value)):
        assert "unknown effect 'clock_ofset'; did you mean 'clock_offset'?" in message
        assert "V2V_EFFECTS_PATH (a path list of .py files or folders of them)" in message
        assert '"file" in its model entry' in message


# A user's effect file beside their model file: a flux gain nobody else registers.
USER_EFFECT = """
from effects.base import Effect, Param, register

@register
class UserGain(Effect):
    name = "user_gain_beside_model"
    summary = "a flux gain (test)"
    source = "test"
    params = (Param("gain", 1.0, "1", 0.5, 2.0, "flux gain"),)
"""


def test_a_model_files_effect_file_is_read_from_the_model_files_folder(tmp_path, monkeypatch):
    from diagnose.model_spec import ModelError, load_model
    from effects.base import REGISTRY
    from effects.loading import load_effect

    folder = tmp_path / "mine"
    folder.mkdir()
    (folder / "my_effect.py").write_text(USER_EFFECT)
    entry = {"name": "user_gain_beside_model", "params": {"gain": 1.5}, "file": "my_effect.py"}
    model = folder / "model.json"
    model.write_text(json.dumps({"name": "mine", "effects": [entry]}))
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)  # the current directory holds no my_effect.py
    m = load_model("../mine/model.json")
    assert Path(m["effects"][0]["file"]) == (folder / "my_effect.py").absolute()
    before = dict(REGISTRY)
    try:
        assert load_effect(m["effects"][0])["gain"] == 1.5
    finally:
        REGISTRY.clear()
        REGISTRY.update(before)
    # An absolute path is kept as given.
    absolute = {**entry, "file": str(folder / "my_effect.py")}
    model.write_text(json.dumps({"name": "mine", "effects": [absolute]}))
    assert load_model(str(model))["effects"] == [absolute]
    # A missing file: the path given and where it was looked for.
    model.write_text(json.dumps({"name": "mine", "effects": [{**entry, "file": "nothere.py"}]}))
    with pytest.raises(ModelError) as e:
        load_model(str(model))
    assert "file 'nothere.py' not found" in str(e.value)
    assert f"looked for {(folder / 'nothere.py').absolute()}" in str(e.value)
    # The built-in models are found as before.
    assert load_model("paper")["effects"] == []


def test_remeasures_frames_marks_exactly_the_effects_that_set_a_pixel_format():
    """Effect.remeasures_frames (what bench.diagnose_scale's replicated frames leave out) is set
    on exactly the effects whose model face sets FrameModel.pixels at their defaults; effects
    whose model needs observations are read from their source instead."""
    import inspect

    from diagnose.frame_model import FrameModel

    for name, cls in sorted(LIB.items()):
        fm = FrameModel(None, *(np.zeros(1) for _ in range(8)))
        try:
            cls().model(fm)
            sets_pixels = bool(fm.pixels)
        except AttributeError:  # (needs obs: K, tracks, lamp offsets)
            sets_pixels = "fm.pixels" in inspect.getsource(cls)
        assert cls.remeasures_frames == sets_pixels, name
    assert {n for n, c in LIB.items() if c.remeasures_frames} == {
        "color_filter_array",
        "pixel_response",
    }
