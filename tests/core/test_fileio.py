from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from agilesight.fileio import atomic_open, atomic_write_text, default_file_mode, json_dumps


def test_atomic_write_replaces_whole_file_with_the_usual_mode(tmp_path: Path) -> None:
    p = tmp_path / "sub" / "a.txt"
    atomic_write_text(p, "hello")
    assert p.read_text() == "hello"
    assert p.stat().st_mode & 0o777 == default_file_mode()
    assert [q.name for q in p.parent.iterdir()] == ["a.txt"]


def test_failed_write_leaves_the_old_file_and_no_temporary(tmp_path: Path) -> None:
    p = tmp_path / "a.txt"
    p.write_text("old")
    with pytest.raises(RuntimeError), atomic_open(p, "w") as f:
        f.write("half")
        raise RuntimeError("killed")
    assert p.read_text() == "old"
    assert os.listdir(tmp_path) == ["a.txt"]


def _strict_loads(text: str):  # noqa: ANN202 - any JSON value
    def reject(name: str) -> None:
        raise ValueError(f"non-standard JSON constant {name}")

    return json.loads(text, parse_constant=reject)


def test_json_dumps_writes_non_finite_numbers_as_null() -> None:
    obj = {
        "nan": float("nan"),
        "inf": float("-inf"),
        "np": np.float32("nan"),
        "arr": np.array([1.0, np.inf, np.nan]),
        "nested": [{"x": (np.float64(2.5), float("inf"))}],
        "path": Path("a/b"),
        "int": np.int64(3),
    }
    d = _strict_loads(json_dumps(obj))
    assert d == {
        "nan": None,
        "inf": None,
        "np": None,
        "arr": [1.0, None, None],
        "nested": [{"x": [2.5, None]}],
        "path": "a/b",
        "int": 3,
    }
    with pytest.raises(ValueError, match="NaN"):
        _strict_loads(json.dumps({"x": float("nan")}))  # the check itself rejects what json writes
