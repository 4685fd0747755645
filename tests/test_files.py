"""Atomic writes: what an interrupted or concurrent writer leaves behind."""

import json
import os
import stat
import threading

import pytest

from flexjax.files import atomic_json, atomic_write, json_safe


def test_interrupted_write_keeps_the_old_file_and_no_temporary(tmp_path):
    path = tmp_path / "table.json"
    atomic_json(path, {"rows": 1})

    def fail(f):
        f.write('{"rows": ')  # half a file, then the writer dies
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        atomic_write(path, fail)
    assert json.loads(path.read_text()) == {"rows": 1}
    assert os.listdir(tmp_path) == ["table.json"]


def test_concurrent_writers_leave_one_whole_file(tmp_path):
    path = tmp_path / "chunk.json"
    pad = "x" * 100_000  # large enough that interleaved writes would corrupt the JSON

    def writer(i):
        for _ in range(20):
            atomic_json(path, {"writer": i, "pad": pad})

    threads = [threading.Thread(target=writer, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    got = json.loads(path.read_text())
    assert got["writer"] in range(4) and got["pad"] == pad
    assert os.listdir(tmp_path) == ["chunk.json"]


def test_binary_write_and_permissions_follow_the_umask(tmp_path):
    path = tmp_path / "data.bin"
    atomic_write(path, lambda f: f.write(b"\x00\x01"), "wb")
    assert path.read_bytes() == b"\x00\x01"
    plain = tmp_path / "plain.bin"
    plain.write_bytes(b"")
    assert stat.S_IMODE(path.stat().st_mode) == stat.S_IMODE(plain.stat().st_mode)


def test_other_modes_are_refused(tmp_path):
    with pytest.raises(ValueError, match="mode"):
        atomic_write(tmp_path / "x", lambda f: None, "a")


def test_json_is_standard_with_non_finite_numbers_as_strings(tmp_path):
    """inf, -inf and NaN (numpy's too, nested in dicts, lists and tuples) are written as strings that
    float() reads back, never as the non-standard Infinity / NaN that Python's json writes by default."""
    import math

    import numpy as np

    path = tmp_path / "r.json"
    obj = {"a": math.inf, "b": [1.5, -math.inf, (np.float64("nan"), 2)], "c": {"d": np.float64(3.0)}, "e": None}
    atomic_json(path, obj, indent=1)
    text = path.read_text()
    got = json.loads(text, parse_constant=lambda c: pytest.fail(f"non-standard JSON constant {c}"))
    assert got == {"a": "inf", "b": [1.5, "-inf", ["nan", 2]], "c": {"d": 3.0}, "e": None} == json_safe(obj)
    assert float(got["a"]) == math.inf and math.isnan(float(got["b"][2][0]))
