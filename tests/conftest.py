import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
# diagnose's measurement cache (diagnose.measure.MeasurementCache) goes to a fresh folder per test
# session, not the user's ~/.cache: runs stay independent (processes the tests start inherit it).
if "V2V_CACHE_DIR" not in os.environ:
    import tempfile

    os.environ["V2V_CACHE_DIR"] = tempfile.mkdtemp(prefix="v2v-cache-")

# Test tiers: `make test-fast` runs what is not marked slow (unit tests and a few tiny renders,
# under 2 minutes on 2 cores); `make test` (CI) runs everything. A slow test (renders datasets,
# runs diagnose end to end, starts processes or clusters, or searches long with Hypothesis)
# carries @pytest.mark.slow itself (a whole module: pytestmark); a full-resolution one is slow
# too.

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
    unmarked = [
        it.nodeid
        for it in items
        if it.get_closest_marker("fullres") is not None and it.get_closest_marker("slow") is None
    ]
    if unmarked:
        raise pytest.UsageError(f"full-resolution tests not marked slow: {', '.join(unmarked)}")


@pytest.fixture(scope="session")
def v2v_cmd():
    """The installed console script, run the way a user runs it."""
    exe = Path(sys.executable).with_name("v2v")
    return [str(exe)] if exe.exists() else [sys.executable, str(ROOT / "v2vcli.py")]
