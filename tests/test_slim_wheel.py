"""tools/slim_mitsuba_wheel.py on a wheel laid out like Mitsuba's (synthetic: no download)."""

import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _fake_wheel(path):
    variants = [
        f"{b}_{k}"
        for b in ("scalar", "llvm_ad", "cuda_ad")
        for k in ("rgb", "mono", "spectral_polarized")
    ]
    files = {f"mitsuba/{v}.cpython-312-x86_64-linux-gnu.so": b"x" * 1000 for v in variants}
    files.update(
        {
            "mitsuba/__init__.py": b"",
            "mitsuba/libmitsuba.so": b"lib",
            "mitsuba/plugins/path.so": b"p",
        }
    )
    record = (
        "".join(f"{n},sha256=abc,{len(d)}\n" for n, d in files.items())
        + "mitsuba-3.9.1.dist-info/RECORD,,\n"
    )
    with zipfile.ZipFile(path, "w") as z:
        for n, d in files.items():
            z.writestr(n, d)
        z.writestr("mitsuba-3.9.1.dist-info/RECORD", record)


def test_keeps_only_the_named_variants_and_their_record_lines(tmp_path):
    w = tmp_path / "mitsuba-3.9.1-cp312-cp312-manylinux_2_17_x86_64.whl"
    _fake_wheel(w)
    p = subprocess.run(
        [
            sys.executable,
            str(ROOT / "tools" / "slim_mitsuba_wheel.py"),
            str(w),
            str(tmp_path / "slim"),
            "--keep",
            "cuda_ad_rgb,llvm_ad_rgb",
        ],
        capture_output=True,
        text=True,
    )
    assert p.returncode == 0, p.stderr
    with zipfile.ZipFile(tmp_path / "slim" / w.name) as z:
        names = set(z.namelist())
        record = z.read("mitsuba-3.9.1.dist-info/RECORD").decode()
    assert "mitsuba/cuda_ad_rgb.cpython-312-x86_64-linux-gnu.so" in names
    assert "mitsuba/llvm_ad_rgb.cpython-312-x86_64-linux-gnu.so" in names
    assert not any("mono" in n or "spectral" in n or "scalar" in n for n in names)
    assert {"mitsuba/libmitsuba.so", "mitsuba/plugins/path.so", "mitsuba/__init__.py"} <= names
    assert "scalar_rgb" not in record and "llvm_ad_rgb" in record


def test_asking_for_a_variant_the_wheel_lacks_is_an_error(tmp_path):
    w = tmp_path / "m.whl"
    _fake_wheel(w)
    p = subprocess.run(
        [
            sys.executable,
            str(ROOT / "tools" / "slim_mitsuba_wheel.py"),
            str(w),
            str(tmp_path / "slim"),
            "--keep",
            "cuda_ad_rgb,metal_rgb",
        ],
        capture_output=True,
        text=True,
    )
    assert p.returncode == 2 and "no variant module for metal_rgb" in p.stderr
