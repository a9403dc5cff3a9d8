"""Choose and set the Mitsuba variant: CUDA when a GPU works, else LLVM, scalar as a last resort."""

from __future__ import annotations

import glob
import os
import warnings

_CHOSEN: str | None = None


class ScalarFallbackWarning(UserWarning):
    pass


def _point_drjit_at_llvm() -> None:
    """drjit's LLVM backend aborts with Debian 12's libLLVM 14/15; prefer a newer system one."""
    if os.environ.get("DRJIT_LIBLLVM_PATH"):
        return
    for pattern in (
        "/usr/lib/*-linux-gnu/libLLVM-19.so*",
        "/usr/lib/llvm-19/lib/libLLVM*.so*",
        "/usr/lib/*-linux-gnu/libLLVM-1[6-9].so*",
        "/usr/lib/*-linux-gnu/libLLVM.so.2*",
    ):
        hits = sorted(glob.glob(pattern))
        if hits:
            os.environ["DRJIT_LIBLLVM_PATH"] = hits[0]
            return


def choose_variant(requested: str = "auto") -> str:
    """Set and return the Mitsuba variant ("cuda_ad_rgb", "llvm_ad_rgb" or "scalar_rgb").

    requested: "auto" | "cuda" | "llvm" | "scalar". An explicit request that cannot be met
    raises RuntimeError saying why; "auto" falls through CUDA -> LLVM -> scalar (with a warning).
    Once set, later calls must agree (Mitsuba cannot switch variants' plugins mid-process).
    """
    global _CHOSEN
    _point_drjit_at_llvm()
    import mitsuba as mi

    if _CHOSEN is not None:
        if requested not in ("auto", _CHOSEN.split("_")[0]):
            raise RuntimeError(
                f"Mitsuba variant {_CHOSEN} already in use; cannot switch to {requested}"
            )
        return _CHOSEN
    order = {"auto": ["cuda", "llvm"], "cuda": ["cuda"], "llvm": ["llvm"], "scalar": []}[requested]
    errors = []
    for kind in order:
        name = f"{kind}_ad_rgb"
        try:
            mi.set_variant(name)
            import drjit as dr

            dr.eval(mi.Float(1.0) + 1.0)  # forces the backend to initialise now
            _CHOSEN = name
            return name
        except Exception as e:  # no GPU / no usable LLVM: try the next backend
            errors.append(f"{name}: {e}")
    if requested not in ("auto", "scalar"):
        raise RuntimeError(f"Mitsuba variant {requested!r} unavailable: " + "; ".join(errors))
    if requested == "auto":
        warnings.warn(
            "falling back to Mitsuba's scalar_rgb variant (about 100x slower): "
            + "; ".join(errors)
            + ". Install libllvm19 (./setup.sh does).",
            ScalarFallbackWarning,
            stacklevel=2,
        )
    mi.set_variant("scalar_rgb")
    _CHOSEN = "scalar_rgb"
    return _CHOSEN
