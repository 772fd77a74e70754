"""The on-disk table store: round trips, every damaged or foreign file rebuilt, a full disk
dropped quietly, the size cap, and two real processes (the second loads, same bytes)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from texbake.formats.tables import MAGIC, TableStore, default_store
from texbake.kernels import resample

IS_ROOT = hasattr(os, "geteuid") and os.geteuid() == 0
KEY = ("taps", 64, 0, 512, 1024, (b"\x00\x01", 0.03125), 0.25, 1)


def arrays():
    rng = np.random.default_rng(3)
    return (rng.integers(0, 2**63, (6, 4, 4), dtype=np.uint64), rng.random((5, 3)).astype(np.float32),
            np.arange(0, dtype=np.int64))


def test_round_trip(tmp_path):
    store = TableStore(tmp_path, "salt")
    assert store.load(KEY) is None
    assert store.save(KEY, arrays())
    back = store.load(KEY)
    assert len(back) == 3
    for a, b in zip(arrays(), back):
        assert a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b)
    # no temporaries left beside it
    assert [p.name for p in tmp_path.iterdir()] == [next(tmp_path.glob("*.tbl")).name]


def test_loaded_arrays_are_mapped_aligned_and_the_kernels_type(tmp_path):
    """Loaded tables are views of the mapped file (no copy), aligned and writable, so numba
    types them as the built ones (a read-only array would compile the kernels again)."""
    from texbake.kernels._jit import numba

    store = TableStore(tmp_path, "salt")
    built = (np.arange(7, dtype=np.uint8), np.ones((3, 5), np.float64), np.zeros(0, np.int64),
             np.full((2, 3), 7, np.uint32))
    store.save(KEY, built)
    back = store.load(KEY)
    for a, b in zip(built, back):
        assert np.array_equal(a, b) and b.flags.writeable and b.flags.aligned and b.flags.c_contiguous
        assert numba.typeof(a) == numba.typeof(b)
        assert b.size == 0 or b.ctypes.data % 64 == 0
    back[1][0, 0] = 5.0  # copy-on-write: the file keeps its bytes
    assert store.load(KEY)[1][0, 0] == 1.0


def test_other_salt_or_key_misses(tmp_path):
    TableStore(tmp_path, "salt").save(KEY, arrays())
    assert TableStore(tmp_path, "another version").load(KEY) is None
    assert TableStore(tmp_path, "salt").load(KEY[:-1] + (0,)) is None


@pytest.mark.parametrize("damage", ["truncated", "extended", "magic", "header", "empty"])
def test_damaged_files_are_rebuilt_not_read(tmp_path, damage):
    store = TableStore(tmp_path, "salt")
    store.save(KEY, arrays())
    path = next(tmp_path.glob("*.tbl"))
    data = path.read_bytes()
    damaged = {"truncated": data[:-5], "extended": data + b"\x00", "magic": b"X" + data[1:],
               "header": data[:len(MAGIC) + 8] + b"]" + data[len(MAGIC) + 9:], "empty": b""}[damage]
    path.write_bytes(damaged)
    assert store.load(KEY) is None


def test_a_file_for_another_key_under_the_same_name_misses(tmp_path):
    """A hash collision (or a renamed file) never hands back another key's tables."""
    store = TableStore(tmp_path, "salt")
    store.save(KEY, arrays())
    other = ("box",) + KEY[1:]
    os.replace(next(tmp_path.glob("*.tbl")), store._identity(other)[1])
    assert store.load(other) is None


def test_size_cap_drops_the_least_recently_used(tmp_path):
    store = TableStore(tmp_path, "salt", max_bytes=3 * 1200)
    for k in range(3):
        assert store.save(("k", k), (np.zeros(1024, np.uint8),))
        os.utime(store._identity(("k", k))[1], (1000 + k, 1000 + k))
    assert store.load(("k", 0)) is not None  # now the most recently used
    store.save(("k", 3), (np.zeros(1024, np.uint8),))
    assert store.load(("k", 1)) is None
    assert all(store.load(("k", k)) is not None for k in (0, 2, 3))


def test_unwritable_folder_is_dropped_quietly(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    store = TableStore(blocker / "tables", "salt")
    assert store.save(KEY, arrays()) is False
    assert store.load(KEY) is None


@pytest.mark.skipif(not IS_ROOT, reason="mounting a tmpfs needs root")
def test_full_disk_leaves_nothing_behind(tmp_path):
    folder = tmp_path / "disk"
    folder.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(folder)], capture_output=True)
    if done.returncode:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.decode().strip()}")
    try:
        store = TableStore(folder, "salt")
        assert store.save(KEY, (np.zeros(1 << 20, np.uint8),)) is False  # ENOSPC
        assert list(folder.iterdir()) == []
        assert store.load(KEY) is None
        assert store.save(KEY, arrays()) and store.load(KEY) is not None
    finally:
        subprocess.run(["umount", "-l", str(folder)], check=False)


def test_default_store_settings(tmp_path, monkeypatch):
    source = tmp_path / "kernel.py"
    source.write_text("x = 1\n")
    monkeypatch.setenv("TEXBAKE_TABLE_CACHE", "off")
    assert default_store([source]) is None
    monkeypatch.setenv("TEXBAKE_TABLE_CACHE", str(tmp_path / "tables"))
    first = default_store([source])
    assert first.folder == tmp_path / "tables"
    source.write_text("x = 2\n")  # a changed kernel starts over
    assert default_store([source]).salt != first.salt
    monkeypatch.delenv("TEXBAKE_TABLE_CACHE")
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "numba"))
    assert default_store([source]).folder == tmp_path / "numba" / "texbake-tables"


