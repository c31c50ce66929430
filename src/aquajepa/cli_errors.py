"""One-line command-line errors shared by every stage's commands (imports no stage).

Exit codes of every ``aquajepa`` command (docs/interfaces.md):

- 0 done;
- 1 the work failed: a job or episode failed, an internal error, or the disk filled up (free space
  and rerun the same command: finished work is kept);
- 2 invalid input: a bad option value (a non-finite or non-positive duration, say), an input that
  does not exist, an output path that is a regular file or a folder this user cannot write;
- 3 busy: another process holds the run directory or store (and ``train``'s non-finite loss).

An invalid input or an unwritable path is reported as one line naming the option and the path,
never a traceback: :func:`check_output_dir` / :func:`check_output_file` before any work starts,
and :func:`one_line_os_errors` (installed on every command by ``aquajepa.cli``) for what the
file system refuses later (a full disk, a folder made read-only meanwhile).
"""

from __future__ import annotations

import errno
import functools
import inspect
import math
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any, NoReturn, TypeVar

import typer

EXIT_FAILED = 1
EXIT_INVALID = 2
EXIT_BUSY = 3

# What the file system can refuse, by the exit code it gets: the path given is unusable (the
# user's input, exit 2), or the machine ran out of room (the run failed, exit 1; a rerun resumes).
_INVALID_PATH_ERRNOS = frozenset({errno.EACCES, errno.EPERM, errno.EROFS, errno.ENOTDIR, errno.EISDIR,
                                  errno.EEXIST, errno.ENOENT, errno.ENAMETOOLONG, errno.ELOOP})
_NO_SPACE_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EFBIG})

F = TypeVar("F", bound=Callable[..., Any])


def fail(message: str, code: int = EXIT_INVALID) -> NoReturn:
    """Print ``error: <message>`` (one line, stderr) and exit with ``code``."""
    typer.secho(f"error: {message}", err=True, fg=typer.colors.RED)
    raise typer.Exit(code)


def note(message: str) -> None:
    """Print ``note: <message>`` (one line, stderr); the command goes on."""
    typer.secho(f"note: {message}", err=True, fg=typer.colors.YELLOW)


def _unwritable(folder: Path) -> str | None:
    """Why this process cannot create entries in the existing folder ``folder``, or None."""
    if os.access(folder, os.W_OK | os.X_OK):
        return None
    try:
        read_only = bool(os.statvfs(folder).f_flag & os.ST_RDONLY)
    except OSError:
        read_only = False
    return "read-only file system" if read_only else "permission denied"


def _check_creatable(folder: Path, label: str) -> None:
    """Exit 2 unless ``folder`` exists as a writable folder or its nearest existing ancestor is one."""
    existing = folder
    while not existing.exists() and not existing.is_symlink() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        fail(f"{label}: {existing} is a file, not a folder")
    reason = _unwritable(existing)
    if reason is not None:
        fail(f"{label}: cannot write in {existing} ({reason})")


def check_output_dir(path: str | os.PathLike[str], option: str = "--out") -> Path:
    """Exit 2 with one line unless ``path`` is a writable folder or can be created as one.

    Creates nothing; the command makes the folder when it writes. Returns ``Path(path)``.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        fail(f"{option} {path}: is a file, not a folder")
    _check_creatable(path, f"{option} {path}")
    return path


def check_output_file(path: str | os.PathLike[str], option: str = "--out") -> Path:
    """Exit 2 with one line unless ``path`` can be written as a file (its folder writable or creatable)."""
    path = Path(path)
    if path.is_dir():
        fail(f"{option} {path}: is a folder; give a file name")
    _check_creatable(path.parent, f"{option} {path}")
    return path


def available_cpus() -> int:
    """CPUs this process may run on (its affinity mask where the OS has one, else the CPU count)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def cap_workers(requested: int, option: str = "--workers", *, local: bool = True) -> int:
    """``requested`` worker processes, at most :func:`available_cpus` (with a one-line note when capped).

    Exits 2 for fewer than one. More local processes than CPUs only time-share them (and multiply
    memory); ``local=False`` (workers on a remote cluster) checks the lower bound only.
    """
    if requested < 1:
        fail(f"{option}: must be >= 1, got {requested}")
    cpus = available_cpus()
    if local and requested > cpus:
        note(f"{option} {requested} is more than the {cpus} CPU(s) available; using {cpus}")
        return cpus
    return requested


def _finite(param: typer.CallbackParam, value: float | None, *, minimum: float, inclusive: bool) -> float | None:
    if value is None:
        return None
    if not math.isfinite(value) or value < minimum or (value == minimum and not inclusive):
        bound = ">=" if inclusive else ">"
        fail(f"{param.opts[0]}: must be a finite number {bound} {minimum:g}, got {value}")
    return value


def positive_finite(param: typer.CallbackParam, value: float | None) -> float | None:
    """Typer callback: the option must be a finite number > 0 (click's FloatRange lets inf and NaN through)."""
    return _finite(param, value, minimum=0.0, inclusive=False)


def nonnegative_finite(param: typer.CallbackParam, value: float | None) -> float | None:
    """Typer callback: the option must be a finite number >= 0."""
    return _finite(param, value, minimum=0.0, inclusive=True)


def describe_os_error(error: OSError, out: Any = None) -> str:
    """``<path>: <reason>``; without a path in the error, the command's ``--out`` (if any) is named."""
    reason = error.strerror or str(error)
    where = error.filename if error.filename is not None else (f"--out {out}" if out is not None else None)
    if where is not None and getattr(error, "filename2", None) is not None:
        where = f"{where} -> {error.filename2}"
    message = f"{where}: {reason}" if where is not None else reason
    if error.errno in _NO_SPACE_ERRNOS:
        message += "; free space and rerun the same command (finished work is kept)"
    return message


def one_line_os_errors(command: F) -> F:
    """Wrap a command so that a refused path or a full disk ends it with one line and exit 2 / 1.

    Other errors keep their traceback: they are bugs to report, not something the user can fix.
    """
    if getattr(command, "_one_line_os_errors", False):
        return command
    signature = inspect.signature(command)

    @functools.wraps(command)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return command(*args, **kwargs)
        except OSError as error:
            if error.errno in _NO_SPACE_ERRNOS:
                code = EXIT_FAILED
            elif error.errno in _INVALID_PATH_ERRNOS:
                code = EXIT_INVALID
            else:
                raise
            out = signature.bind_partial(*args, **kwargs).arguments.get("out")
            fail(describe_os_error(error, out), code)

    wrapper._one_line_os_errors = True  # type: ignore[attr-defined]
    return wrapper  # type: ignore[return-value]


def install(app: typer.Typer) -> None:
    """Apply :func:`one_line_os_errors` to every command of ``app`` and of its sub-apps (once)."""
    for info in app.registered_commands:
        if info.callback is not None:
            info.callback = one_line_os_errors(info.callback)
    for group in app.registered_groups:
        if group.typer_instance is not None:
            install(group.typer_instance)
