import os
import stat

import pytest

from nn2mip.fileio import atomic_path


def test_atomic_write_refuses_overwrite_and_uses_normal_permissions(tmp_path):
    target = tmp_path / "out.json"
    with atomic_path(target) as tmp:
        tmp.write_text("one")
    assert target.read_text() == "one"
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(target.stat().st_mode) == 0o666 & ~umask
    with pytest.raises(FileExistsError, match="--force"):
        with atomic_path(target) as tmp:
            tmp.write_text("two")
    assert target.read_text() == "one"
    with atomic_path(target, force=True) as tmp:
        tmp.write_text("two")
    assert target.read_text() == "two"


def test_failed_write_leaves_no_file_and_no_temporary(tmp_path):
    target = tmp_path / "out.json"
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text("partial")
            raise RuntimeError("writer failed")
    assert list(tmp_path.iterdir()) == []
