"""Rule 3 of the reliability contract, for the writers every command uses (hgadapt/_files.py):
results are replaced atomically, a failed write keeps the earlier file, and JSON is strict."""

import json
import math
import os

import numpy as np
import pytest

from hgadapt._files import atomic_path, strict_json, write_json, write_text
from hgadapt.result import Result


def _strict_load(path):
    def refuse(name):
        raise AssertionError(f"non-standard JSON constant {name} in {path}")
    with open(path) as fh:
        return json.load(fh, parse_constant=refuse)


def test_json_is_strict_non_finite_numbers_are_null(tmp_path):
    data = {"nan": math.nan, "inf": -math.inf, "np": np.float64("nan"), "ok": 1.5,
            "nested": [{"x": math.inf}, (2.0, np.float32(3.0))], "arr": np.array([1.0, np.nan])}
    path = tmp_path / "s.json"
    write_json(path, data)
    got = _strict_load(path)
    assert got == {"nan": None, "inf": None, "np": None, "ok": 1.5, "nested": [{"x": None}, [2.0, 3.0]],
                   "arr": [1.0, None]}
    assert strict_json({"a": [math.nan]}) == {"a": [None]}


def test_a_failed_write_keeps_the_earlier_file_and_leaves_no_temporary(tmp_path):
    path = tmp_path / "r.txt"
    write_text(path, "good\n")
    with pytest.raises(RuntimeError):
        with atomic_path(path) as tmp:
            with open(tmp, "w") as fh:
                fh.write("half")
            raise RuntimeError("disk full")
    assert path.read_text() == "good\n"
    assert os.listdir(tmp_path) == ["r.txt"]


class _Rows:
    """A result's rows whose second block of rows fails to come, as a write interrupted halfway would."""

    def __init__(self):
        from hgadapt.result import _CSV_BLOCK
        self.block = np.zeros(_CSV_BLOCK, dtype=[("time", "f8"), ("y", "f8")])

    def __len__(self):
        return 2 * len(self.block)

    def __getitem__(self, rows):
        if rows.start:
            raise OSError("interrupted")
        return self.block


class _Breaks:
    names = ["time", "y"]
    data = _Rows()


def test_a_result_csv_that_fails_halfway_keeps_the_earlier_csv(tmp_path):
    path = tmp_path / "cosim.csv"
    good = Result.from_columns({"time": np.array([0.0, 1.0]), "y": np.array([2.0, 3.0])}, {})
    good.to_csv(path)
    before = path.read_text()
    with pytest.raises(OSError):
        Result.to_csv(_Breaks(), path)
    assert path.read_text() == before
    assert sorted(os.listdir(tmp_path)) == ["cosim.csv"]


def test_design_json_and_result_metadata_are_written_whole(tmp_path, d2):
    d2.to_json(tmp_path / "d.json")
    assert _strict_load(tmp_path / "d.json")["S"] == d2.S
    r = Result.from_columns({"time": np.array([0.0])}, {"note": math.nan, "T": 1e-3})
    r.to_json_meta(tmp_path / "m.json")
    assert _strict_load(tmp_path / "m.json") == {"note": None, "T": 1e-3}


def test_a_result_csv_is_what_csv_writer_writes_row_by_row(tmp_path, monkeypatch):
    """Result.to_csv writes column by column, in blocks of rows: the same bytes as the csv module writing
    each row (a float as its repr, a boolean as 0/1), for every kind of value and across blocks."""
    import csv

    import numpy as np
    from hgadapt import result
    from hgadapt.result import Result
    monkeypatch.setattr(result, "_CSV_BLOCK", 1000)
    n = 4321                                           # four whole blocks and part of a fifth
    data = np.zeros(n, dtype=[("time", "f8"), ("y", "f8"), ("k", "i4"), ("flag", "?")])
    rng = np.random.default_rng(17)
    data["time"] = np.arange(n) * 1e-4
    data["y"] = rng.standard_normal(n) * 10.0 ** rng.integers(-320, 308, n)
    data["y"][::7], data["y"][1::11], data["y"][2::13], data["y"][3::17] = np.nan, np.inf, -np.inf, -0.0
    data["k"] = rng.integers(-5, 5, n)
    data["flag"] = rng.random(n) < 0.5
    Result(data, {}).to_csv(tmp_path / "r.csv")
    with open(tmp_path / "expected.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(data.dtype.names)
        for row in data:
            w.writerow([int(v) if isinstance(v, (bool, np.bool_)) else repr(float(v)) for v in row])
    assert (tmp_path / "r.csv").read_bytes() == (tmp_path / "expected.csv").read_bytes()
