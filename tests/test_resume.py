"""Killing a real render (SIGKILL, SIGINT) and rerunning it completes the dataset exactly."""

from __future__ import annotations

import pytest
import json
import re
import signal
import time
from pathlib import Path


from _datasets import (
    copy_dataset,
    final_frames,
    frame_bytes,
    popen_render,
    reference,
    render_args,
    v2v,
)
from frames.exr import read_frame
from frames.verify import verify_dataset

pytestmark = pytest.mark.slow

# 2 tracks x 10 frames at spp 1024: about 0.15 s a frame, slow enough to be killed mid-way.
KILL_SETS = ("sweep.n_frames=10", "render.spp=1024")
N_KILL = 20


def _kill_after(out: Path, n_frames: int, sig: int, timeout: float = 60) -> int:
    """Start a render, send sig once n_frames final frames exist; return how many existed."""
    p = popen_render(out, KILL_SETS)
    t0 = time.monotonic()
    try:
        while len(final_frames(out)) < n_frames:
            if p.poll() is not None:
                raise AssertionError(
                    f"render ended (rc {p.returncode}) before it could be "
                    f"interrupted:\n{p.stderr.read()}"
                )
            assert time.monotonic() - t0 < timeout, "render made no progress"
            time.sleep(0.005)
        p.send_signal(sig)
        n_at_kill = len(final_frames(out))
        _, err = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    if sig == signal.SIGINT:
        assert p.returncode == 130, err
        assert "interrupted" in err and "rerun" in err
    else:
        assert p.returncode == -signal.SIGKILL
    return n_at_kill


def _assert_no_partial_frame(out: Path) -> None:
    """Every file under its final name is a complete, readable frame of the right id."""
    for p in final_frames(out):
        fr = read_frame(p)
        assert fr.meta.frame_id == p.stem


def test_sigkill_then_sigint_then_resume_gives_the_clean_render(tmp_path):
    out = tmp_path / "ds"
    n1 = _kill_after(out, 3, signal.SIGKILL)
    assert n1 < N_KILL, "the render finished before SIGKILL: the test did not interrupt it"
    _assert_no_partial_frame(out)
    n_before_sigint = len(final_frames(out))
    n2 = _kill_after(out, n_before_sigint + 3, signal.SIGINT)
    assert n2 < N_KILL, "the render finished before SIGINT: the test did not interrupt it"
    _assert_no_partial_frame(out)
    log = (out / "render.log").read_text()
    assert "INTERRUPTED" in log  # SIGINT is logged; SIGKILL cannot be
    # Each rerun skipped what the killed run had finished (at least the frames counted at the kill).
    starts = [int(m) for m in re.findall(r"frames, (\d+) already complete", log)]
    assert len(starts) == 2 and starts[0] == 0 and starts[1] >= n1, starts
    done = v2v(*render_args(out, KILL_SETS), check=True)
    assert "failed" in done.stdout and "0 failed" in done.stdout
    names = [p.name for p in final_frames(out)]
    ids = json.loads((out / "dataset.json").read_text())["frame_ids"]
    assert sorted(names) == sorted(f"{i}.exr" for i in ids) and len(ids) == N_KILL
    assert not list(out.rglob(".tmp-*")), "temporary files left after completion"
    sums = (out / "checksums.sha256").read_text().splitlines()
    assert len(sums) == N_KILL and sums == sorted(sums, key=lambda ln: ln.split()[1]), (
        "one checksum line per frame, sorted by frame id"
    )
    rep = verify_dataset(out)
    assert rep.ok and not rep.problems, rep.summary()
    assert len(rep.frames_ok) == N_KILL
    # Same seed, same bytes: the interrupted-and-resumed dataset equals a clean render.
    ref = reference(KILL_SETS)
    assert frame_bytes(out) == frame_bytes(ref)
    for name in ("logs.csv", "truth.csv", "truth.json", "checksums.sha256"):
        assert (out / name).read_bytes() == (ref / name).read_bytes(), name


