"""A failed write keeps the previous file and leaves nothing behind; numpy's savez keeps
the target's name (it appends `.npz` to names without it)."""

import numpy as np
import pytest

from harness import atomic


def test_failed_write_keeps_old_file(tmp_path):
    path = tmp_path / "results.jsonl"
    atomic.write_text(path, "old\n")

    def broken(tmp):
        tmp.write_text("half")
        raise RuntimeError("killed mid-write")

    with pytest.raises(RuntimeError):
        atomic.replace_with(path, broken)
    assert path.read_text() == "old\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results.jsonl"]


def test_npz_lands_at_the_target_name(tmp_path):
    path = atomic.replace_with(tmp_path / "goals.npz",
                               lambda tmp: np.savez_compressed(tmp, x=np.arange(3)))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["goals.npz"]
    with np.load(path) as f:
        np.testing.assert_array_equal(f["x"], np.arange(3))
