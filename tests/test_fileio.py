"""Atomic output: an interrupted write never damages an existing file."""

import numpy as np
import pytest

from lavctl.fileio import atomic_path, write_columns_csv


def test_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    target = tmp_path / "out.csv"
    target.write_text("good\n")
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("interrupted")
    assert target.read_text() == "good\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.csv"]


def test_columns_csv(tmp_path):
    path = write_columns_csv(tmp_path / "c.csv", {"t_s": np.array([0.0, 0.5]), "x_m": np.array([1.0, 2.0])})
    assert path.read_text().splitlines() == ["t_s,x_m", "0.0,1.0", "0.5,2.0"]
