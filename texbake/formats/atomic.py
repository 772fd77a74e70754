"""Atomic output: write next to the target, verify, fsync, rename.

A failed or killed run must leave an existing output byte-identical and must not
leave anything a later run could mistake for output.  Temporary files are hidden
(leading dot), carry :data:`TMP_MARKER` (with a ``~``, which no asset name may
hold), the writer's process id and a per-process counter, and keep the target's
extension so extension-sniffing writers (OpenImageIO) pick the right format.

Libraries can report success on a full disk (OpenImageIO's PNG writer does), so
every write is verified before the rename: the caller's ``verify`` reads the
temporary back, and byte payloads are checked against the file's size.  The
SHA-256 of what was written is computed from the temporary before it is renamed,
so a concurrent writer of the same path cannot make a run record foreign bytes.

Inside :func:`output_transaction`, renames wait until every output of the block is
written and verified: an asset with two files (normal map and displacement) is
replaced whole or not at all.  A deferred transaction also leaves the fsyncs to its
:meth:`~OutputTransaction.finish`, so a command baking several inputs can sync and
rename one input's files on another thread while it bakes the next.
"""

from __future__ import annotations

import contextlib
import contextvars
import hashlib
import itertools
import os
import re
from pathlib import Path

from ..errors import ConfigError, OutputError

TMP_MARKER = ".~texbake-tmp-"
#: Longest file name (bytes) the usual Linux/macOS file systems accept.
NAME_MAX = 255
_TMP_NAME = re.compile(r"^\..*" + re.escape(TMP_MARKER) + r"(\d+)-\d+(\.[^.]*)?$")
_sequence = itertools.count()
_transaction = contextvars.ContextVar("texbake_output_transaction", default=None)


def temporary_path(target: Path) -> Path:
    """Path of a fresh temporary file for writing ``target``.

    Parameters
    ----------
    target : pathlib.Path
        Final output path.

    Returns
    -------
    pathlib.Path
        A hidden sibling that keeps the target's extension; its name fits in
        :data:`NAME_MAX` bytes whenever the target's does (the stem is shortened).
    """
    tail = f"{TMP_MARKER}{os.getpid()}-{next(_sequence)}{target.suffix}"
    # the room left for the stem must not depend on the writer's pid, so every
    # writer of one target shares one prefix (the cleanup of a target matches it)
    widest = f"{TMP_MARKER}{'9' * 10}-{'9' * 12}{target.suffix}"
    room = NAME_MAX - 1 - len(widest.encode())
    stem = target.stem.encode()[:room].decode(errors="ignore")
    return target.with_name(f".{stem}{tail}")


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _temporary_prefix(target: Path) -> str:
    return temporary_path(target).name.split(TMP_MARKER)[0] + TMP_MARKER


def remove_stale_temporaries(folder, target=None) -> list:
    """Delete temporaries in ``folder`` left by killed runs (their writer PID is gone).

    A SIGKILL cannot be cleaned up by the process that received it, so the next run
    that writes into the same folder does it.  Only names with the temporary marker
    are touched, and only when the process that made them no longer exists.

    Parameters
    ----------
    folder : str or os.PathLike
        An output folder.
    target : pathlib.Path, optional
        Only the temporaries of this output (one write need not scan for all).

    Returns
    -------
    list of pathlib.Path
        The files removed.
    """
    removed = []
    folder = Path(folder)
    try:
        names = os.listdir(folder)
    except OSError:
        return removed
    prefix = _temporary_prefix(Path(target)) if target is not None else ""
    for name in names:
        if not name.startswith(prefix):
            continue
        match = _TMP_NAME.match(name)
        if not match:
            continue
        pid = int(match.group(1))
        if pid != os.getpid() and not _pid_alive(pid):
            candidate = folder / name
            with contextlib.suppress(OSError):
                candidate.unlink()
                removed.append(candidate)
    return removed


