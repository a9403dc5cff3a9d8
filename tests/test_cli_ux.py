"""The command line as a new user meets it: listings, help, argument errors, clean messages for
damaged files, progress that stays readable in a log. Each test pins one rough edge of issue 12."""

from __future__ import annotations

import io
import subprocess
import sys

from _datasets import (
    ROOT,
    copy_dataset,
    exr_header_bytes,
    final_frames,
    reference,
    render_args,
    v2v,
)
from frames.progress import Progress


def test_bare_v2v_is_a_usage_error_on_stderr_and_help_is_output():
    bare = v2v()
    assert bare.returncode == 2 and bare.stdout == ""
    assert "usage: v2v COMMAND" in bare.stderr and "no command given" in bare.stderr
    assert all(name in bare.stderr for name in ("render-dataset", "evaluate", "diagnose", "show"))
    asked = v2v("--help")
    assert asked.returncode == 0 and asked.stderr == "" and "usage: v2v COMMAND" in asked.stdout


def test_diagnose_help_is_plain_text_and_documents_dataset():
    h = v2v("diagnose", "--help")
    assert h.returncode == 0 and "``" not in h.stdout
    dataset_help = h.stdout.split("options:")[1].split("--dataset DIR")[1].split("--model")[0]
    assert "dataset folder" in dataset_help


def test_diagnose_rejects_negative_counts_before_any_work(tmp_path):
    for flag in ("--null-runs", "--images"):
        r = v2v("diagnose", "--dataset", str(tmp_path / "nothing"), flag, "-3")
        assert r.returncode == 2
        assert f"argument {flag}: expected a whole number >= 0, got '-3'" in r.stderr


def test_unknown_config_key_names_its_level_and_suggests_the_right_one(tmp_path):
    r = v2v(
        "render-dataset",
        "--preset",
        "small",
        "--out",
        str(tmp_path / "x"),
        "--set",
        "shuter.readout_s=0.01",
    )
    assert r.returncode == 2
    assert "error: config: unknown key(s) 'shuter'" in r.stderr and ": :" not in r.stderr
    assert "did you mean 'shutter'?" in r.stderr
    r = v2v(
        "render-dataset",
        "--preset",
        "small",
        "--out",
        str(tmp_path / "x"),
        "--set",
        "shutter.redout_s=0.01",
    )
    assert (
        "shutter: unknown key(s) 'redout_s'" in r.stderr and "did you mean 'readout_s'?" in r.stderr
    )


