"""`v2v report` rebuilds a diagnosis whose model loads a user's effect through its "file" entry,
with no V2V_EFFECTS_PATH: diagnosis.json names the file (absolute) wherever it names the effect."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from _datasets import ROOT, reference

# A user's effect file: a flux gain nobody else registers, with no hooks (the model's predictions
# are the plain model's), the one tests/test_effects_library.py loads beside its model file.
from test_effects_library import USER_EFFECT

pytestmark = pytest.mark.slow


def test_report_rebuilds_a_model_whose_effect_came_from_a_file(tmp_path, monkeypatch):
    from diagnose.pipeline import run
    from effects.base import REGISTRY

    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "gain.py").write_text(USER_EFFECT)
    entry = {"name": "user_gain_beside_model", "params": {"gain": 1.25}, "file": "gain.py"}
    (mine / "model.json").write_text(json.dumps({"name": "mine", "effects": [entry]}))
    monkeypatch.delenv("V2V_EFFECTS_PATH", raising=False)
    out = tmp_path / "diag"
    before = dict(REGISTRY)
    try:
        run(reference(), str(mine / "model.json"), out=out, rank=False, images=0, quiet=True)
    finally:
        REGISTRY.clear()
        REGISTRY.update(before)
    result = json.loads((out / "diagnosis.json").read_text())
    want = {**entry, "file": str((mine / "gain.py").absolute())}
    assert all(step["effects"] == [want] for step in result["ladder"])
    (out / "report.html").unlink()
    # A fresh process in another folder, no V2V_EFFECTS_PATH: the file comes from diagnosis.json.
    env = {k: v for k, v in os.environ.items() if k != "V2V_EFFECTS_PATH"}
    env["PYTHONPATH"] = str(ROOT)
    p = subprocess.run(
        [sys.executable, "-m", "v2vcli", "report", str(out), "--images", "0"],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert p.returncode == 0, p.stderr
    assert (out / "report.html").stat().st_size > 1000
