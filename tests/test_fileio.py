"""Atomic writes: the result has ordinary permissions, a failure leaves the old file."""

import os
import stat

import pytest

from terrain_gym.fileio import atomic_path, write_json


def test_atomic_file_gets_the_umask_permissions(tmp_path):
    old = os.umask(0o022)
    try:
        write_json(tmp_path / "a.json", {"x": 1})
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "a.json").stat().st_mode) == 0o644  # not mkstemp's 0600


def test_failed_write_leaves_the_old_file(tmp_path):
    target = tmp_path / "b.json"
    write_json(target, {"x": 1})
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("interrupted")
    assert target.read_text().strip().startswith("{") and '"x": 1' in target.read_text()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b.json"]
