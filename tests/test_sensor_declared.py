"""The declared sensor (frames.sensor): camera.json and frame headers carry full well, ADC bits,
gain, black and white level; diagnose's photon-transfer fit takes them as given and the
detector flags lamps that reach the white level."""

import json
import math

import numpy as np
import pytest

from _datasets import render_small

from frames.errors import DatasetError

# A sensor unlike sensor_noise's defaults (6000 e-, 10 bit): lamps of radiance 1 collect
# 10 000 e-, beyond the default well, within this one's.
SENSOR = {
    "electrons_per_radiance": 10000.0,
    "read_noise_e": 5.0,
    "full_well_e": 60000.0,
    "adc_bits": 14.0,
}
# Two tracks at 8 m, 720 x 480: lamps of ~4.4 px radius, whose flat interiors hold the pairs.
SETS = [
    "camera.width_px=720",
    "camera.height_px=480",
    "sweep.ego_speeds_mps=[10]",
    "sweep.target_speeds_mps=[0]",
    "sweep.gaps_m=[8]",
    "sweep.lateral_offsets_m=[0,1.0]",
    "sweep.n_frames=2",
    "camera.mount_height_m=1.2",
]


def _render(root, sensor, sets):
    return render_small(root, sets, [{"name": "sensor_noise", "params": sensor}])


@pytest.mark.slow
def test_noise_fit_uses_the_declared_sensor(tmp_path):
    from diagnose.data import load
    from diagnose.fit import fit_effect
    from diagnose.problem import Problem
    from frames.exr import read_header

    ds = _render(tmp_path / "ds", SENSOR, SETS)
    meta = read_header(next((ds / "frames").glob("*.exr")))
    # The header declares the sensor the frames were made with (gain: 60 000 e- / 16 383 DN).
    assert (meta.full_well_e, meta.adc_bits) == (60000.0, 14)
    assert meta.gain_e_per_dn == pytest.approx(60000.0 / (2**14 - 1))
    assert meta.white_level == pytest.approx(60000.0 / 10000.0, rel=1e-3)
    obs = load(ds)
    assert obs.sensor.full_well_e == 60000.0 and obs.sensor.adc_bits == 14
    k = fit_effect(Problem(obs), "sensor_noise").values["electrons_per_radiance"]
    assert abs(k / SENSOR["electrons_per_radiance"] - 1) <= 0.2, k
    # Without the declaration the model's default 6000 e- well clips the lamps (10 000 e-):
    # the conversion comes out far off (the issue saw 41 % low).
    obs.sensor = None
    k_default = fit_effect(Problem(obs), "sensor_noise").values["electrons_per_radiance"]
    assert abs(k_default / SENSOR["electrons_per_radiance"] - 1) > 0.3, k_default


@pytest.mark.slow
def test_lamps_at_the_declared_white_level_are_flagged_saturated(tmp_path):
    from diagnose.data import load
    from estimate.evaluate import estimate_dataset
    from frames.dataset import open_dataset

    # 80 000 e- per unit radiance against a 60 000 e- well: the lamps' interiors clip.
    ds = _render(
        tmp_path / "ds",
        {**SENSOR, "electrons_per_radiance": 80000.0},
        [
            "sweep.ego_speeds_mps=[10]",
            "sweep.target_speeds_mps=[0]",
            "sweep.gaps_m=[8]",
            "sweep.lateral_offsets_m=[0]",
            "sweep.n_frames=2",
        ],
    )
    with pytest.raises(
        DatasetError, match=r"no usable frame \(2 dropped: saturated: \d+ saturated pixel"
    ):
        load(ds)
    records, _ = estimate_dataset(open_dataset(ds))
    assert {r["status"] for r in records} <= {"saturated", "saturated_fitted"}, records


def _camera(**extra):
    return {
        "width_px": 32,
        "height_px": 24,
        "fx_px": 30.0,
        "fy_px": 30.0,
        "cx_px": 16.0,
        "cy_px": 12.0,
        "shutter_mode": "rolling",
        "readout_s": 0.01,
        "exposure_s": 0.001,
        **extra,
    }


def test_camera_json_declares_the_sensor(tmp_path):
    from frames.camera_desc import declared_sensor, load_camera

    p = tmp_path / "camera.json"
    p.write_text(
        json.dumps(
            _camera(
                full_well_e=20000,
                adc_bits=12,
                gain_e_per_dn=5.0,
                black_level_dn=64,
                radiance_per_dn=0.001,
            )
        )
    )
    d = declared_sensor(load_camera(p))
    # The white level defaults to the ADC's top code, stored as (DN - black) x radiance per DN.
    assert d == {
        "full_well_e": 20000.0,
        "adc_bits": 12,
        "gain_e_per_dn": 5.0,
        "black_level_dn": 64.0,
        "white_level": pytest.approx((4095 - 64) * 0.001),
    }


