"""`v2v export` says the same thing the same way whatever it writes: one summary shape
(frames.export.SUMMARY_KEYS) from a bag and a video, and main()'s lines from it."""

from __future__ import annotations

import pytest

from test_rosbag import tiny_dataset

VICTIM = "t000_f00001"


@pytest.fixture(scope="module")
def broken(tmp_path_factory):
    """tests/test_rosbag's six 12 x 16 frames, one of them truncated (unreadable)."""
    root = tiny_dataset(tmp_path_factory.mktemp("tiny"))
    p = root / "frames" / f"{VICTIM}.exr"
    p.write_bytes(p.read_bytes()[:100])
    return root


@pytest.mark.parametrize(
    "to, name, fmt",
    [("bag", "out-bag", "32FC1, 1.0 DN per unit"), ("video", "out.mkv", "ffv1, linear")],
)
def test_every_kind_reports_written_skipped_and_format_alike(
    broken, tmp_path, capsys, to, name, fmt
):
    from frames.export import SUMMARY_KEYS, export_bag, export_video, main

    out = tmp_path / name
    assert main([str(broken), "--to", to, str(out)]) == 1  # written, one frame skipped
    std = capsys.readouterr()
    assert std.out.strip() == f"{out}: 5 frames ({to}, {fmt}); 1 skipped"
    (line,) = [x for x in std.err.splitlines() if "skipped" in x]
    assert line.startswith(f"v2v export: skipped {VICTIM}: ") and f"{VICTIM}.exr" in line
    again = tmp_path / f"again-{name}"
    summary = (
        export_video(broken, again, codec="ffv1")
        if to == "video"
        else export_bag(broken, to, again, quiet=True)
    )
    assert list(summary)[: len(SUMMARY_KEYS)] == list(SUMMARY_KEYS)
    assert (summary["path"], summary["kind"], summary["written"]) == (again, to, 5)
    assert [fid for fid, _ in summary["skipped"]] == [VICTIM]
    assert summary["format"] == fmt and summary["notes"] == []
