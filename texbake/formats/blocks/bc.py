"""BC1, BC4, BC5 and BC7 through etcpak; LDR decoding through texture2ddecoder."""

from __future__ import annotations

import numpy as np

from ... import _module_command
from ...errors import BakeError, ConfigError
from ..pixels import decode, get_format
from . import pad_to_blocks, worker_count

#: bc7enc settings per quality: (max partitions, uber level).
BC7_SETTINGS = {"fast": (16, 0), "normal": (64, 0), "best": (64, 2)}
#: bc7enc's RGBA error weights when a texture has alpha.
ALPHA_WEIGHTS = (1, 1, 1, 16)
#: Below this many texels BC7 encodes in this process (starting a worker costs about 0.2 s).
PARALLEL_TEXELS = 1 << 20


def _etcpak():
    try:
        import etcpak
    except ImportError:  # pragma: no cover - a declared dependency
        raise ConfigError("BC1/BC4/BC5/BC7 need the 'etcpak' package: pip install etcpak") from None
    return etcpak


def _rgba8(stored: np.ndarray) -> np.ndarray:
    """The twin's uint8 components as RGBA8, the only layout etcpak reads."""
    height, width, channels = stored.shape
    if channels == 4:
        return stored
    rgba = np.zeros((height, width, 4), np.uint8)
    rgba[..., :channels] = stored
    rgba[..., 3] = 255
    return rgba


def _mode5_solid_table() -> np.ndarray:
    """For each 8-bit value v, 7-bit endpoints (e0, e1) whose 2-bit index 1 decodes to v.

    BC7 mode 5 expands 7-bit endpoints as ``(e << 1) | (e >> 6)`` and index 1 weighs
    them ``(43 * E0 + 21 * E1 + 32) >> 6`` (weights 0, 21, 43, 64); every v has a pair.
    """
    expanded = np.arange(128)
    expanded = (expanded << 1) | (expanded >> 6)
    decoded = (43 * expanded[:, None] + 21 * expanded[None, :] + 32) >> 6
    table = np.zeros((256, 2), np.int64)
    for value in range(256):
        pairs = np.argwhere(decoded == value)
        table[value] = pairs[np.argmin(np.abs(pairs[:, 0] - pairs[:, 1]))]
    return table


_MODE5_SOLID = None


def _bc7_solid_block(rgba) -> bytes:
    """An exact BC7 mode 5 block of one RGBA8 colour (bc7enc rounds solids by a code)."""
    global _MODE5_SOLID
    if _MODE5_SOLID is None:
        _MODE5_SOLID = _mode5_solid_table()
    bits, position = 1 << 5, 8  # mode 5, rotation 0
    for channel in range(3):
        e0, e1 = _MODE5_SOLID[int(rgba[channel])]
        bits |= (int(e0) << position) | (int(e1) << (position + 7))
        position += 14
    alpha = int(rgba[3])
    bits |= (alpha << 50) | (alpha << 58)
    colour_indices = 1  # anchor (1 bit) then 15 two-bit indices, all index 1
    for texel in range(15):
        colour_indices |= 1 << (1 + 2 * texel)
    bits |= colour_indices << 66  # alpha indices (bits 97-127) stay 0
    return bits.to_bytes(16, "little")


