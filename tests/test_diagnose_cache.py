"""diagnose's per-frame measurement cache: a rerun on the same dataset reuses the measurements
(same Observations), and a frame whose file changed is measured again."""

import os
import shutil

import numpy as np

from _datasets import reference


def _same(a, b):
    for k in (
        "frame_id",
        "uv",
        "flux",
        "m2",
        "var_uv",
        "noise",
        "ptc_level",
        "ptc_sd",
        "ptc_n",
        "t_log_s",
    ):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k), err_msg=k)
    assert a.dropped == b.dropped


def test_rerun_reuses_measurements_and_a_changed_frame_is_measured_again(tmp_path, monkeypatch):
    from diagnose.data import load

    monkeypatch.setenv("V2V_CACHE_DIR", str(tmp_path / "cache"))
    ds = shutil.copytree(reference(), tmp_path / "ds")
    first = load(ds)
    assert list((tmp_path / "cache" / "diagnose").glob("*.pkl"))
    # Damage one frame but keep its size and time stamp: the cache answers for it, so the
    # rerun cannot have read it.
    victim = sorted((ds / "frames").glob("*.exr"))[1]
    st = victim.stat()
    victim.write_bytes(b"\0" * st.st_size)
    os.utime(victim, ns=(st.st_atime_ns, st.st_mtime_ns))
    _same(first, load(ds))
    # A new time stamp: measured again, and now it is unreadable (dropped, the rest go on).
    os.utime(victim, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000_000))
    again = load(ds)
    assert victim.stem in again.dropped and "unreadable" in again.dropped[victim.stem]
    assert again.n == first.n - 1
    monkeypatch.setenv("V2V_CACHE_DIR", "off")
    off = load(ds)
    assert off.n == again.n and victim.stem in off.dropped