def test_verify_finds_damaged_frames_and_rerun_repairs_them(tmp_path):
    ref = reference()
    out = copy_dataset(ref, tmp_path / "ds")
    frames = final_frames(out)
    flipped, truncated = frames[1], frames[4]
    b = bytearray(flipped.read_bytes())
    b[len(b) // 2] ^= 0xFF  # one flipped byte in the pixel data: only the checksum sees it
    flipped.write_bytes(bytes(b))
    # the last 1 kB cut off: inside the pixel data, past the header (row starts, statistics,
    # provenance: 4.5 kB of these 7-9 kB frames), so that the file still opens
    truncated.write_bytes(truncated.read_bytes()[: truncated.stat().st_size - 1024])

    res = v2v("verify", str(out))
    assert res.returncode == 1, res.stdout
    assert f"{len(frames) - 2} frames OK" in res.stdout
    lines = res.stdout.splitlines()
    assert any(str(flipped) in ln and "sha256" in ln for ln in lines), res.stdout
    assert any(str(truncated) in ln and "sha256" in ln for ln in lines), res.stdout
    assert any(
        str(truncated) in ln and "pixel data is truncated or corrupt" in ln for ln in lines
    ), res.stdout

    again = v2v(*render_args(out), check=True)
    assert (
        "2 rendered now" in again.stdout and f"{len(frames) - 2} already complete" in again.stdout
    )
    assert v2v("verify", str(out)).returncode == 0
    assert frame_bytes(out) == frame_bytes(ref)
    assert (out / "checksums.sha256").read_bytes() == (ref / "checksums.sha256").read_bytes()


def test_frame_without_checksum_is_kept_and_a_cut_checksum_line_is_ignored(tmp_path):
    """Killed between a frame's rename and its checksum append, or in the middle of the append."""
    ref = reference()
    out = copy_dataset(ref, tmp_path / "ds")
    lines = (out / "checksums.sha256").read_text().splitlines(keepends=True)
    # drop frame 2's line; cut the last line short after its id but before ".exr\n"
    cut = lines[-1][: lines[-1].index(".exr")]
    (out / "checksums.sha256").write_text("".join(lines[:2] + lines[3:-1]) + cut)
    rep = verify_dataset(out)
    assert not rep.ok
    msgs = "\n".join(map(str, rep.errors))
    assert "no checksum" in msgs and "malformed" in msgs
    again = v2v(*render_args(out), check=True)
    assert "0 rendered now" in again.stdout  # both frames were complete: nothing redone
    assert (out / "checksums.sha256").read_bytes() == (ref / "checksums.sha256").read_bytes()
    assert verify_dataset(out).ok


def test_rerun_after_a_kill_before_dataset_json_existed(tmp_path):
    """A first run killed while writing dataset.json leaves only temporaries; a rerun goes on."""
    out = tmp_path / "ds"
    (out / "frames").mkdir(parents=True)
    (out / ".tmp-dataset.json.abc123.json").write_text('{"schema": "v2v-da')
    (out / "frames" / ".tmp-t000_f00000.exr.xyz.exr").write_bytes(b"v/1\x01partial")
    v2v(*render_args(out), check=True)
    assert not list(out.rglob(".tmp-*"))
    assert frame_bytes(out) == frame_bytes(reference())
    assert "removed 2 temporary file(s)" in (out / "render.log").read_text()


def test_a_folder_with_other_files_is_refused(tmp_path):
    out = tmp_path / "ds"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    res = v2v(*render_args(out))
    assert res.returncode == 2
    assert str(out) in res.stderr and "not empty" in res.stderr
    assert (out / "notes.txt").read_text() == "mine" and sorted(p.name for p in out.iterdir()) == [
        "notes.txt"
    ]


def test_progress_on_stderr_unless_quiet_and_a_readable_log(tmp_path):
    loud = v2v(*render_args(tmp_path / "a", quiet=False), check=True)
    assert "frames/s" in loud.stderr and "s left" in loud.stderr and "8/8" in loud.stderr
    quiet = v2v(*render_args(tmp_path / "b", quiet=True), check=True)
    assert "frames/s" not in quiet.stderr and "render [" not in quiet.stderr
    # What is left on stderr with --quiet is only the preset's readout-overrun warning.
    assert all(
        "READOUT OVERRUN" in ln or set(ln) <= {"!"} for ln in quiet.stderr.splitlines() if ln
    )
    log = (tmp_path / "b" / "render.log").read_text().splitlines()
    assert any("8 frames, 0 already complete, 8 to render" in ln for ln in log)
    assert sum(" rendered in " in ln and "frames/s" in ln and "s left" in ln for ln in log) == 8
    assert "done: 8 rendered, 0 already complete, 0 failed" in log[-1]
    assert any("WARNING: READOUT OVERRUN" in ln for ln in log)


def test_verify_exit_codes(tmp_path):
    assert v2v("verify", str(reference())).returncode == 0
    res = v2v("verify", str(tmp_path / "nothing"))
    assert res.returncode == 2 and "no such folder" in res.stderr
    (tmp_path / "empty").mkdir()
    res = v2v("verify", str(tmp_path / "empty"))
    assert res.returncode == 2 and "not a dataset" in res.stderr
