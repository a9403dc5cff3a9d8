"""Copy a Mitsuba wheel keeping only the variants a run uses, so that it and drjit's wheel fit
the 64 MiB a GPU-machine call carries (mitsuba 3.9.1 + drjit 1.5.0 for Python 3.12: 67.5 MB).

  python tools/slim_mitsuba_wheel.py WHEEL OUT_DIR [--keep cuda_ad_rgb,llvm_ad_rgb]

A wheel is a zip: every variant's extension module (<variant>.cpython-*.so, ~3.4 MB each, 20
of them) is dropped unless kept, with its RECORD line; the shared library and the plugins (one
build serves every variant) stay. Prints the sizes. See docs/gpu.md for the device run.
"""

from __future__ import annotations

import argparse
import re
import sys
import zipfile
from pathlib import Path

VARIANT_MODULE = re.compile(r"^mitsuba/((?:scalar|llvm|cuda)_[a-z_]+?)\.cpython-[^/]+\.so$")


def slim(wheel: Path, out_dir: Path, keep: set[str]) -> Path:
    """Write out_dir/<same name> without the variant modules outside `keep`; return its path."""
    wheel, out_dir = Path(wheel), Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    dest = out_dir / wheel.name
    if dest.resolve() == wheel.resolve():
        raise ValueError(f"{dest}: would overwrite the input wheel; choose another OUT_DIR")
    dropped = set()
    with zipfile.ZipFile(wheel) as zin:
        names = zin.namelist()
        for n in names:
            m = VARIANT_MODULE.match(n)
            if m and m.group(1) not in keep:
                dropped.add(n)
        found = {VARIANT_MODULE.match(n).group(1) for n in names if VARIANT_MODULE.match(n)}
        missing = keep - found
        if missing:
            raise ValueError(
                f"{wheel}: no variant module for {', '.join(sorted(missing))}; "
                f"it has {', '.join(sorted(found))}"
            )
        tmp = dest.with_name(dest.name + ".tmp")
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as zout:
            for info in zin.infolist():
                if info.filename in dropped:
                    continue
                data = zin.read(info)
                if info.filename.endswith(".dist-info/RECORD"):
                    lines = data.decode().splitlines(keepends=True)
                    data = "".join(
                        line for line in lines if line.split(",", 1)[0] not in dropped
                    ).encode()
                zout.writestr(info, data)
        tmp.replace(dest)
    return dest


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("wheel")
    ap.add_argument("out_dir")
    ap.add_argument("--keep", default="cuda_ad_rgb,llvm_ad_rgb")
    a = ap.parse_args(argv)
    try:
        dest = slim(Path(a.wheel), Path(a.out_dir), set(a.keep.split(",")))
    except (OSError, ValueError, zipfile.BadZipFile) as e:
        print(f"slim_mitsuba_wheel: {e}", file=sys.stderr)
        return 2
    print(
        f"{a.wheel}: {Path(a.wheel).stat().st_size / 1e6:.1f} MB -> {dest}: {dest.stat().st_size / 1e6:.1f} MB"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
