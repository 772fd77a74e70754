"""Test helpers shared across folders (conftest modules shadow each other)."""

import subprocess
import sys

import numpy as np


def direction_panorama(height, width, preset="openexr"):
    """Panorama whose RGB is the unit direction of each texel centre under ``preset``."""
    from texbake import conventions

    u = (np.arange(width) + 0.5) / width
    v = (np.arange(height) + 0.5) / height
    uu, vv = np.meshgrid(u, v)
    x, y, z = conventions.LATLONG_UV_TO_DIR[preset](uu, vv)
    return np.stack([x, y, z], axis=-1).astype(np.float32)


def detailed_panoramas(width=1024, seed=0):
    """HDR panoramas as hard as real photos: texture down to the pixel, hard edges with bright
    windows, a tiny very bright sun, and stars on black (float32, ``(width/2, width, 3)``)."""
    rng = np.random.default_rng(seed)
    height = width // 2
    uu, vv = np.meshgrid((np.arange(width) + 0.5) / width, (np.arange(height) + 0.5) / height)
    sky = np.stack([0.4 + 0.6 * (1 - vv), 0.6 + 0.5 * (1 - vv), 1.2 + 0.3 * (1 - vv)], -1)
    foliage = rng.random((height, width))
    for scale in (2, 4, 8):
        coarse = rng.random((height // scale + 1, width // scale + 1))
        foliage += np.kron(coarse, np.ones((scale, scale)))[:height, :width]
    foliage = (foliage / 4.0) ** 3 * 4
    texture = np.where(vv[..., None] > 0.45, foliage[..., None] * np.array([0.3, 0.5, 0.2]),
                       sky * (0.5 + foliage[..., None] * 0.5))
    buildings = vv > 0.35 + 0.15 * (np.floor(uu * 23) % 3) / 3
    windows = (np.floor(uu * 400) % 4 == 0) | (np.floor(vv * 200) % 3 == 0)
    edges = np.where(buildings[..., None], np.where(windows[..., None], 8.0, 0.05), sky)
    sun = np.where(vv[..., None] > 0.5, np.array([0.3, 0.25, 0.2]) * (0.5 + rng.random((height, width, 1))), sky)
    row, col = int(0.3 * height), int(0.62 * width)
    sun[row - 1:row + 2, col - 1:col + 2] = 5e4
    stars = np.zeros((height, width, 3))
    lit = rng.random((height, width)) < 0.004
    stars[lit] = rng.random((int(lit.sum()), 1)) ** 4 * 200
    return {name: np.ascontiguousarray(p, np.float32)
            for name, p in (("texture", texture), ("edges", edges), ("sun", sun), ("stars", stars))}


def real_panoramas():
    """The two CC0 HDR photo composites in data/real (512 x 256, float32 RGB)."""
    from pathlib import Path

    import OpenEXR

    folder = Path(__file__).resolve().parents[1] / "data" / "real"
    out = {}
    for path in sorted(folder.glob("*.exr")):
        with OpenEXR.File(str(path)) as handle:
            out[path.stem] = np.ascontiguousarray(handle.channels()["RGB"].pixels, np.float32)
    return out


def texbake_with_peak_memory(*args, timeout=120):
    """Run texbake in a fresh parent, so the peak RSS measured is texbake's alone (KiB)."""
    wrapper = ("import resource, subprocess, sys; r = subprocess.run(sys.argv[1:]); "
               "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss); sys.exit(r.returncode)")
    result = subprocess.run([sys.executable, "-c", wrapper, sys.executable, "-m", "texbake.cli", *map(str, args)],
                            capture_output=True, text=True, timeout=timeout)
    return result, int(result.stdout)



def peak_above_baseline(baseline_args, args, timeout=600):
    """Peak RSS (KiB) of ``texbake *args`` above ``texbake *baseline_args``, the baseline run twice
    (its first run may compile the kernels); both must succeed."""
    for _ in range(2):
        result, baseline_kib = texbake_with_peak_memory(*baseline_args, timeout=timeout)
        assert result.returncode == 0, result.stderr
    result, peak_kib = texbake_with_peak_memory(*args, timeout=timeout)
    assert result.returncode == 0, result.stderr
    return result, peak_kib - baseline_kib


def interruptible_texbake(*args) -> list:
    """The command line of a texbake process that a test interrupts with SIGINT: it raises
    KeyboardInterrupt on SIGINT whatever it inherited (a shell ignores SIGINT in the jobs it starts
    in the background, and a Python started so keeps ignoring it)."""
    code = ("import runpy, signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
            "sys.argv = ['texbake'] + sys.argv[1:]; runpy.run_module('texbake.cli', run_name='__main__')")
    return [sys.executable, "-c", code, *map(str, args)]


def listed_weights(pixels, weights):
    """Each pixel's weight in an area-filter weight list (``resample._add_entry``), its steps
    followed in plain Python: ``{pixel: weight}``."""
    from texbake.kernels import resample

    texel, part, total, divided = {}, {}, 1.0, False
    for pixel, weight in zip(np.asarray(pixels).astype(np.int64).tolist(), np.asarray(weights).tolist()):
        if pixel >= 0:
            part[pixel] = part.get(pixel, 0.0) + weight
        elif pixel == resample.LIST_BOX_TOTAL:
            total, divided = weight, False
        elif pixel == resample.LIST_FOOTPRINT_TOTAL:
            part, divided = {k: v / weight for k, v in part.items()}, True
        elif pixel == resample.LIST_OMEGA:
            for k, v in part.items():
                texel[k] = texel.get(k, 0.0) + (weight * v if divided else weight * v / total)
            part = {}
        else:
            assert pixel == resample.LIST_END
            texel = {k: v / weight for k, v in texel.items()}
    # a lone parallelogram's list ends in its total: its mean is the part itself
    return texel or part


def from_python(kernel):
    """A jitted shim calling ``kernel``: the per-texel helpers (``_jit.BORROWS_ARRAYS``) are
    compiled without a Python entry, so tests call them through one."""
    import numba

    @numba.njit
    def shim(*args):
        return kernel(*args)

    return shim


def run_on_a_terminal(argv, env):
    """``python -m texbake.cli *argv`` with a pty for its standard streams: its exit code and
    what it printed."""
    import os
    import pty

    master, slave = pty.openpty()
    process = subprocess.Popen([sys.executable, "-m", "texbake.cli", *argv], stdin=slave, stdout=slave, stderr=slave,
                               env=env)
    process.wait()
    os.close(slave)
    output = b""
    try:
        while chunk := os.read(master, 4096):
            output += chunk
    except OSError:
        pass
    os.close(master)
    return process.returncode, output.decode()
