"""The code's shape, as the README's Layout section draws it: the floors (import-linter's
contracts in pyproject.toml) and modules small enough to read, or saying why not."""

import ast
from pathlib import Path

from importlinter.cli import lint_imports

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("scenes", "frames", "effects", "estimate", "render", "diagnose", "bench", "v2v")
# A library module longer than this says why in its docstring ("Over 400 lines on purpose: ...").
MAX_LINES = 400


def test_import_contracts_hold(capfd, monkeypatch):
    # the floors, render vs estimate independence, no cycles (pyproject.toml, tool.importlinter)
    monkeypatch.chdir(ROOT)
    status = lint_imports(config_filename=str(ROOT / "pyproject.toml"), no_cache=True, no_logo=True)
    assert status == 0, capfd.readouterr().out


def test_long_modules_say_why():
    unexplained = []
    for pkg in PACKAGES:
        for f in sorted((ROOT / pkg).rglob("*.py")):
            text = f.read_text()
            if text.count("\n") <= MAX_LINES:
                continue
            doc = ast.get_docstring(ast.parse(text)) or ""
            if "Over 400 lines on purpose:" not in doc:
                unexplained.append(f"{f.relative_to(ROOT)} ({text.count(chr(10))} lines)")
    assert not unexplained, "modules over 400 lines without a stated reason: " + ", ".join(
        unexplained
    )
