"""Atomic writes of pieced payloads: the bytes, their digest and their size check."""

import hashlib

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
