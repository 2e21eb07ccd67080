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


def test_check_writable_creates_no_folder(tmp_path):
    from nn2mip.fileio import check_writable

    target = tmp_path / "a" / "b" / "out.json"
    assert check_writable(target) == target
    assert not (tmp_path / "a").exists()  # a later failure leaves nothing behind
    (tmp_path / "file").write_text("x")
    with pytest.raises(NotADirectoryError, match="is a file"):
        check_writable(tmp_path / "file" / "out.json")
    with pytest.raises(IsADirectoryError):
        check_writable(tmp_path)


def test_atomic_path_announces_new_folders_and_removes_them_on_failure(tmp_path, caplog):
    target = tmp_path / "new" / "sub" / "out.txt"
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("writer failed")
    assert not (tmp_path / "new").exists()
    with caplog.at_level("INFO", logger="nn2mip"), atomic_path(target) as tmp:
        tmp.write_text("whole")
    assert target.read_text() == "whole"
    assert any("created folder" in r.getMessage() for r in caplog.records)
    umask = os.umask(0)
    os.umask(umask)
    assert target.stat().st_mode & 0o777 == 0o666 & ~umask
