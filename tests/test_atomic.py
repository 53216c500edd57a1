import os
import stat

import pytest

from csglab.atomic import atomic_path, write_bytes


def test_write_bytes_replaces_whole_file(tmp_path):
    target = tmp_path / "out.json"
    target.write_bytes(b"old")
    write_bytes(target, b"new contents")
    assert target.read_bytes() == b"new contents"
    assert [p.name for p in tmp_path.iterdir()] == ["out.json"]


def test_failure_leaves_target_untouched(tmp_path):
    target = tmp_path / "keep.txt"
    target.write_bytes(b"precious")
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_bytes(b"half")
        raise RuntimeError("disk full")
    assert target.read_bytes() == b"precious"
    assert [p.name for p in tmp_path.iterdir()] == ["keep.txt"]


@pytest.mark.parametrize("umask, mode", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_written_files_follow_the_umask(tmp_path, umask, mode):
    old = os.umask(umask)
    try:
        target = write_bytes(tmp_path / "a.json", b"{}")
        assert stat.S_IMODE(target.stat().st_mode) == mode
        target.chmod(0o600)  # replacing a file gives the new file the umask's mode, not the old one's
        write_bytes(target, b"[]")
        assert stat.S_IMODE(target.stat().st_mode) == mode
    finally:
        os.umask(old)
