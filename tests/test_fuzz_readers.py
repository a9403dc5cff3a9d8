"""Property-based tests: every reader, fed arbitrary or mutated input, raises its own error
type naming the file (DatasetError / ConfigError) or parses; nothing else escapes, nothing crashes."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from _datasets import reference
from frames.dataset import open_dataset
from frames.errors import DatasetError
from frames.exr import read_frame, read_header, read_signal
from frames.tables import read_logs, read_truth
from frames.verify import verify_dataset
from scenes.config import ConfigError, apply_overrides, load_config
from scenes.presets import preset

# Modest by default so the suite stays fast; V2V_FUZZ_EXAMPLES=2000 for a longer hunt.
FUZZ = settings(
    max_examples=int(os.environ.get("V2V_FUZZ_EXAMPLES", 60)),
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)


@pytest.fixture(scope="module")
def ref():
    return reference()


@pytest.fixture(scope="module")
def exr_bytes(ref):
    return sorted((ref / "frames").iterdir())[0].read_bytes()


def _mutate(data: bytes, draw) -> bytes:
    """Flip, overwrite, cut or insert bytes; biased to the header, where the structure is."""
    b = bytearray(data)
    for _ in range(draw(st.integers(1, 6))):
        kind = draw(st.sampled_from(["flip", "set", "cut", "insert", "delete"]))
        hi = min(len(b) - 1, draw(st.sampled_from([400, 2000, len(b) - 1])))
        if hi < 1:
            break
        i = draw(st.integers(0, hi))
        if kind == "flip":
            b[i] ^= 1 << draw(st.integers(0, 7))
        elif kind == "set":
            b[i] = draw(st.integers(0, 255))
        elif kind == "cut":
            del b[i:]
        elif kind == "insert":
            b[i:i] = draw(st.binary(min_size=1, max_size=16))
        else:
            del b[i : i + draw(st.integers(1, 64))]
    return bytes(b)


def _reads_or_dataset_error(fn, path: Path):
    try:
        return fn(path)
    except DatasetError as e:
        assert str(path) in str(e), f"error does not name the file: {e}"
        return None


def test_a_row_starts_attribute_of_an_unknown_type_is_a_dataset_error(exr_bytes, tmp_path):
    # A bit flip in the attribute's type name (found by the fuzz test below): OpenEXR reads the
    # attribute back as opaque bytes, which the reader must refuse with the file's name.
    key = b"rendered_row_start_s\x00floatvector\x00"
    assert exr_bytes.count(key) == 1
    p = tmp_path / "t000_f00000.exr"
    p.write_bytes(exr_bytes.replace(key, b"rendered_row_start_s\x00floatvectos\x00"))
    for reader in (read_header, read_signal, read_frame):  # every reader alike
        with pytest.raises(DatasetError, match="rendered_row_start_s") as e:
            reader(p)
        assert str(p) in str(e.value)


@FUZZ
@given(data=st.data())
def test_mutated_exr_raises_dataset_error_or_reads(data, exr_bytes, tmp_path_factory):
    p = tmp_path_factory.mktemp("exr") / "t000_f00000.exr"
    p.write_bytes(_mutate(exr_bytes, data.draw))
    _reads_or_dataset_error(read_header, p)
    fr = _reads_or_dataset_error(read_frame, p)
    if fr is not None:
        assert fr.rgb.shape == (fr.meta.height_px, fr.meta.width_px, 3)
    sig = _reads_or_dataset_error(read_signal, p)
    assert (sig is None) == (fr is None)
    if sig is not None:
        np.testing.assert_array_equal(sig[1], fr.signal)


@FUZZ
@given(
    blob=st.one_of(
        st.binary(max_size=300),
        st.binary(max_size=300).map(lambda b: b"v/1\x01" + b),
        st.binary(max_size=300).map(lambda b: b"\x89PNG\r\n\x1a\n" + b),
        st.binary(max_size=300).map(lambda b: b"II*\x00" + b),
    )
)
def test_arbitrary_bytes_as_exr(blob, tmp_path_factory):
    p = tmp_path_factory.mktemp("raw") / "x.exr"
    p.write_bytes(blob)
    with pytest.raises(DatasetError, match="x.exr"):
        read_frame(p)
    with pytest.raises(DatasetError, match="x.exr"):
        read_header(p)


def _mutate_text(text: str, draw) -> str:
    lines = text.splitlines(keepends=True)
    for _ in range(draw(st.integers(1, 4))):
        kind = draw(st.sampled_from(["dup", "drop", "edit", "cut", "junk", "swap"]))
        if not lines:
            break
        i = draw(st.integers(0, len(lines) - 1))
        if kind == "dup":
            lines.insert(i, lines[i])
        elif kind == "drop":
            del lines[i]
        elif kind == "edit":
            fields = lines[i].rstrip("\n").split(",")
            j = draw(st.integers(0, len(fields) - 1))
            fields[j] = draw(
                st.sampled_from(
                    [
                        "",
                        "nan",
                        "inf",
                        "-inf",
                        "1e999",
                        "x",
                        '"',
                        "1,2",
                        "t999_f00000",
                        "\x00",
                        " 1 ",
                    ]
                )
            )
            lines[i] = ",".join(fields) + "\n"
        elif kind == "cut":
            lines[i] = lines[i][: draw(st.integers(0, len(lines[i])))]
            del lines[i + 1 :]
        elif kind == "junk":
            lines.insert(i, draw(st.text(max_size=40)) + "\n")
        else:
            j = draw(st.integers(0, len(lines) - 1))
            lines[i], lines[j] = lines[j], lines[i]
    return "".join(lines)


@pytest.mark.slow
@FUZZ
@given(data=st.data(), which=st.sampled_from(["logs.csv", "truth.csv"]))
def test_mutated_csv_raises_dataset_error_or_parses(data, which, ref, tmp_path_factory):
    p = tmp_path_factory.mktemp("csv") / which
    p.write_text(_mutate_text((ref / which).read_text(), data.draw))
    reader = read_logs if which == "logs.csv" else read_truth
    table = _reads_or_dataset_error(reader, p)
    if table is not None:
        ids = list(table["frame_id"])
        assert len(ids) == len(set(ids)), "duplicated frame ids were accepted"
        n = {len(v) for v in table.values()}
        assert len(n) == 1, "columns of different lengths"


@FUZZ
@given(blob=st.binary(max_size=200))
def test_csv_readers_on_arbitrary_bytes(blob, tmp_path_factory):
    p = tmp_path_factory.mktemp("csvb") / "logs.csv"
    p.write_bytes(blob)
    _reads_or_dataset_error(read_logs, p)
    _reads_or_dataset_error(read_truth, p)


json_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(10**6), 10**6)
    | st.floats(allow_nan=True)
    | st.text(max_size=8),
    lambda kids: (
        st.lists(kids, max_size=4) | st.dictionaries(st.text(max_size=8), kids, max_size=4)
    ),
    max_leaves=12,
)


@FUZZ
@given(data=st.data())
def test_open_dataset_with_any_dataset_json(data, ref, tmp_path_factory):
    root = tmp_path_factory.mktemp("ds") / "ds"
    shutil.copytree(ref, root, ignore=shutil.ignore_patterns("*.exr"))
    raw = data.draw(
        st.one_of(
            st.binary(max_size=100),
            json_values.map(lambda v: json.dumps(v).encode()),
            st.dictionaries(
                st.sampled_from(["lamps", "frame_ids", "config", "name"]), json_values
            ).map(lambda v: json.dumps(v).encode()),
        )
    )
    (root / "dataset.json").write_bytes(raw)
    try:
        open_dataset(root)
    except DatasetError as e:
        assert str(root) in str(e)
    rep = verify_dataset(root)  # never raises for a folder that is a dataset
    assert all(str(root) in str(p) for p in rep.problems)


def _config_mutations():
    base = preset("small")
    keys = [
        ("camera", "width_px"),
        ("shutter", "readout_s"),
        ("shutter", "mode"),
        ("render", "spp"),
        ("lamps", "separation_m"),
        ("sweep", "n_frames"),
        ("render", "pixel_type"),
        ("nope",),
        ("camera", "nope"),
        ("effects",),
        ("tracks",),
        ("sweep", "gaps_m"),
    ]
    return st.lists(st.tuples(st.sampled_from(keys), json_values), max_size=3).map(
        lambda muts: _apply(base, muts)
    )


def _apply(base, muts):
    d = json.loads(json.dumps(base))
    for path, v in muts:
        node = d
        for k in path[:-1]:
            node = node.setdefault(k, {})
        node[path[-1]] = v
    return d


@FUZZ
@given(cfg=_config_mutations())
def test_load_config_raises_config_error_or_loads(cfg):
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            load_config(cfg)
        except ConfigError as e:
            assert str(e)


@FUZZ
@given(items=st.lists(st.text(max_size=30), max_size=4))
def test_apply_overrides_raises_config_error_or_applies(items):
    try:
        out = apply_overrides(preset("small"), items)
    except ConfigError:
        return
    assert isinstance(out, dict)
