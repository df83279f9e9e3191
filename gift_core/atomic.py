"""Atomic writes: a file or a folder is always either the old one or the new one, never half and never absent.

- `write_file(path, data)`: bytes / str, or a callable `write(tmp_path)`, into a temp file in the same folder;
  flushed and fsynced, `os.replace`d over path, then the folder is fsynced.
- `replace_dir(out_dir)`: yields a sibling `<name>.partial-<pid>` to build in; on success it is fsynced and
  swapped in: the old folder is renamed to `<name>.old`, the new one renamed in, then the old one deleted.
  A crash at any point leaves out_dir or `<name>.old`; `recover_dir` (run by every replace_dir, and
  callable on its own) puts `<name>.old` back where out_dir is missing and removes leftovers of dead writers.
"""

from __future__ import annotations

import os
import shutil
import threading
from contextlib import contextmanager
from pathlib import Path
from typing import Callable

PARTIAL = ".partial-"
ASIDE = ".old"
TEMP = ".tmp-"


def fsync_path(path: Path) -> None:
    """fsync a file or a folder (a folder's fsync makes the renames inside it durable)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_file(path: str | Path, data: bytes | str | Callable[[Path], object]) -> None:
    """Replace path with data in one rename; a failure leaves the old content (or no file) as it was.
    Temp files of this path that a killed writer left are removed first."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    _remove_dead(path.parent.glob(f".{path.name}{TEMP}*"), TEMP)
    tmp = path.with_name(f".{path.name}{TEMP}{os.getpid()}-{threading.get_ident()}")
    try:
        if callable(data):
            data(tmp)
        else:
            tmp.write_bytes(data.encode() if isinstance(data, str) else data)
        fsync_path(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_path(path.parent)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _remove_dead(paths, mark: str) -> None:
    """Remove the temp files / folders (named `...<mark><pid>...`) whose writer is no longer running."""
    for path in paths:
        pid = path.name.rsplit(mark, 1)[1].split("-")[0]
        if not pid.isdigit() or not _alive(int(pid)):
            if path.is_dir():
                shutil.rmtree(path, ignore_errors=True)
            else:
                path.unlink(missing_ok=True)


def recover_dir(out_dir: str | Path) -> None:
    """Undo what a crashed replace_dir left: restore `<name>.old` if out_dir is missing, else drop it; remove
    the partial folders of writers that are no longer running."""
    out_dir = Path(out_dir)
    aside = out_dir.with_name(out_dir.name + ASIDE)
    if aside.exists():
        if out_dir.exists():
            shutil.rmtree(aside)
        else:
            os.rename(aside, out_dir)
        fsync_path(out_dir.parent)
    if out_dir.parent.exists():
        _remove_dead(out_dir.parent.glob(f"{out_dir.name}{PARTIAL}*"), PARTIAL)


def _fsync_tree(folder: Path) -> None:
    for root, _, files in os.walk(folder):
        for name in files:
            fsync_path(Path(root) / name)
        fsync_path(Path(root))


@contextmanager
def replace_dir(out_dir: str | Path):
    """Yield a sibling temp folder; on success it replaces out_dir (a failure leaves out_dir as it was)."""
    out_dir = Path(out_dir)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    recover_dir(out_dir)
    partial = out_dir.with_name(f"{out_dir.name}{PARTIAL}{os.getpid()}")
    shutil.rmtree(partial, ignore_errors=True)   # left by a dead process whose pid this one reuses
    partial.mkdir()
    try:
        yield partial
        _fsync_tree(partial)
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise
    aside = out_dir.with_name(out_dir.name + ASIDE)
    if out_dir.exists():
        os.rename(out_dir, aside)
    os.rename(partial, out_dir)
    fsync_path(out_dir.parent)
    if aside.exists():
        shutil.rmtree(aside)