def check_output_name(path: Path) -> None:
    """Refuse file names the file system or the temporary scheme cannot hold.

    Parameters
    ----------
    path : pathlib.Path
        An output path.

    Raises
    ------
    ConfigError
        If the name is longer than :data:`NAME_MAX` bytes, holds a NUL or the
        temporary marker.
    """
    name = path.name
    if "\0" in str(path):
        raise ConfigError(f"{str(path)!r}: output path contains a NUL character")
    if len(name.encode()) > NAME_MAX:
        raise ConfigError(f"{name[:40]}...: output file name is {len(name.encode())} bytes, "
                          f"longer than the {NAME_MAX} a file system allows")
    if "~texbake-tmp-" in name:
        raise ConfigError(f"{path}: output file names must not contain '~texbake-tmp-' (texbake's temporaries)")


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
        The output path.

    Raises
    ------
    ConfigError
        If the output is one of the inputs, an existing directory, or a name the
        file system cannot hold.
    OutputError
        If the directory cannot be created or is not writable.
    """
    path = Path(target)
    check_output_name(path)
    for source in inputs:
        if source is not None and Path(source).exists() and path.exists() and os.path.samefile(source, path):
            raise ConfigError(f"{path}: output path is the input file; refusing to overwrite it")
        if source is not None and Path(source).resolve() == path.resolve():
            raise ConfigError(f"{path}: output path is the input file; refusing to overwrite it")
    if path.is_dir():
        raise ConfigError(f"{path}: output path is a directory, expected a file name")
    ensure_directory(path.parent)
    remove_stale_temporaries(path.parent, path)
    return path


def ensure_directory(folder) -> Path:
    """Create ``folder`` (and parents) or raise one clear line.

    Parameters
    ----------
    folder : str or os.PathLike
        A directory that outputs go into.

    Returns
    -------
    pathlib.Path

    Raises
    ------
    OutputError
        If it, or one of its parents, is an existing file, or it is not writable.
    """
    folder = Path(folder)
    for parent in [folder, *folder.parents]:
        if parent.exists():
            if not parent.is_dir():
                raise OutputError(f"{parent}: is a file, expected an output directory")
            break
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{folder}: cannot create output directory ({exc.strerror or exc})") from None
    if not os.access(folder, os.W_OK):
        raise OutputError(f"{folder}: output directory is not writable")
    return folder


def _fsync_directory(folder: Path) -> None:
    with contextlib.suppress(OSError):
        dir_fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)


def _fsync_file(path: Path) -> None:
    # fsync flushes the file's data whichever descriptor asks, so a read-only one will do
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _file_sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


class OutputTransaction:
    """Outputs written and verified inside one :func:`output_transaction` block.

    Attributes
    ----------
    digests : dict of str to str
        SHA-256 (hex) of every output committed, by target path.
    deferred : bool
        Whether the temporaries are fsynced by :meth:`finish` instead of as they are written.
    """

    def __init__(self, deferred: bool = False):
        self.deferred = deferred
        self.staged = []
        self.digests = {}

    def _stage(self, tmp: Path, target: Path, digest: str) -> None:
        self.staged.append((tmp, target, digest))

    def _commit(self) -> None:
        if self.deferred:
            for tmp, target, _ in self.staged:
                try:
                    _fsync_file(tmp)
                except OSError as exc:
                    raise OutputError(f"{target}: cannot write ({exc.strerror or exc})") from None
        for tmp, target, digest in self.staged:
            os.replace(tmp, target)
            self.digests[str(target)] = digest
        for folder in {target.parent for _, target, _ in self.staged}:
            _fsync_directory(folder)
        self.staged = []

    def pending_digests(self) -> dict:
        """SHA-256 (hex) of every output staged and not yet renamed, by target path."""
        return {str(target): digest for _, target, digest in self.staged}

    def finish(self) -> None:
        """fsync the temporaries a deferred transaction wrote, then rename them all into place.

        Safe to call from another thread once the ``output_transaction`` block has ended.  On
        failure every temporary is removed and every existing output keeps its bytes.

        Raises
        ------
        OutputError
            If an fsync or a rename fails.
        """
        try:
            self._commit()
        except OSError as exc:
            raise OutputError(f"cannot rename output into place ({exc.strerror or exc})") from None
        finally:
            self._abort()

    def _abort(self) -> None:
        for tmp, _, _ in self.staged:
            with contextlib.suppress(OSError):
                tmp.unlink()
        self.staged = []


@contextlib.contextmanager
def output_transaction(deferred: bool = False):
    """Group atomic writes: all outputs of the block are renamed into place together.

    Every write inside the block goes to a verified, fsynced temporary; the renames
    happen only when the block ends without an exception, otherwise every temporary
    is removed and every existing output keeps its bytes.

    Parameters
    ----------
    deferred : bool
        Leave the fsyncs and the renames to the transaction's ``finish()``, which the
        caller must call (or the temporaries stay behind until a later run removes them).
        An exception in the block still removes every temporary.

    Yields
    ------
    OutputTransaction
        Its ``digests`` are filled when the block ends (when ``finish`` returns, if
        deferred).

    Raises
    ------
    OutputError
        If a rename (or, not deferred, an fsync) fails.
    """
    transaction = OutputTransaction(deferred)
    token = _transaction.set(transaction)
    try:
        yield transaction
    except BaseException:
        transaction._abort()
        raise
    finally:
        _transaction.reset(token)
    if not deferred:
        transaction.finish()


def _finish(tmp: Path, target: Path, digest: str) -> str:
    transaction = _transaction.get()
    if transaction is not None:
        transaction._stage(tmp, target, digest)
        return digest
    os.replace(tmp, target)
    _fsync_directory(target.parent)
    return digest


def write_bytes_atomic(target, payload) -> str:
    """Write ``payload`` to ``target`` atomically.

    Parameters
    ----------
    target : str or os.PathLike
        Output path.
    payload : bytes or list of bytes-like
        The whole file, or its consecutive pieces (written in order, never joined into one
        more copy of the file).

    Returns
    -------
    str
        SHA-256 (hex) of the bytes written.

    Raises
    ------
    OutputError
        If the file cannot be written; the old file, if any, is untouched.
    """
    path = prepare_output(target)
    tmp = temporary_path(path)
    pieces = [payload] if isinstance(payload, (bytes, bytearray, memoryview)) else list(payload)
    expected = sum(memoryview(piece).nbytes for piece in pieces)
    try:
        hasher = hashlib.sha256()
        with open(tmp, "wb") as handle:
            for piece in pieces:
                handle.write(piece)
                hasher.update(piece)
            handle.flush()
            transaction = _transaction.get()
            if transaction is None or not transaction.deferred:
                os.fsync(handle.fileno())
            written = os.fstat(handle.fileno()).st_size
        if written != expected:
            raise OutputError(f"{path}: cannot write (wrote {written} of {expected} bytes)")
        return _finish(tmp, path, hasher.hexdigest())
    except OSError as exc:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise OutputError(f"{path}: cannot write ({exc.strerror or exc})") from None
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


@contextlib.contextmanager
def atomic_path(target, verify=None):
    """Yield a temporary path to write to; verify it and rename it onto ``target``.

    For writers that want a file name rather than bytes (OpenEXR, OpenImageIO).

    Parameters
    ----------
    target : str or os.PathLike
        Output path.
    verify : callable, optional
        ``verify(tmp)`` reads the written temporary back and raises
        :class:`~texbake.errors.OutputError` if it is not what was meant to be
        written (libraries can report success on a full disk).

    Yields
    ------
    pathlib.Path
        Where to write.  Removed if the block or the verification raises.
    """
    path = prepare_output(target)
    tmp = temporary_path(path)
    staged = False
    try:
        yield tmp
        if not tmp.is_file():
            raise OutputError(f"{path}: writer produced no file")
        transaction = _transaction.get()
        if transaction is None or not transaction.deferred:
            _fsync_file(tmp)
        if verify is not None:
            verify(tmp)
        _finish(tmp, path, _file_sha256(tmp))
        staged = _transaction.get() is not None
    except OSError as exc:
        raise OutputError(f"{path}: cannot write ({exc.strerror or exc})") from None
    finally:
        if not staged:
            with contextlib.suppress(OSError):
                tmp.unlink()
