"""Atomic file writes: nothing a user already has is left half-written.

Every file csglab writes goes to a temporary file in the same folder first and is renamed onto
its target only once complete (``os.replace`` is atomic on one file system). The file gets the mode
any new file would get (0666 less the umask: 0644 under the usual umask 022), not mkstemp's 0600.
Temporary names carry the writer's process id: one a SIGKILL left behind (it cannot clean up after itself)
is removed by the next write of the same target, once that process is gone.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


def _clear_dead_temporaries(folder: Path, prefix: str) -> None:
    """Remove ``folder/<prefix><pid>…`` left by a writer process that no longer runs."""
    import re
    import shutil

    for p in folder.iterdir() if folder.is_dir() else ():
        m = re.match(r"(\d+)[.-]", p.name[len(prefix):]) if p.name.startswith(prefix) else None
        if m and int(m.group(1)) != os.getpid() and not _alive(int(m.group(1))):
            shutil.rmtree(p, ignore_errors=True) if p.is_dir() else p.unlink(missing_ok=True)


@contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; when the block succeeds it replaces ``path``, when
    it raises the temporary file is removed and ``path`` is untouched."""
    path = Path(path)
    _clear_dead_temporaries(path.parent, f".{path.name}.")
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.{os.getpid()}.", suffix=".tmp")
    try:
        os.fchmod(fd, 0o666 & ~_umask())
    finally:
        os.close(fd)
    try:
        yield Path(tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (flushed to disk before the rename)."""
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    return Path(path)


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths in one atomic step (Linux renameat2 RENAME_EXCHANGE); False where it is unavailable."""
    import ctypes
    import ctypes.util

    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    at_fdcwd, rename_exchange = -100, 2
    return fn(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0


@contextmanager
def atomic_folder(out: str | os.PathLike, replaces: tuple[str, ...] = ()) -> Iterator[Path]:
    """A result folder written as one set: yield an empty staging folder beside ``out``; when the block
    succeeds the staging folder takes ``out``'s place in one atomic exchange (Linux; two renames elsewhere),
    keeping every file of ``out`` except those named in ``replaces`` (earlier results of any kind, which are
    cleared so that nothing stale lies beside the new ones); when the block raises (or is interrupted)
    ``out`` is untouched and the staging folder removed. While the block runs ``out`` is locked (a hidden
    ``.NAME.lock`` file beside it, which stays): a second writer into the same folder gets ValueError naming
    it. ``out`` is created only on success."""
    import fcntl
    import shutil

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    lock_path = out.parent / f".{out.name}.lock"
    lock = open(lock_path, "a+")
    try:
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        lock.close()
        raise ValueError(f"another csglab run is writing {out} right now; wait for it or choose another --out"
                         ) from None
    for kind in ("staging", "old"):  # what a killed writer left: we hold the lock, so it is nobody's now
        _clear_dead_temporaries(out.parent, f".{out.name}.{kind}-")
    stage = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.staging-{os.getpid()}-"))
    os.chmod(stage, 0o777 & ~_umask())
    try:
        if out.is_dir():
            for p in out.iterdir():  # the user's own files stay (hard links: nothing is copied or lost)
                if p.name not in replaces:
                    target = stage / p.name
                    if p.is_dir() and not p.is_symlink():
                        shutil.copytree(p, target, symlinks=True, copy_function=os.link)
                    else:
                        os.link(p, target, follow_symlinks=False)
        yield stage
        if not out.exists():
            os.replace(stage, out)
        elif _exchange(stage, out):
            shutil.rmtree(stage)  # now the old folder
        else:
            old = out.parent / f".{out.name}.old-{os.getpid()}-"
            os.replace(out, old)
            os.replace(stage, out)
            shutil.rmtree(old)
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
    finally:
        lock.close()  # the lock file stays: unlinking it would let a waiting writer lock a dead inode