@pytest.mark.parametrize(
    "change, message",
    [
        ({"full_well_e": -5.0}, "full_well_e = -5.0: expected > 0"),
        ({"adc_bits": 40}, "adc_bits = 40: expected 1 <= adc_bits <= 32"),
        ({"adc_bits": 12.5}, "adc_bits = 12.5: expected a finite int"),
        ({"gain_e_per_dn": 0.0}, "gain_e_per_dn = 0.0: expected > 0"),
        (
            {"adc_bits": 12, "black_level_dn": 5000},
            "black_level_dn = 5000.0: expected 0 <= black_level_dn < 2^adc_bits - 1 = 4095",
        ),
        (
            {"adc_bits": 12, "white_level_dn": 5000},
            "white_level_dn = 5000.0: expected black_level_dn (0) < white_level_dn <= 2^adc_bits - 1 = 4095",
        ),
        ({"full_well_e": "lots"}, "full_well_e = 'lots': expected a finite float"),
    ],
)
def test_bad_sensor_values_in_camera_json_name_the_field(tmp_path, change, message):
    from frames.camera_desc import load_camera

    p = tmp_path / "camera.json"
    p.write_text(json.dumps(_camera(**change)))
    with pytest.raises(DatasetError) as e:
        load_camera(p)
    assert str(p) in str(e.value) and message in str(e.value), e.value


def test_header_round_trip_and_a_bad_declared_value(tmp_path):
    import dataclasses
    from frames.exr import read_frame, write_frame
    from frames.header import FrameMeta, meta_from_header

    meta = FrameMeta(
        frame_id="a",
        t_frame_s=0.0,
        width_px=8,
        height_px=4,
        fx_px=10.0,
        fy_px=10.0,
        cx_px=4.0,
        cy_px=2.0,
        shutter_mode="rolling",
        readout_s=0.01,
        line_time_s=0.0025,
        line_time_convention="T/H",
        readout_direction="top_to_bottom",
        timestamp_ref="first_row_start",
        exposure_s=0.001,
        full_well_e=60000.0,
        adc_bits=14,
        gain_e_per_dn=3.66,
        black_level_dn=64.0,
        white_level=5.9,
    )
    write_frame(tmp_path / "a.exr", meta, np.zeros((4, 8, 3), np.float32))
    back = read_frame(tmp_path / "a.exr").meta
    assert back.sensor() == meta.sensor() and back.sensor().model_values() == {
        "full_well_e": 60000.0,
        "adc_bits": 14.0,
        "gain_e_per_dn": 3.66,
        "black_level_dn": 64.0,
    }
    header = {
        k: v for k, v in dataclasses.asdict(meta).items() if k not in ("width_px", "height_px")
    }
    header.update(dataWindow=((0, 0), (7, 3)), adc_bits=99)
    with pytest.raises(
        DatasetError, match=r"b\.exr: header attribute: adc_bits = 99: expected 1 <= adc_bits"
    ):
        meta_from_header(header, tmp_path / "b.exr")
    # An undeclared sensor is not written and reads back as undeclared.
    plain = dataclasses.replace(
        meta,
        full_well_e=math.nan,
        adc_bits=0,
        gain_e_per_dn=math.nan,
        black_level_dn=0.0,
        white_level=math.nan,
    )
    write_frame(tmp_path / "c.exr", plain, np.zeros((4, 8, 3), np.float32))
    assert not read_frame(tmp_path / "c.exr").meta.sensor().declared


def test_pixel_stats_with_a_black_level_match_monte_carlo():
    """Model side against the render side's own draws (Poisson + read noise, pedestal, ADC),
    averaged over 160 000 pixels: mean and sd within 1 % (sd) of the sampled ones."""
    from types import SimpleNamespace
    from effects.library.sensor_noise import SensorNoise, pixel_stats

    p = dict(SENSOR, black_level_dn=64.0)
    eff = SensorNoise(**p)
    rng = np.random.default_rng(3)
    for level in (0.0, 0.002, 0.5, 5.9, 6.5):  # black, near black, mid, near and past the clip
        img = eff.image(
            np.full((400, 400, 3), level, np.float32), SimpleNamespace(exposure_s=0.001), rng
        )[..., 0].astype(np.float64)
        m, s = pixel_stats(
            np.array([level]), 0.001, dark_current_e_per_s=50.0, gain_e_per_dn=0.0, **p
        )
        assert abs(img.mean() - m[0]) <= 0.01 * max(img.std(), 1e-4) + 1e-6, level
        assert abs(img.std() - s[0]) <= 0.01 * img.std() + 1e-6, level


def test_frames_declaring_one_sensor_with_undeclared_fields_declare_one_sensor():
    # A header read back (from the measurement cache: the second run on) holds a new NaN float
    # per frame; NaN != NaN, yet the frames declare one and the same sensor.
    from diagnose.data import _declared_sensor
    from frames.sensor import Sensor

    frames = [
        Sensor(full_well_e=float("nan"), adc_bits=12, white_level=float("nan")) for _ in range(96)
    ]
    notes = []
    assert _declared_sensor(frames, notes) is frames[0] and notes == []
    # Sensors that really differ are still told apart, NaN fields and all.
    other = Sensor(full_well_e=float("nan"), adc_bits=14, white_level=float("nan"))
    assert _declared_sensor(frames + [other], notes) is frames[0]
    assert notes == [
        "the frames declare 2 different sensors; the sensor-noise model takes the one 96 of "
        f"them declare ({frames[0]})"
    ]
    assert _declared_sensor([Sensor(full_well_e=float("nan")) for _ in range(3)], []) is None
