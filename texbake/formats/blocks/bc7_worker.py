"""A BC7 worker process: RGBA8 texels on stdin, BC7 blocks on stdout.

Input: ``width``, ``height`` (uint32), ``weighted`` (bool), the quality name (8 bytes,
space padded), then ``width * height * 4`` bytes of whole-block RGBA8.  See
:func:`texbake.formats.blocks.bc._bc7_parallel`.
"""

import struct
import sys

import numpy as np


def main() -> int:
    """Encode one strip; exit 0, or 2 on a malformed request."""
    from .bc import _bc7

    data = sys.stdin.buffer.read()
    width, height, weighted = struct.unpack_from("<II?", data)
    quality = data[9:17].decode().strip()
    texels = data[17:]
    if len(texels) != width * height * 4 or width % 4 or height % 4:
        print(f"bc7 worker: expected {width}x{height} RGBA8 in whole blocks, got {len(texels)} bytes", file=sys.stderr)
        return 2
    rgba = np.frombuffer(texels, np.uint8).reshape(height, width, 4)
    sys.stdout.buffer.write(_bc7(rgba, quality, weighted))
    return 0


if __name__ == "__main__":
    sys.exit(main())
