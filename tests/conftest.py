import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
# diagnose's measurement cache (diagnose.data.MeasurementCache) goes to a fresh folder per test
# session, not the user's ~/.cache: runs stay independent (processes the tests start inherit it).
if "V2V_CACHE_DIR" not in os.environ:
    import tempfile

    os.environ["V2V_CACHE_DIR"] = tempfile.mkdtemp(prefix="v2v-cache-")

# Test tiers: `make test-fast` runs what is not marked slow (unit tests and a few tiny renders,
# under 2 minutes on 2 cores); `make test` (CI) runs everything. Slow = renders datasets, runs
# diagnose end to end, starts processes or clusters, or searches long with Hypothesis. Whole
# modules, then single tests (name without parameters), by file.
SLOW_MODULES = {
    "test_diagnose_hidden",
    "test_diagnose_mixed",
    "test_diagnose_structure",
    "test_diagnose_predict",
    "test_diagnose_braking",
    "test_dask",
    "test_evaluate_rendered",
    "test_import",
    "test_resume",
    "test_api_report",
    "test_montecarlo",
    "test_montecarlo_rendered",
    "test_diagnose_no_reference",
    "test_diagnose_readout_no_reference",
    "test_led_pwm_long_recording",
    "test_led_pwm_short_tracks",
    "test_diagnose_selection",
}
SLOW_TESTS = {
    "test_compare_variants": {
        "test_two_llvm_processes_agree_exactly",
        "test_a_reference_run_is_compared_against",
    },
    "test_evaluate": {
        "test_continuous_time_is_within_1p5_of_its_bound_at_every_speed",
        "test_crb_matches_monte_carlo_scatter_of_the_continuous_estimator",
        "test_swapping_readout_direction_in_data_and_model_changes_nothing",
    },
    "test_render": {
        "test_scalar_variant_is_a_working_last_resort",
        "test_same_seed_gives_identical_bytes_and_another_seed_does_not",
        "test_coarser_bands_converge_to_one_row_bands",
        "test_paper_preset_warns_loudly_about_its_readout",
    },
    "test_diagnose_add": {
        "test_add_ladder_falls_monotonically_to_the_clean_error",
        "test_given_values_stay_fixed",
        "test_a_step_that_worsens_chi2_is_flagged",
    },
    "test_fuzz_readers": {"test_mutated_csv_raises_dataset_error_or_parses"},
    "test_bad_input": {"test_full_disk_stops_the_render_and_damages_nothing"},
    "test_sensor_declared": {
        "test_noise_fit_uses_the_declared_sensor",
        "test_lamps_at_the_declared_white_level_are_flagged_saturated",
    },
    "test_bench": {"test_diagnose_part_times_the_ladder_and_the_ranking"},
}
# ... except the closed-form unit tests inside slow modules.
FAST_IN_SLOW = {
    "test_diagnose_braking": {"test_kinematics_closed_form_stops_at_rest"},
    "test_diagnose_predict": {"test_bad_worker_count_is_a_clear_error"},
    "test_diagnose_no_reference": {
        "test_gnss_rows_follow_the_vehicle_geometry",
        "test_bad_gnss_file_is_a_clear_error",
    },
}


# The longest modules first (measured in the suite, 2 cores): with `make test`'s two xdist
# workers taking whole files in this order, no long module starts last and runs alone.
LONGEST_FIRST = (
    "test_diagnose_hidden",
    "test_diagnose_no_reference",
    "test_diagnose_fullres",
    "test_resume",
    "test_diagnose_mixed",
    "test_montecarlo_rendered",
    "test_led_pwm_long_recording",
    "test_led_pwm_short_tracks",
)


def pytest_collection_modifyitems(config, items):
    rank = {m: i for i, m in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda it: rank.get(Path(str(it.fspath)).stem, len(rank)))  # (stable)
    seen = set()
    for item in items:
        mod = Path(str(item.fspath)).stem
        name = item.originalname or item.name
        if name in SLOW_TESTS.get(mod, ()):
            seen.add((mod, name))
        slow = (
            (mod in SLOW_MODULES and name not in FAST_IN_SLOW.get(mod, ()))
            or name in SLOW_TESTS.get(mod, ())
            or item.get_closest_marker("fullres") is not None
        )
        if slow:
            item.add_marker(pytest.mark.slow)
    # A renamed test must not fall into the fast tier unnoticed.
    collected = {Path(str(i.fspath)).stem for i in items}
    stale = [
        f"{m}::{n}"
        for m, names in SLOW_TESTS.items()
        if m in collected
        for n in names
        if (m, n) not in seen
    ]
    if stale and not config.getoption("-k") and not config.getoption("-m"):
        raise pytest.UsageError(
            f"tests/conftest.py SLOW_TESTS names no collected test: {', '.join(stale)}"
        )


@pytest.fixture(scope="session")
def v2v_cmd():
    """The installed console script, run the way a user runs it."""
    exe = Path(sys.executable).with_name("v2v")
    return [str(exe)] if exe.exists() else [sys.executable, str(ROOT / "v2vcli.py")]
