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


# ---- result folders: one whole result, old or new --------------------------------------------


def test_atomic_folder_replaces_results_as_a_set_and_keeps_the_users_files(tmp_path):
    from csglab.atomic import atomic_folder

    out = tmp_path / "run"
    with atomic_folder(out, ("metrics.json", "table.json")) as stage:
        assert not out.exists()  # nothing appears before the set is complete
        (stage / "metrics.json").write_text("old")
        (stage / "table.json").write_text("stale ensemble table")
    (out / "notes.txt").write_text("mine")
    (out / "sub").mkdir()
    (out / "sub" / "x").write_text("also mine")
    with atomic_folder(out, ("metrics.json", "table.json")) as stage:
        (stage / "metrics.json").write_text("new")
    assert sorted(p.name for p in out.iterdir()) == ["metrics.json", "notes.txt", "sub"]
    assert (out / "metrics.json").read_text() == "new" and (out / "sub" / "x").read_text() == "also mine"
    assert sorted(p.name for p in tmp_path.iterdir()) == [".run.lock", "run"]  # no staging folder left


@pytest.mark.parametrize("error", [RuntimeError, KeyboardInterrupt])
def test_atomic_folder_interrupted_leaves_the_old_result(tmp_path, error):
    from csglab.atomic import atomic_folder

    out = tmp_path / "run"
    with atomic_folder(out, ("a", "b")) as stage:
        (stage / "a").write_text("old a")
        (stage / "b").write_text("old b")
    with pytest.raises(error), atomic_folder(out, ("a", "b")) as stage:
        (stage / "a").write_text("new a")
        raise error()
    assert {p.name: p.read_text() for p in out.iterdir()} == {"a": "old a", "b": "old b"}
    assert sorted(p.name for p in tmp_path.iterdir()) == [".run.lock", "run"]
    with pytest.raises(RuntimeError), atomic_folder(tmp_path / "never", ("a",)):
        raise RuntimeError
    assert not (tmp_path / "never").exists()  # a failed first run leaves no empty folder


def test_a_second_writer_into_the_same_folder_is_refused(tmp_path):
    from csglab.atomic import atomic_folder

    out = tmp_path / "run"
    with atomic_folder(out, ("a",)) as stage:
        (stage / "a").write_text("first")
        with pytest.raises(ValueError, match="another csglab run is writing"), atomic_folder(out, ("a",)):
            pass
    assert (out / "a").read_text() == "first"


def _fit_argv(out, steps):
    return ["fit", "--sample", "room_000", "--size", "36x48", "--k-total", "4", "--k-neg", "1", "--steps",
            str(steps), "--n-free", "3000", "--mesh-resolution", "16", "--quiet", "--out", str(out)]


def test_cli_fit_killed_mid_way_leaves_the_old_complete_result(tmp_path):
    """SIGKILL at several moments of a fit into a folder holding an earlier fit: every time the folder holds
    the earlier fit's four files, whole, or the new ones; never a mix, never a temporary file inside."""
    import json
    import signal
    import subprocess
    import sys
    import time

    from csglab.cli import FIT_FILES, main

    out = tmp_path / "run"
    assert main(_fit_argv(out, 5)) == 0
    before = {n: (out / n).read_bytes() for n in FIT_FILES}
    for delay in (0.5, 2.0, 4.0):
        p = subprocess.Popen([sys.executable, "-m", "csglab", *_fit_argv(out, 400)],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(delay)
        p.send_signal(signal.SIGKILL)
        p.wait()
        names = sorted(q.name for q in out.iterdir())
        assert names == sorted(FIT_FILES), names
        now = {n: (out / n).read_bytes() for n in FIT_FILES}
        assert now == before or json.loads(now["metrics.json"])["steps"] == 400, "a mix of two results"
    assert main(_fit_argv(out, 5)) == 0  # the next fit clears what the killed ones left beside the folder
    assert sorted(p.name for p in tmp_path.iterdir()) == [".run.lock", "run"]


def test_a_temporary_file_left_by_a_killed_writer_is_cleared_by_the_next_write(tmp_path):
    import os

    from csglab.atomic import write_bytes

    dead = tmp_path / ".x.json.4194305.abc.tmp"  # above Linux's largest pid: no such process
    live = tmp_path / f".x.json.{os.getppid()}.abc.tmp"  # a writer that still runs: kept
    dead.write_text("torn")
    live.write_text("in flight")
    write_bytes(tmp_path / "x.json", b"{}")
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([live.name, "x.json"])
