"""The one atomic file writer of every stage: a reader never sees a half-written file.

Forms: :func:`atomic_write` (a callback writes a temporary path: Parquet, safetensors, figures,
``torch.save``), :func:`atomic_write_text`, :func:`atomic_write_json` and :func:`atomic_write_bytes`.
Each writes ``.<name>.<random>.tmp`` beside the target, gives it the mode a plain ``open`` gives
(0666 & ~umask), fsyncs it, renames it over the target and fsyncs the folder, so that after a
crash the target is the old file or the whole new one. Bottom layer: imports no stage.
"""

from __future__ import annotations

import contextlib
import json
import os
import secrets
import stat
from collections.abc import Callable
from pathlib import Path
from typing import Any


def _create_temporary(path: Path) -> tuple[int, Path]:
    """Create ``.<name>.<random>.tmp`` beside ``path`` exclusively; return its descriptor and path.

    Created with mode 0666 so that the kernel applies the umask, as for any plain ``open``
    (``tempfile.mkstemp`` makes 0600: a published report or checkpoint others could not read).
    """
    while True:
        tmp = path.parent / f".{path.name}.{secrets.token_hex(4)}.tmp"
        try:
            return os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0), 0o666), tmp
        except FileExistsError:
            continue


def _fsync_folder(folder: Path) -> None:
    """Make a rename in ``folder`` durable (a no-op where the file system cannot fsync folders)."""
    with contextlib.suppress(OSError):
        fd = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def atomic_write(path: str | os.PathLike[str], write: Callable[[Path], object], *, fsync: bool = True) -> None:
    """Run ``write(tmp_path)`` on a temporary file next to ``path``, then rename it over ``path``.

    The temporary name is ``.<name>.*.tmp`` so that resumable stages can sweep torn leftovers.
    The published file has the mode a plain ``open`` gives (0666 & ~umask, e.g. 0644), even when
    ``write`` replaced the temporary by one of its own (safetensors does, with 0600). ``fsync``
    (default) flushes the data to disk before the rename and the rename after it, so a crash
    never leaves an empty or lost file; ``write``'s return value is ignored.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = _create_temporary(path)
    try:
        try:
            mode = stat.S_IMODE(os.fstat(fd).st_mode)  # 0666 & ~umask, read back: no racy umask query
        finally:
            os.close(fd)
        write(tmp)
        if stat.S_IMODE(os.stat(tmp).st_mode) != mode:
            os.chmod(tmp, mode)
        if fsync:
            with open(tmp, "rb") as handle:
                os.fsync(handle.fileno())
        os.replace(tmp, path)
        if fsync:
            _fsync_folder(path.parent)
    except BaseException as error:
        tmp.unlink(missing_ok=True)
        if isinstance(error, OSError) and error.filename in (None, str(tmp)):
            error.filename = str(path)  # a full disk while writing: name the file the user asked for
        raise


def atomic_write_text(path: str | os.PathLike[str], text: str, *, fsync: bool = True) -> None:
    """Write ``text`` (UTF-8) to ``path`` through :func:`atomic_write`."""
    atomic_write(path, lambda tmp: tmp.write_text(text, encoding="utf-8"), fsync=fsync)


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes, *, fsync: bool = True) -> None:
    """Write ``data`` to ``path`` through :func:`atomic_write`."""
    atomic_write(path, lambda tmp: tmp.write_bytes(data), fsync=fsync)


def atomic_write_json(path: str | os.PathLike[str], data: Any, *, indent: int | None = 2, sort_keys: bool = False,
                      default: Callable[[Any], Any] | None = None, fsync: bool = True) -> None:
    """Write ``json.dumps(data, indent=indent, sort_keys=sort_keys, default=default)`` (NaN and
    infinities as JavaScript's literals, Python's default) to ``path`` through :func:`atomic_write`."""
    atomic_write_text(path, json.dumps(data, indent=indent, sort_keys=sort_keys, default=default), fsync=fsync)


def make_temporary_dir(parent: Path, prefix: str) -> Path:
    """Create a new folder ``<prefix><random>`` in ``parent`` with the umask's mode (0777 & ~umask).

    For a folder built aside and then renamed into place (``tempfile.mkdtemp`` makes 0700).
    """
    while True:
        candidate = Path(parent) / f"{prefix}{secrets.token_hex(4)}"
        try:
            candidate.mkdir()
            return candidate
        except FileExistsError:
            continue


# Temporary names a killed write can leave behind: this module's ``.<name>.<random>.tmp``, and
# ``.tmp<6 random>`` from safetensors, which writes through its own temporary file and renames it.
TORN_PATTERNS = (".*.tmp", ".tmp??????")


def remove_torn_temporaries(directory: Path) -> list[Path]:
    """Delete the torn temporary files (``TORN_PATTERNS``) below ``directory`` recursively; return them.

    A temporary still there is a write that a kill interrupted; callers sweep a directory that
    only they write (a job's work directory, a training run being resumed).
    """
    found = {p for pattern in TORN_PATTERNS for p in Path(directory).rglob(pattern)}
    removed = sorted(p for p in found if p.is_file() and not p.is_symlink())
    for path in removed:
        path.unlink()
    return removed