def test_truncated_exr_gives_one_clean_message_and_nothing_from_openexr(tmp_path):
    p = final_frames(reference())[0]
    bad = tmp_path / p.name
    data = p.read_bytes()
    head = exr_header_bytes(data)  # cut halfway into the pixel data
    bad.write_bytes(data[: head + (len(data) - head) // 2])
    code = (
        "import sys; from frames.exr import read_frame\n"
        "try:\n    read_frame(sys.argv[1])\nexcept Exception as e:\n    print('ERR', e)\n"
    )
    r = subprocess.run(
        [sys.executable, "-c", code, str(bad)], cwd=ROOT, capture_output=True, text=True, timeout=60
    )
    assert r.stderr == "", r.stderr  # OpenEXR's own "FILE: (EXR_ERR_...)"
    lines = r.stdout.splitlines()
    assert len(lines) == 1, r.stdout  # no "Warning: Exception raised ..."
    assert lines[0].startswith(f"ERR {bad}: the header reads but the pixel data is truncated")
    assert "EXR_ERR" in lines[0]  # OpenEXR's detail, inside the message


def test_damaged_and_good_frames_read_from_many_threads_leave_stdout_working(tmp_path):
    frames = final_frames(reference())
    bad = tmp_path / "bad.exr"
    bad.write_bytes(frames[0].read_bytes()[:3000])
    code = (
        "import sys, concurrent.futures as cf\nfrom frames.exr import read_frame\n"
        "def one(p):\n    try:\n        return read_frame(p).meta.frame_id\n"
        "    except Exception as e:\n        return 'ERR'\n"
        "with cf.ThreadPoolExecutor(4) as ex:\n    got = list(ex.map(one, sys.argv[1:]))\n"
        "print(' '.join(got))\nprint('after', file=sys.stderr)\n"
    )
    paths = [str(p) for p in frames] + [str(bad)] * 4
    r = subprocess.run(
        [sys.executable, "-c", code, *paths], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert r.stdout.split() == [p.stem for p in frames] + ["ERR"] * 4, r.stdout
    assert r.stderr == "after\n", r.stderr


def test_progress_redraws_in_place_only_on_a_terminal():
    class Tty(io.StringIO):
        def isatty(self):
            return True

    log, tty = io.StringIO(), Tty()
    for stream in (log, tty):
        bar = Progress("evaluate", 54, stream=stream)
        for _ in range(54):
            bar.step()
        bar.finish()
    assert "\r" not in log.getvalue()
    lines = log.getvalue().splitlines()
    assert 2 <= len(lines) <= 11 and lines[-1].startswith("evaluate [" + "#" * 30 + "] 54/54")
    assert tty.getvalue().count("\r") == 54 and tty.getvalue().endswith("\n")


def test_render_and_evaluate_progress_in_a_redirected_log(tmp_path):
    r = v2v(*render_args(tmp_path / "a", quiet=False), check=True)
    assert "\r" not in r.stderr and "render [" in r.stderr and "8/8" in r.stderr
    e = v2v(
        "evaluate",
        "--dataset",
        str(reference()),
        "--out",
        str(tmp_path / "res"),
        "--no-plots",
        check=True,
    )
    assert "\r" not in e.stderr and "frame 8/8" not in e.stderr
    assert any(ln.startswith("evaluate [") and "8/8" in ln for ln in e.stderr.splitlines()), (
        e.stderr
    )


def test_verify_takes_dataset_like_every_stage(tmp_path):
    ok = v2v("verify", "--dataset", str(reference()))
    assert ok.returncode == 0 and "0 problems" in ok.stdout
    assert v2v("verify", str(reference())).returncode == 0  # positional kept
    ds = copy_dataset(reference(), tmp_path / "ds")
    final_frames(ds)[0].unlink()
    assert v2v("verify", "--dataset", str(ds)).returncode == 1
    both = v2v("verify", str(ds), "--dataset", str(ds))
    assert both.returncode == 2 and "give the dataset folder once" in both.stderr
    assert v2v("verify").returncode == 2


def test_report_needs_a_diagnose_folder(tmp_path):
    r = v2v("report", str(tmp_path))
    assert r.returncode == 2 and r.stdout == ""
    assert (
        f"v2v report: error: {tmp_path / 'diagnosis.json'}: no readable diagnosis.json" in r.stderr
    )
    (tmp_path / "diagnosis.json").write_text('{"model": "paper", "ladder": []}')
    r = v2v("report", str(tmp_path))
    assert r.returncode == 2 and "lacks dataset, summary, ranking: expected" in r.stderr
    assert "Traceback" not in r.stderr
    r = v2v("report", str(tmp_path), "--images", "-1")
    assert r.returncode == 2 and "argument --images: expected a whole number >= 0" in r.stderr
    h = v2v("report", "--help")
    assert h.returncode == 0 and "``" not in h.stdout and "diagnosis.json" in h.stdout


def test_api_functions_stay_functions_once_their_commands_are_imported():
    """v2v.show and v2v.report name functions; the commands' modules (v2v.preview, v2v.redraw)
    must not take those names, or importing them would replace the functions on the package."""
    code = (
        "import v2v, v2v.preview, v2v.redraw, v2vcli, importlib\n"
        "for name, (mod, _) in v2vcli.COMMANDS.items(): importlib.import_module(mod)\n"
        "assert all(callable(getattr(v2v, n)) for n in v2v.__all__), v2v.__all__\n"
    )
    p = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert p.returncode == 0, p.stderr