def test_kernel_tables_come_back_identical(tmp_path, monkeypatch):
    """Tap and box tables saved by one bake and loaded by the next are the built ones (the
    area plans are built again from the loaded boxes: the same bytes).

    The pole tables' builder counts as ready from the first bake: a first run leaves it
    uncompiled and builds those tables on the second ask, so on a cold numba cache the second
    bake would build them (this test alone, before any other had compiled the builder)."""
    from texbake import conventions
    from texbake.kernels import sphere

    pano = np.random.default_rng(5).random((64, 128, 3)).astype(np.float32)
    args = (pano, 16, sphere.PRESET_IDS["openexr"], np.eye(3), conventions.FACE_MAJOR, conventions.FACE_U,
            conventions.FACE_V, 2.0 / 16, 1.0 / 16 - 1.0, 1.0 / 16)
    monkeypatch.setattr(resample, "_pole_builder_ready", lambda key: True)
    try:
        resample.set_table_store(TableStore(tmp_path, "salt"))
        for filter_name in ("bilinear", "area"):
            resample._TABLES.clear()
            built = resample.TABLE_COUNTS["built"]
            first = resample.resample_faces(*args, filter_name)
            assert resample.TABLE_COUNTS["built"] > built
            resample._TABLES.clear()
            loaded, built = resample.TABLE_COUNTS["loaded"], resample.TABLE_COUNTS["built"]
            second = resample.resample_faces(*args, filter_name)
            assert resample.TABLE_COUNTS["built"] == built and resample.TABLE_COUNTS["loaded"] > loaded
            assert np.array_equal(first, second)
    finally:
        resample.set_table_store(None)
        resample._TABLES.clear()


def _stored_kinds(folder) -> list:
    """The first element of each stored table's key ("box", "plan", ...), from the files' headers."""
    import json
    import struct

    from texbake.formats import tables

    kinds = []
    for path in sorted(folder.glob("*.tbl")):
        with open(path, "rb") as handle:
            handle.read(len(tables.MAGIC))
            (length,) = struct.unpack("<Q", handle.read(8))
            key = json.loads(handle.read(length).decode())["key"]
        kinds.append(key.split("(", 2)[2].split(",")[0].strip("'"))
    return kinds


def test_the_area_plans_stay_out_of_the_store(tmp_path):
    """Writing a plan cost a first run more than building it from the boxes (0.88 s against
    0.14 s at 2048 faces) and loading it saved later runs nothing measurable: the boxes are
    saved, the plans never, however often the size is baked."""
    from texbake import conventions
    from texbake.kernels import sphere

    pano = np.random.default_rng(7).random((64, 128, 3)).astype(np.float32)
    args = (pano, 16, sphere.PRESET_IDS["openexr"], np.eye(3), conventions.FACE_MAJOR, conventions.FACE_U,
            conventions.FACE_V, 2.0 / 16, 1.0 / 16 - 1.0, 1.0 / 16, "area")
    try:
        resample.set_table_store(TableStore(tmp_path, "salt"))
        for _ in range(2):
            resample._TABLES.clear()
            resample.resample_faces(*args)
        kinds = _stored_kinds(tmp_path)
        assert "box" in kinds and "plan" not in kinds, kinds
    finally:
        resample.set_table_store(None)
        resample._TABLES.clear()


def test_second_process_loads_the_tables(tmp_path):
    """Two real ``texbake cube`` runs: the first builds and saves, the second loads; same bytes."""
    import OpenEXR

    pano = np.random.default_rng(9).random((128, 256, 3)).astype(np.float32)
    source = tmp_path / "pano.exr"
    OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
                 {"RGB": pano.astype(np.float16)}).write(str(source))
    env = dict(os.environ, TEXBAKE_TABLE_CACHE=str(tmp_path / "tables"))
    reports, payloads = [], []
    for run in range(2):
        out = tmp_path / f"cube{run}.ktx2"
        result = subprocess.run([sys.executable, "-m", "texbake.cli", "cube", str(source), "-o", str(out), "--size",
                                 "32", "--no-mips", "--json"], capture_output=True, text=True, env=env, timeout=300)
        assert result.returncode == 0, result.stderr
        reports.append(json.loads(result.stdout)["tables"])
        payloads.append(out.read_bytes())
    assert reports[0]["built"] >= 2 and reports[0]["loaded"] == 0
    assert reports[1] == {"built": 0, "loaded": reports[0]["built"]}
    assert payloads[0] == payloads[1]
    assert len(list(Path(tmp_path / "tables").glob("*.tbl"))) == reports[0]["built"]


def test_concurrent_saves_of_one_key(tmp_path):
    """Eight threads saving the same tables at once: one whole file, nothing else left."""
    from concurrent.futures import ThreadPoolExecutor

    store = TableStore(tmp_path, "salt")
    big = (np.arange(1 << 20, dtype=np.uint64),)
    with ThreadPoolExecutor(8) as pool:
        assert all(pool.map(lambda _: store.save(KEY, big), range(8)))
    assert np.array_equal(store.load(KEY)[0], big[0])
    assert len(list(tmp_path.iterdir())) == 1