def _exact_solids(payload: bytes, rgba: np.ndarray) -> bytes:
    """Replace bc7enc's block by an exact one wherever a block is one colour."""
    height, width = rgba.shape[:2]
    blocks = rgba.reshape(height // 4, 4, width // 4, 4, 4).transpose(0, 2, 1, 3, 4).reshape(-1, 16, 4)
    solid = np.flatnonzero((blocks == blocks[:, :1]).all(axis=(1, 2)))
    if solid.size == 0:
        return payload
    out = bytearray(payload)
    for index in solid:
        out[16 * index:16 * index + 16] = _bc7_solid_block(blocks[index, 0])
    return bytes(out)


def _bc7(rgba: np.ndarray, quality: str, weighted: bool) -> bytes:
    """bc7enc on whole-block RGBA8 (also the entry point of the BC7 worker processes)."""
    etcpak = _etcpak()
    params = etcpak.BC7CompressBlockParams()
    params.m_max_partitions, params.m_uber_level = BC7_SETTINGS[quality]
    if weighted:
        params.m_weights = list(ALPHA_WEIGHTS)
    height, width = rgba.shape[:2]
    return etcpak.compress_bc7(np.ascontiguousarray(rgba).tobytes(), width, height, params)


def _bc7_parallel(rgba: np.ndarray, quality: str, weighted: bool, threads: int) -> bytes:
    """BC7 over horizontal strips of whole block rows, one worker process per strip.

    etcpak holds Python's lock while it encodes, so threads would not run in
    parallel.  The workers are plain ``python -m`` processes fed through pipes (a
    multiprocessing pool would re-import the caller's main module).  Every block is
    encoded on its own, so the strips' bytes joined are the whole image's: the
    output does not depend on the number of workers.
    """
    import multiprocessing
    import struct
    import subprocess

    block_rows = rgba.shape[0] // 4
    workers = min(worker_count(threads), block_rows)
    if workers < 2 or rgba.shape[0] * rgba.shape[1] < PARALLEL_TEXELS or multiprocessing.current_process().daemon:
        return _bc7(rgba, quality, weighted)
    bounds = np.linspace(0, block_rows, workers + 1).astype(int) * 4
    processes = []
    for top, bottom in zip(bounds[:-1], bounds[1:]):
        strip = np.ascontiguousarray(rgba[top:bottom])
        process = subprocess.Popen(_module_command("texbake.formats.blocks.bc7_worker"),
                                   stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        header = struct.pack("<II?", strip.shape[1], strip.shape[0], weighted) + quality.encode().ljust(8)
        processes.append((process, header + strip.tobytes(), strip.shape[0] * strip.shape[1]))
    from concurrent.futures import ThreadPoolExecutor

    # every worker gets its input at once: communicate() one after another would run them in turn
    with ThreadPoolExecutor(len(processes)) as feeders:
        replies = list(feeders.map(lambda job: job[0].communicate(job[1]), processes))
    for (process, _, texels), (out, err) in zip(processes, replies):
        if process.returncode or len(out) != texels:  # BC7: one byte a texel
            raise BakeError(f"BC7 worker failed (exit {process.returncode}): {err.decode(errors='replace').strip()}")
    return b"".join(out for out, _ in replies)


def encode_bc(stored: np.ndarray, fmt, quality: str, threads: int = 0) -> bytes:
    """Encode ``(H, W, C)`` uint8 twin components; see :func:`texbake.formats.blocks.encode_blocks`."""
    etcpak = _etcpak()
    rgba = np.ascontiguousarray(pad_to_blocks(_rgba8(stored), fmt.block))
    height, width = rgba.shape[:2]
    data = rgba.tobytes()
    if fmt.name.startswith("bc7"):
        # equal weights let bc7enc trade alpha for colour: cut-out edges came back off by
        # up to 173 codes; weighted 16x they stay within 4 codes of 0 and 255
        weighted = bool((rgba[..., 3] < 255).any())
        return _exact_solids(_bc7_parallel(rgba, quality, weighted, threads), rgba)
    if fmt.name.startswith("bc1"):
        return etcpak.compress_bc1(data, width, height)
    if fmt.name == "bc4":
        return etcpak.compress_bc4(data, width, height)
    return etcpak.compress_bc5(data, width, height)


def decode_ldr(payload: bytes, fmt, width: int, height: int) -> np.ndarray:
    """Decode whole-block LDR data to the twin's linear values, ``(H, W, C)`` float32."""
    try:
        import texture2ddecoder
    except ImportError:  # pragma: no cover - a declared dependency
        raise ConfigError(f"reading {fmt.name} needs the 'texture2ddecoder' package: pip install texture2ddecoder") from None
    if fmt.family == "astc":
        bgra = texture2ddecoder.decode_astc(payload, width, height, *fmt.block)
    else:
        decoder = {"bc1": texture2ddecoder.decode_bc1, "bc4": texture2ddecoder.decode_bc4,
                   "bc5": texture2ddecoder.decode_bc5, "bc7": texture2ddecoder.decode_bc7}[fmt.name.split("-")[0]]
        bgra = decoder(payload, width, height)
    texels = np.frombuffer(bgra, np.uint8).reshape(height, width, 4)[..., [2, 1, 0, 3]]
    twin = get_format(fmt.twin)
    stored = texels[..., :twin.channels].copy()
    if fmt.name.startswith("bc1"):
        stored[..., 3:] = 255  # BC1_RGB: no alpha, whatever the block's mode
    return decode(stored, twin)
