"""Precomputed kernel tables (cube tap records, area boxes, pole weight lists) kept on disk between runs.

Every CLI call is a new process; without this it rebuilds the tables its first bake of a
face size needs (0.15-0.3 s at 1024 faces, more than the gather they serve).  The store lives
beside numba's compiled kernels (``$NUMBA_CACHE_DIR/texbake-tables``; ``TEXBAKE_TABLE_CACHE``
names another folder, or ``off``).  It is a cache, never a source of truth: a file that is
missing, truncated, written by another version or for another key is rebuilt, a write that
fails (full or read-only disk) is dropped, and the folder is trimmed to ``MAX_BYTES``, oldest
use first.
"""

from __future__ import annotations

import hashlib
import json
import mmap
import os
import struct
import tempfile
from pathlib import Path

import numpy as np

MAGIC = b"texbake-table 2\n"
#: Each array starts at a multiple of this many bytes, so a mapped file gives aligned arrays.
ALIGN = 64
#: The folder's size cap; past it the least recently used tables go.
MAX_BYTES = 2 << 30


class TableStore:
    """Tables by key, one file each, written atomically.

    Parameters
    ----------
    folder : str or os.PathLike
        Where the files live (created on first save).
    salt : str
        Mixed into every key: the version and kernel sources the tables come from, so a
        changed kernel never reads an old table.
    max_bytes : int
        Size cap of the folder.
    """

    def __init__(self, folder, salt: str, max_bytes: int = MAX_BYTES):
        self.folder = Path(folder)
        self.salt = salt
        self.max_bytes = int(max_bytes)

    def _identity(self, key) -> tuple[str, Path]:
        text = repr((self.salt, key))
        return text, self.folder / (hashlib.sha256(text.encode()).hexdigest()[:40] + ".tbl")

    def load(self, key) -> tuple | None:
        """The arrays saved under ``key``, or None when there is no complete, matching file.

        Parameters
        ----------
        key : tuple
            Any value with a deterministic ``repr`` (ints, floats, strings, bytes).

        Returns
        -------
        tuple of numpy.ndarray or None
        """
        text, path = self._identity(key)
        try:
            with open(path, "rb") as handle:
                if handle.read(len(MAGIC)) != MAGIC:
                    return None
                (length,) = struct.unpack("<Q", handle.read(8))
                header = json.loads(handle.read(length).decode())
                if header.get("key") != text:
                    return None
                layout = _layout(len(MAGIC) + 8 + length, [(np.dtype(d), tuple(shape)) for d, shape in header["arrays"]])
                if os.fstat(handle.fileno()).st_size != layout[-1]:
                    return None
                # mapped copy-on-write: the pages come from the page cache as the kernels read
                # them, and the arrays are writable like built ones (a read-only array would be
                # another type to numba, so another compilation)
                mapped = mmap.mmap(handle.fileno(), 0, access=mmap.ACCESS_COPY)
            arrays = tuple(np.frombuffer(mapped, dtype, int(np.prod(shape, dtype=np.int64)), start).reshape(shape)
                           for (dtype, shape), start in zip(layout[0], layout[1]))
            os.utime(path)  # most recently used, for the trimming
        except (OSError, ValueError, KeyError, TypeError, struct.error):
            return None
        return arrays

    def save(self, key, arrays) -> bool:
        """Keep ``arrays`` under ``key``; False (and nothing left behind) if the disk refuses.

        Parameters
        ----------
        key : tuple
            As for :meth:`load`.
        arrays : sequence of numpy.ndarray

        Returns
        -------
        bool
        """
        text, path = self._identity(key)
        arrays = [np.ascontiguousarray(a) for a in arrays]
        header = json.dumps({"key": text, "arrays": [[a.dtype.str, list(a.shape)] for a in arrays]}).encode()
        _, starts, expected = _layout(len(MAGIC) + 8 + len(header), [(a.dtype, a.shape) for a in arrays])
        tmp = None
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
            # a unique temporary, so threads and processes saving one key never share a file
            descriptor, name = tempfile.mkstemp(dir=self.folder, prefix=f".{path.name}.", suffix=".tmp")
            tmp = Path(name)
            with os.fdopen(descriptor, "wb") as handle:
                handle.write(MAGIC + struct.pack("<Q", len(header)) + header)
                for array, start in zip(arrays, starts):
                    handle.write(b"\0" * (start - handle.tell()))
                    handle.write(memoryview(array).cast("B"))
                handle.flush()
                os.fsync(handle.fileno())
                written = os.fstat(handle.fileno()).st_size
            if written != expected:
                raise OSError(f"wrote {written} of {expected} bytes")
            os.replace(tmp, path)
        except OSError:
            try:
                if tmp is not None:
                    tmp.unlink()
            except OSError:
                pass
            return False
        self._trim()
        return True

    def _trim(self) -> None:
        try:
            files = []
            for entry in os.scandir(self.folder):
                if entry.name.endswith(".tbl"):
                    stat = entry.stat()
                    files.append((stat.st_mtime, stat.st_size, entry.path))
        except OSError:
            return
        total = sum(size for _, size, _ in files)
        for _, size, name in sorted(files):
            if total <= self.max_bytes:
                break
            try:
                os.unlink(name)
                total -= size
            except OSError:
                pass


def _layout(header_end: int, specs) -> tuple:
    """``(specs, starts, size)``: where each ``(dtype, shape)`` array starts, and the file's size."""
    starts = []
    offset = header_end
    for dtype, shape in specs:
        offset = -(-offset // ALIGN) * ALIGN
        starts.append(offset)
        offset += int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
    return specs, starts, offset


def default_store(sources) -> TableStore | None:
    """The store for this environment, or None when ``TEXBAKE_TABLE_CACHE=off``.

    Parameters
    ----------
    sources : iterable of str or os.PathLike
        Files whose contents decide the tables (the kernels that build them); any change
        to them starts over.

    Returns
    -------
    TableStore or None
    """
    from .. import __version__

    setting = os.environ.get("TEXBAKE_TABLE_CACHE", "")
    if setting.lower() in ("off", "0", "no", "false"):
        return None
    folder = setting or os.path.join(os.environ.get("NUMBA_CACHE_DIR") or os.path.expanduser("~/.cache/texbake"),
                                     "texbake-tables")
    digest = hashlib.sha256(__version__.encode())
    for source in sources:
        digest.update(Path(source).read_bytes())
    return TableStore(folder, digest.hexdigest()[:16])
