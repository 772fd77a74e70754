"""Atomic writes of pieced payloads: the bytes, their digest and their size check."""

import errno
import hashlib
import os
import threading
from pathlib import Path

import numpy as np
import pytest

from texbake.errors import OutputError
from texbake.formats import atomic
from texbake.formats.ktx2 import encode_ktx2, ktx2_parts
from texbake.texture import Texture


def test_pieces_are_written_in_order(tmp_path):
    pieces = [b"head", memoryview(np.arange(10, dtype=np.uint16)).cast("B"), bytearray(b"tail")]
    whole = b"".join(bytes(p) for p in pieces)
    target = tmp_path / "out.bin"
    assert atomic.write_bytes_atomic(target, pieces) == hashlib.sha256(whole).hexdigest()
    assert target.read_bytes() == whole
    with atomic.output_transaction() as transaction:
        atomic.write_bytes_atomic(target, [b"a", b"bc"])
        assert target.read_bytes() == whole
    assert transaction.digests == {str(target): hashlib.sha256(b"abc").hexdigest()}
    assert target.read_bytes() == b"abc"


def test_a_short_write_is_refused_and_the_old_file_kept(tmp_path, monkeypatch):
    target = tmp_path / "out.bin"
    target.write_bytes(b"old")
    real_fstat = atomic.os.fstat

    class Short:
        def __init__(self, result):
            self.st_size = result.st_size - 1

    monkeypatch.setattr(atomic.os, "fstat", lambda fd: Short(real_fstat(fd)))
    with pytest.raises(OutputError, match="wrote 4 of 5 bytes"):
        atomic.write_bytes_atomic(target, [b"ab", b"cde"])
    assert target.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["out.bin"]


@pytest.mark.parametrize("options", [{}, {"zstd_level": 3}])
def test_ktx2_parts_are_the_file(options):
    levels = [np.random.default_rng(2).random((6, n, n, 3), dtype=np.float32) for n in (4, 2, 1)]
    texture = Texture("cube", levels)
    parts, stats = ktx2_parts(texture, "rgba16f", **options)
    payload, same_stats = encode_ktx2(texture, "rgba16f", **options)
    assert b"".join(bytes(p) for p in parts) == payload
    assert (stats.clamped, stats.negative) == (same_stats.clamped, same_stats.negative)


def _record_syncs(monkeypatch):
    """Every fsync and every rename, in order, as (event, file name)."""
    events = []
    real_fsync, real_replace = atomic.os.fsync, atomic.os.replace

    def fsync(fd):
        events.append(("fsync", os.readlink(f"/proc/self/fd/{fd}").rsplit("/", 1)[-1]))
        real_fsync(fd)

    def replace(source, target):
        events.append(("rename", Path(source).name))
        real_replace(source, target)

    monkeypatch.setattr(atomic.os, "fsync", fsync)
    monkeypatch.setattr(atomic.os, "replace", replace)
    return events


def test_a_deferred_transaction_syncs_and_renames_only_at_finish(tmp_path, monkeypatch):
    events = _record_syncs(monkeypatch)
    old, new = tmp_path / "old.bin", tmp_path / "new.bin"
    old.write_bytes(b"before")
    with atomic.output_transaction(deferred=True) as transaction:
        atomic.write_bytes_atomic(old, [b"after"])
        with atomic.atomic_path(new) as tmp:
            tmp.write_bytes(b"fresh")
    # written and verified, but neither synced nor in place
    assert [e for e in events if e[1] not in (".", tmp_path.name)] == []
    assert old.read_bytes() == b"before" and not new.exists()
    temporaries = sorted(p.name for p in tmp_path.iterdir() if atomic.TMP_MARKER in p.name)
    assert len(temporaries) == 2
    assert transaction.pending_digests() == {str(old): hashlib.sha256(b"after").hexdigest(),
                                             str(new): hashlib.sha256(b"fresh").hexdigest()}
    finisher = threading.Thread(target=transaction.finish)
    finisher.start()
    finisher.join()
    assert old.read_bytes() == b"after" and new.read_bytes() == b"fresh"
    assert transaction.digests == {str(old): hashlib.sha256(b"after").hexdigest(),
                                   str(new): hashlib.sha256(b"fresh").hexdigest()}
    file_events = [e for e in events if atomic.TMP_MARKER in e[1]]
    # both temporaries reach the disk before either is renamed: the asset is replaced whole
    assert sorted(file_events[:2]) == [("fsync", name) for name in temporaries]
    assert sorted(file_events[2:]) == [("rename", name) for name in temporaries]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["new.bin", "old.bin"]


def test_an_undeferred_transaction_syncs_each_file_as_it_is_written(tmp_path, monkeypatch):
    events = _record_syncs(monkeypatch)
    target = tmp_path / "out.bin"
    with atomic.output_transaction():
        atomic.write_bytes_atomic(target, [b"abc"])
        assert [kind for kind, name in events if atomic.TMP_MARKER in name] == ["fsync"]
    assert [kind for kind, name in events if atomic.TMP_MARKER in name] == ["fsync", "rename"]
    assert target.read_bytes() == b"abc"


def test_a_failed_fsync_at_finish_keeps_every_old_file(tmp_path, monkeypatch):
    first, second = tmp_path / "a.bin", tmp_path / "b.bin"
    first.write_bytes(b"old a")
    second.write_bytes(b"old b")
    with atomic.output_transaction(deferred=True) as transaction:
        atomic.write_bytes_atomic(first, [b"new a"])
        atomic.write_bytes_atomic(second, [b"new b"])
    real = atomic._fsync_file

    def failing(path):
        if path.name.startswith(".b."):
            raise OSError(errno.EIO, "Input/output error")
        real(path)

    monkeypatch.setattr(atomic, "_fsync_file", failing)
    with pytest.raises(OutputError, match=r"b\.bin: cannot write \(Input/output error\)"):
        transaction.finish()
    assert first.read_bytes() == b"old a" and second.read_bytes() == b"old b"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.bin", "b.bin"]
    assert transaction.digests == {}


def test_an_error_in_a_deferred_block_removes_its_temporaries(tmp_path):
    target = tmp_path / "out.bin"
    target.write_bytes(b"old")
    with pytest.raises(RuntimeError):
        with atomic.output_transaction(deferred=True):
            atomic.write_bytes_atomic(target, [b"new"])
            raise RuntimeError("the bake failed after writing")
    assert target.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["out.bin"]
