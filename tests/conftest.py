import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


@pytest.fixture(scope="session")
def v2v_cmd():
    """The installed console script, run the way a user runs it."""
    exe = Path(sys.executable).with_name("v2v")
    return [str(exe)] if exe.exists() else [sys.executable, str(ROOT / "v2vcli.py")]
