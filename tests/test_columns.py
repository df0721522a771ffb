"""CSV columns: the compiled writer gives the very bytes of numpy's savetxt ("%.10g"), which the
Python path runs, on values of every magnitude, the rounding edges, -0, NaN and infinities, and
on strided views (the cues' columns of an (N, 6) array)."""

import shutil

import numpy as np
import pytest

from workbench.reports import columns


def _values(rng, n):
    """Every kind of float the writer meets or could: normal values over 600 decades,
    subnormals, integers, ten-digit rounding edges (x.xxxxxxxxx5 and 9.9999999995 carries)."""
    spread = rng.standard_normal(n) * 10.0 ** rng.integers(-300, 300, n)
    edges = (rng.integers(10**9, 10**10, n) + 0.5) * 10.0 ** rng.integers(-20, 20, n)
    carries = np.array([9.9999999995, 99999.999995, 0.00099999999995, 9.99999999949999, 1e-5,
                        1e-4, 123456789.0, 1234567890.0, 12345678901.0, 5e-324, 2.2250738585072014e-308,
                        1.7976931348623157e308, 0.0, -0.0, np.nan, -np.nan, np.inf, -np.inf, 1.0, -1.0])
    return np.concatenate([spread, edges, rng.integers(-10**6, 10**6, n).astype(float),
                           rng.uniform(-1, 1, n) * 1e-310, np.resize(carries, n)])


def _savetxt(path, cols):
    with open(path, "w", newline="") as fh:
        fh.write(",".join(cols) + "\n")
        np.savetxt(fh, np.column_stack(list(cols.values())), delimiter=",", fmt="%.10g")


@pytest.mark.skipif(shutil.which("g++") is None, reason="no g++ here")
def test_the_compiled_writer_writes_savetxts_bytes(tmp_path):
    rng = np.random.default_rng(7)
    assert columns._library() is not None
    cues = _values(rng, 6000).reshape(-1, 5)   # strided columns
    n = len(cues)
    cols = {f"c{j}": cues[:, j] for j in range(5)} | {"t_s": np.arange(n) * 1e-3,
                                                     "flag": (np.arange(n) % 3 == 0)}
    columns.write_columns(tmp_path / "a.csv", cols)
    _savetxt(tmp_path / "b.csv", cols)
    assert (tmp_path / "a.csv").read_bytes() == (tmp_path / "b.csv").read_bytes()
    assert n > columns.BLOCK_ROWS   # more than one block


def test_the_python_path_writes_the_same_bytes_a_block_at_a_time(tmp_path, monkeypatch):
    rng = np.random.default_rng(8)
    monkeypatch.setattr(columns, "_library", lambda: None)
    n = 2 * columns.BLOCK_ROWS + 17
    cols = {"x": rng.standard_normal(n), "y": _values(rng, n // 5 + 1)[:n]}
    columns.write_columns(tmp_path / "a.csv", cols)
    _savetxt(tmp_path / "b.csv", cols)
    assert (tmp_path / "a.csv").read_bytes() == (tmp_path / "b.csv").read_bytes()


def test_no_rows_and_unequal_columns(tmp_path):
    columns.write_columns(tmp_path / "a.csv", {"x": np.zeros(0), "y": np.zeros(0)})
    assert (tmp_path / "a.csv").read_text() == "x,y\n"
    with pytest.raises(ValueError, match="a.csv: columns of different lengths"):
        columns.write_columns(tmp_path / "a.csv", {"x": np.zeros(3), "y": np.zeros(2)})
