"""A run folder: what marks it as holding a run, and the lock one process holds while it writes there.

The lock is ``fcntl.flock`` on ``.mlsh.lock`` inside the folder, which also holds the writer's pid for the
message a second process gets. The kernel drops the lock when its holder dies (even by kill -9), so a
stale lock file never blocks a later run.
"""
from __future__ import annotations

import contextlib
import errno
import os
import shutil
from pathlib import Path
from typing import Iterator

LOCK_NAME = ".mlsh.lock"
# what a run writes into its folder; any of them marks the folder as holding a run
RUN_FILES = ("checkpoint.mlsh", "metrics.csv", "config.json")
RUN_OUTPUTS = RUN_FILES + ("metrics.csv.tmp", "training.png", "tensorboard")
# errors of the machine rather than of the program: reported in one line, not with a traceback
FAULT_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EACCES, errno.EPERM, errno.EROFS, errno.EIO,
                          errno.EFBIG})


class RunFolderError(ValueError):
    """The run folder cannot take this run: it holds another run, another process writes there, or it is
    not a folder."""


def check_output_folder(folder: str | os.PathLike, flag: str) -> None:
    """Refuse an output folder that is a file, under a file, or not writable (writes nothing)."""
    folder = Path(folder)
    for parent in [folder, *folder.parents]:
        if parent.exists():
            if not parent.is_dir():
                what = "a file" if parent == folder else f"under a file ({parent})"
                raise RunFolderError(f"{flag} {folder} is {what}; give a folder")
            if not os.access(parent, os.W_OK | os.X_OK):
                raise RunFolderError(f"{flag} {folder}: cannot write in {parent} (permission denied)")
            return


def holds_run(folder: str | os.PathLike) -> list[str]:
    """The run files in ``folder`` (empty: none, so a new run may start there)."""
    folder = Path(folder)
    return [name for name in RUN_FILES if (folder / name).exists()]


def check_new_run_folder(folder: str | os.PathLike, overwrite: bool, flag: str = "--out") -> None:
    """Refuse a path that cannot be a new run's folder (writes nothing)."""
    folder = Path(folder)
    check_output_folder(folder, flag)
    found = holds_run(folder) if folder.is_dir() else []
    if found and not overwrite:
        raise RunFolderError(f"{flag} {folder} holds a run ({', '.join(found)}); continue it with --resume {folder}, "
                             "replace it with --overwrite, or give another folder")


def clear_run(folder: str | os.PathLike) -> None:
    """Delete a previous run's files (for --overwrite; call with the lock held). Other files are left."""
    folder = Path(folder)
    for name in RUN_OUTPUTS:
        path = folder / name
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)
        elif path.exists() or path.is_symlink():
            path.unlink()


@contextlib.contextmanager
def locked(folder: str | os.PathLike) -> Iterator[None]:
    """Hold the exclusive lock of ``folder`` (created if needed); RunFolderError names the holder's pid."""
    import fcntl

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    fd = os.open(folder / LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            if exc.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "unknown"
            raise RunFolderError(f"{folder} is in use by another mlsh process (pid {holder}); wait for it to "
                                 "finish or stop it, then try again") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        try:
            yield
        finally:
            with contextlib.suppress(OSError):
                os.ftruncate(fd, 0)
            fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)
