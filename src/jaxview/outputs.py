"""Result files and directories that are complete or absent, and never clobbered.

Every command that writes results goes through these two context managers:

* `atomic_file(path, force)`: yields a hidden temporary path beside ``path``;
  when the block ends without an error it is renamed onto ``path`` (one
  `os.replace`, atomic on POSIX), otherwise it is deleted.
* `atomic_dir(path, force)`: the same for a run directory: the block writes
  into a hidden ``.NAME.partial-PID`` sibling, which replaces ``path`` only when
  the block succeeds. A run killed midway leaves ``path`` as it was (absent, or
  the previous complete results); its hidden partial directory is removed by
  the next run to the same ``path``.

An existing ``path`` (for a directory: one that is not empty) is an
`OutputError` unless ``force`` is set, and the check happens before any work.
"""

from __future__ import annotations

import contextlib
import os
import shutil
from collections.abc import Iterator
from pathlib import Path


class OutputError(ValueError):
    """Results would be overwritten (or cannot be written); the message says which and how to proceed."""


def _partial(path: Path) -> Path:
    return path.parent / f".{path.name}.partial-{os.getpid()}"


def check_new(path: str | Path, force: bool) -> Path:
    """``path`` if writing there loses nothing (or ``force``), else an OutputError."""
    path = Path(path)
    if path.name in ("", ".", ".."):  # ".", "" or "x/..": the rename at the end would fail (or move the cwd)
        raise OutputError(f"{str(path)!r}: name the output itself, not '.' or '..'")
    if force or not path.exists():
        return path
    if path.is_dir() and not any(path.iterdir()):
        return path
    what = "directory" if path.is_dir() else "file"
    raise OutputError(f"{path}: the {what} exists and would be overwritten; pass --force to replace it")


@contextlib.contextmanager
def atomic_file(path: str | Path, force: bool = False) -> Iterator[Path]:
    """Write ``path`` all at once: yields a temporary path to write to, renamed on success."""
    path = check_new(path, force)
    if path.is_dir():
        raise OutputError(f"{path}: is a directory, not a file")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.parent / f".{path.stem}.partial-{os.getpid()}{path.suffix}"  # writers pick formats from the suffix
    try:
        yield tmp
        if not tmp.exists():
            raise OutputError(f"{path}: nothing was written")
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


@contextlib.contextmanager
def atomic_dir(path: str | Path, force: bool = False) -> Iterator[Path]:
    """Fill a run directory all at once: yields an empty temporary directory that
    replaces ``path`` when the block succeeds, and is deleted when it fails."""
    path = check_new(path, force)
    if path.exists() and not path.is_dir():
        raise OutputError(f"{path}: is a file, not a directory")
    path.parent.mkdir(parents=True, exist_ok=True)
    for stale in path.parent.glob(f".{path.name}.partial-*"):  # left by killed runs
        shutil.rmtree(stale, ignore_errors=True)
    tmp = _partial(path)
    tmp.mkdir()
    try:
        yield tmp
        old = path.parent / f".{path.name}.old-{os.getpid()}"
        if path.exists():
            os.replace(path, old)
        os.replace(tmp, path)
        shutil.rmtree(old, ignore_errors=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
