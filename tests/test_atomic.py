"""Atomic writes: the file appears whole or not at all, with the mode a plain open() would give it."""

import os
import stat

import pytest

from irl_gym.atomic import atomic_write, write_json_atomic


def test_atomic_write_gives_the_umask_mode_not_mkstemps_private_one(tmp_path):
    old = os.umask(0o022)
    try:
        import importlib

        import irl_gym.atomic as atomic

        importlib.reload(atomic)  # the umask is read once, at import
        p = atomic.write_json_atomic(tmp_path / "r.json", {"a": 1})
        plain = tmp_path / "plain.json"
        plain.write_text("{}")
        assert stat.S_IMODE(p.stat().st_mode) == stat.S_IMODE(plain.stat().st_mode) == 0o644
    finally:
        os.umask(old)
        importlib.reload(atomic)


def test_atomic_write_leaves_the_old_file_on_error(tmp_path):
    p = write_json_atomic(tmp_path / "r.json", {"a": 1})
    with pytest.raises(RuntimeError):
        with atomic_write(p) as f:
            f.write(b"half")
            raise RuntimeError("boom")
    assert p.read_text() == '{\n  "a": 1\n}'
    assert [q.name for q in tmp_path.iterdir()] == ["r.json"]  # no temporary file left behind
