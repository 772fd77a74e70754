"""Atomic output: write next to the target, fsync, rename.

A failed or killed run must leave an existing output byte-identical and must not
leave anything a later run could mistake for output.  Temporary files are hidden
(leading dot), carry ``.texbake-tmp-`` and the process id, and keep the target's
extension so extension-sniffing writers (OpenImageIO) pick the right format.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path

from ..errors import ConfigError, OutputError

TMP_MARKER = ".texbake-tmp-"


def temporary_path(target: Path) -> Path:
    """Path of the temporary file used while writing ``target``.

    Parameters
    ----------
    target : pathlib.Path
        Final output path.

    Returns
    -------
    pathlib.Path
        A hidden sibling that keeps the target's extension.
    """
    return target.with_name(f".{target.stem}{TMP_MARKER}{os.getpid()}{target.suffix}")


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale_temporaries(target: Path) -> list:
    """Delete temporaries of ``target`` left by killed runs (their writer PID is gone).

    A SIGKILL cannot be cleaned up by the process that received it, so the next run
    that writes the same target does it.

    Parameters
    ----------
    target : pathlib.Path
        The output path.

    Returns
    -------
    list of pathlib.Path
        The files removed.
    """
    removed = []
    prefix = f".{target.stem}{TMP_MARKER}"
    if not target.parent.is_dir():
        return removed
    for candidate in target.parent.glob(f"{prefix}*{target.suffix}"):
        pid_text = candidate.name[len(prefix):len(candidate.name) - len(target.suffix)]
        if pid_text.isdigit() and (int(pid_text) == os.getpid() or not _pid_alive(int(pid_text))):
            with contextlib.suppress(OSError):
                candidate.unlink()
                removed.append(candidate)
    return removed


def prepare_output(target, inputs=()) -> Path:
    """Validate an output path and create its directory.

    Parameters
    ----------
    target : str or os.PathLike
        Output path.
    inputs : iterable of path-like
        Input files, which the output must not overwrite.

    Returns
    -------
    pathlib.Path
        The resolved output path.

    Raises
    ------
    ConfigError
        If the output is one of the inputs or an existing directory.
    OutputError
        If the directory cannot be created or is not writable.
    """
    path = Path(target)
    for source in inputs:
        if source is not None and Path(source).exists() and path.exists() and os.path.samefile(source, path):
            raise ConfigError(f"{path}: output path is the input file; refusing to overwrite it")
        if source is not None and Path(source).resolve() == path.resolve():
            raise ConfigError(f"{path}: output path is the input file; refusing to overwrite it")
    if path.is_dir():
        raise ConfigError(f"{path}: output path is a directory, expected a file name")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{path.parent}: cannot create output directory ({exc.strerror or exc})") from None
    if not path.parent.is_dir():
        raise OutputError(f"{path.parent}: output directory is not a directory")
    if not os.access(path.parent, os.W_OK):
        raise OutputError(f"{path.parent}: output directory is not writable")
    remove_stale_temporaries(path)
    return path


def _fsync_and_replace(tmp: Path, target: Path) -> None:
    with open(tmp, "rb+") as handle:
        os.fsync(handle.fileno())
    os.replace(tmp, target)
    with contextlib.suppress(OSError):
        dir_fd = os.open(target.parent, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)


def write_bytes_atomic(target, payload: bytes) -> None:
    """Write ``payload`` to ``target`` atomically.

    Parameters
    ----------
    target : str or os.PathLike
        Output path.
    payload : bytes
        The whole file.

    Raises
    ------
    OutputError
        If the file cannot be written; the old file, if any, is untouched.
    """
    path = prepare_output(target)
    tmp = temporary_path(path)
    try:
        with open(tmp, "wb") as handle:
            handle.write(payload)
        _fsync_and_replace(tmp, path)
    except OSError as exc:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise OutputError(f"{path}: cannot write ({exc.strerror or exc})") from None


@contextlib.contextmanager
def atomic_path(target):
    """Yield a temporary path to write to; rename it onto ``target`` on success.

    For writers that want a file name rather than bytes (OpenEXR, OpenImageIO).

    Parameters
    ----------
    target : str or os.PathLike
        Output path.

    Yields
    ------
    pathlib.Path
        Where to write.  Removed if the block raises.
    """
    path = prepare_output(target)
    tmp = temporary_path(path)
    try:
        yield tmp
        if not tmp.exists():
            raise OutputError(f"{path}: writer produced no file")
        _fsync_and_replace(tmp, path)
    except OSError as exc:
        raise OutputError(f"{path}: cannot write ({exc.strerror or exc})") from None
    finally:
        with contextlib.suppress(OSError):
            tmp.unlink()
