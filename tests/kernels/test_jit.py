"""Kernel modules load numba without its BLAS probe, leave numba's BLAS lookup intact, and cache in texbake's folder."""

import os
import subprocess
import sys
from pathlib import Path

PROBE = """
import sys
from pathlib import Path
import numpy as np
from texbake.kernels import halves
halves.from_float16(np.ones(4, np.float16))  # loads (or compiles) a kernel: numba's registries are in
import numba.np.arraymath as arraymath
import numba.np.linalg as linalg
print(arraymath._HAVE_BLAS, "scipy.linalg" in sys.modules, linalg.ensure_blas.__name__)
"""


def test_no_scipy_linalg_import_and_the_probe_restored():
    result = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.split() == ["False", "False", "ensure_blas"]


CACHE_PROBE = """
import numba  # first, as a library user's code may: numba reads NUMBA_CACHE_DIR now
from texbake.kernels import halves
print(halves._to_float_bits._cache._cache_path)
"""


def test_numba_imported_first_still_caches_in_texbakes_folder_not_beside_the_sources(tmp_path):
    env = {key: value for key, value in os.environ.items() if key != "NUMBA_CACHE_DIR"}
    env["XDG_CACHE_HOME"] = str(tmp_path)
    result = subprocess.run([sys.executable, "-c", CACHE_PROBE], capture_output=True, text=True, timeout=120, env=env)
    assert result.returncode == 0, result.stderr
    assert Path(result.stdout.strip()).is_relative_to(tmp_path / "texbake" / "numba")


def _scale_into(values, out, scale):
    for index in range(values.shape[0]):
        out[index] = values[index] * scale


def test_call_compiled_runs_the_entry_point_and_refuses_other_argument_types():
    """A kernel called through its machine code's address does what a direct call does; the
    key of other argument types makes the caller skip the call and say so."""
    import numba
    import numpy as np

    from texbake.kernels._jit import BORROWS_ARRAYS, call_compiled, entry_point

    scale_into = numba.njit(**BORROWS_ARRAYS)(_scale_into)

    @numba.njit
    def through(entry, values, out, scale):
        return call_compiled(entry[0], entry[1], (values, out, scale))

    values = np.arange(1.0, 6.0)
    entry = entry_point(scale_into, (numba.typeof(values), numba.typeof(values), numba.float64))
    out = np.zeros(5)
    assert through(entry, values, out, 2.5)
    assert out.tolist() == [2.5, 5.0, 7.5, 10.0, 12.5]

    # float32 arrays: another specialisation of the caller, whose key is not the entry's
    values32, out32 = values.astype(np.float32), np.zeros(5, np.float32)
    assert not through(entry, values32, out32, 2.5)
    assert not out32.any()


def test_a_prefetch_is_only_a_hint():
    """Nothing is read and nothing changes, whatever the index (the gather asks for cache lines
    of rows it has not reached, up to past a panorama's end); it types only for a flat array."""
    import numba
    import numpy as np
    import pytest

    from texbake.kernels._jit import prefetch

    @numba.njit
    def sum_with_hints(values, reach):
        total = 0.0
        for k in range(values.size):
            prefetch(values, np.uint64(k + reach))
            total += values[k]
        return total

    values = np.arange(1000, dtype=np.float32)
    before = values.copy()
    assert sum_with_hints(values, 0) == sum_with_hints(values, 1 << 40) == float(before.sum())
    np.testing.assert_array_equal(values, before)

    @numba.njit
    def on_a_grid(values):
        prefetch(values, 0)

    with pytest.raises(numba.TypingError):
        on_a_grid(np.zeros((2, 2)))


LINKED_MODULE = '''
import numba
import numpy as np
from texbake.kernels._jit import BORROWS_ARRAYS, link, linked

@numba.njit(cache=True, **BORROWS_ARRAYS)
def weighted(values, scale):
    total = 0.0
    for value in values:
        total += value * scale
    return total, scale + 1.0

call_weighted = linked("texbake_test_weighted", "(float64[::1], float64)",
                       numba.types.UniTuple(numba.float64, 2))

@numba.njit(cache=True)
def caller(values):
    total = 0.0
    for step in range(3):
        part, next_scale = call_weighted((values, step))
        total += part + next_scale
    return total
'''

LINKED_RUN = """
import sys
import numpy as np
sys.path.insert(0, sys.argv[1])
import linked_module as m
m.link(m.call_weighted, m.weighted)
print(m.caller(np.arange(3.0)), sum(m.caller.stats.cache_hits.values()))
"""


def test_a_linked_helper_is_called_through_its_cell_compiled_or_from_the_cache(tmp_path):
    """The caller holds the cell's name, not the helper: the process that compiled it and one
    that loads it from numba's cache (filling the cell with its own helper's address) agree."""
    (tmp_path / "linked_module.py").write_text(LINKED_MODULE)
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    runs = [subprocess.run([sys.executable, "-c", LINKED_RUN, str(tmp_path)], capture_output=True, text=True,
                           timeout=120, env=env) for _ in range(2)]
    assert all(run.returncode == 0 for run in runs), [run.stderr[-2000:] for run in runs]
    # sum over scales 0, 1, 2 of (0 + 1 + 2) * scale + scale + 1
    assert [run.stdout.split() for run in runs] == [["15.0", "0"], ["15.0", "1"]]


def test_a_linked_helper_refuses_other_argument_types_and_another_result():
    import numba
    import numpy as np
    import pytest

    from texbake.kernels._jit import BORROWS_ARRAYS, link, linked

    @numba.njit(**BORROWS_ARRAYS)
    def doubled(values):
        return values[0] * 2.0

    call_doubled = linked("texbake_test_doubled", "(float64[::1],)", numba.float64)
    call_as_int = linked("texbake_test_doubled_int", "(float64[::1],)", numba.int64)
    link(call_doubled, doubled)
    with pytest.raises(TypeError, match="returns float64"):
        link(call_as_int, doubled)

    @numba.njit
    def through(values):
        return call_doubled((values,))

    assert through(np.array([1.5, 9.0])) == 3.0
    with pytest.raises(numba.TypingError):
        through(np.array([1.5, 9.0], np.float32))


def test_min_max_and_int_of_numbers_are_the_builtins():
    """The same values and types as numba's builtins, NaNs and signed zeros included (Python's
    pairwise order from the left), for mixed integer and float arguments."""
    import numba
    import numpy as np

    from texbake.kernels._jit import int_of, max_of, min_of

    @numba.njit
    def builtins(x, y, z, i):
        return (min(x, y), max(x, y, z), min(i, 3), int(x), int(i), min(x, i), max(1, 2), min(True, False),
                max(x, 0.0), min(np.float32(x), y), max(np.uint64(abs(i)), 2), int(np.float32(i * -0.75)),
                min(x, y, z, i), max(z, y, x), int(True))

    @numba.njit
    def ours(x, y, z, i):
        return (min_of(x, y), max_of(x, y, z), min_of(i, 3), int_of(x), int_of(i), min_of(x, i), max_of(1, 2),
                min_of(True, False), max_of(x, 0.0), min_of(np.float32(x), y), max_of(np.uint64(abs(i)), 2),
                int_of(np.float32(i * -0.75)), min_of(x, y, z, i), max_of(z, y, x), int_of(True))

    for args in [(1.5, np.nan, 2.5, 7), (np.nan, 1.0, -0.0, -2), (-0.0, 0.0, 0.0, 5), (-2.7, -3.5, np.inf, 1),
                 (0.0, -0.0, 3e9, 2 ** 40), (7.9, -7.9, np.nan, -3)]:
        expected, got = builtins(*args), ours(*args)
        assert [type(value) for value in got] == [type(value) for value in expected]
        assert np.array(got, np.float64).tobytes() == np.array(expected, np.float64).tobytes(), args
    assert ours.nopython_signatures[0].return_type == builtins.nopython_signatures[0].return_type


def test_argument_kinds_tell_numba_types_apart_as_typeof_does():
    """``ready_here`` remembers a compiled kernel by its arguments' kinds: two values share a
    kind only when numba gives them the same type, and two arrays of one type share a kind (a
    Python int and an int64 do not: a second lookup, not a wrong answer)."""
    import numba
    import numpy as np

    from texbake.kernels._jit import argument_kind

    grid = np.zeros((4, 6), np.float32)
    readonly = grid.copy()
    readonly.flags.writeable = False
    values = [grid, grid.copy(), grid.T, grid[:, ::2], grid.astype(np.float64), readonly, grid[0],
              np.zeros(3, np.float32), np.zeros((2, 3, 1), np.float32), 1, 2, 1.5, np.float32(1.5), True, np.uint64(3),
              np.int64(3)]
    for first in values:
        for second in values:
            same_type = numba.typeof(first) == numba.typeof(second)
            same_kind = argument_kind(first) == argument_kind(second)
            assert same_type or not same_kind, (first, second)
            if isinstance(first, np.ndarray) and isinstance(second, np.ndarray) and first.ndim > 1:
                assert same_kind == same_type, (first, second)


def _clipped_sum(x):
    # branches and a loop: blocks that share the helper's variables
    total = 0.0
    for k in range(3):
        if x > k:
            total += x - k
        else:
            total -= 1.0
    return total


def _function_copy(function):
    """A new function object with ``function``'s code and globals (its own ``__module__``)."""
    import types

    return types.FunctionType(function.__code__, function.__globals__, function.__name__)


def _compiled_with_three_inlined_sites(module: str):
    """A kernel calling a helper marked ``inline="always"`` three times, the helper's module
    named ``module``; its value at 2 and how often numba built an untyped IR meanwhile."""
    import numba
    from numba.core.compiler import DefaultPassBuilder

    helper_function = _function_copy(_clipped_sum)
    helper_function.__module__ = module
    helper = numba.njit(inline="always")(helper_function)

    def three_sites(x):
        return helper(x) + 10.0 * helper(x - 2.0) + 100.0 * helper(x * 3.0)

    built = []
    untyped = DefaultPassBuilder.define_untyped_pipeline

    def counted(*args, **kwargs):
        built.append(1)
        return untyped(*args, **kwargs)

    DefaultPassBuilder.define_untyped_pipeline = counted
    try:
        value = numba.njit(three_sites)(2.0)
    finally:
        DefaultPassBuilder.define_untyped_pipeline = untyped
    return value, len(built)


def test_a_texbake_helpers_inlined_ir_is_built_once_and_inlines_the_same():
    """numba builds an inlined helper's IR at every call site; a texbake helper's is built once
    and copied in at each, its blocks with one memo (``_remember_inlined_frontends``), with the
    same result."""
    import importlib

    from numba.core.inline_closurecall import InlineWorker

    importlib.import_module("texbake.kernels._jit")  # installs it
    assert InlineWorker.run_untyped_passes.remembers_texbake
    assert InlineWorker.inline_ir.__name__ == "inline_ir_sharing_copies"
    elsewhere_value, elsewhere_builds = _compiled_with_three_inlined_sites("elsewhere")
    texbake_value, texbake_builds = _compiled_with_three_inlined_sites("texbake.kernels.inline_probe")
    expected = _clipped_sum(2.0) + 10.0 * _clipped_sum(0.0) + 100.0 * _clipped_sum(6.0)
    assert elsewhere_value == texbake_value == expected == 2.0 - 30.0 + 1500.0
    # the caller's own pipeline and the helper's: once, against once a site
    assert elsewhere_builds - texbake_builds == 2


def test_a_vectorized_kernel_compiles_with_the_slp_vectorizer_and_no_other(monkeypatch):
    """``vectorized`` turns numba's ``SLP_VECTORIZE`` on for that kernel's compile alone: a
    callee compiled inside it and kernels compiled after get numba's setting, which is numba's
    again afterwards, also where numba's compiler reloads its settings from a changed
    environment (it did, and turned it off again).  On x86-64 the four lanes become packed
    instructions (no loop here for the loop vectorizer to pack instead), with the same
    results as compiled without."""
    import platform

    import numpy as np
    from numba.core import config, event

    from texbake.kernels._jit import numba, vectorized

    seen = {}

    class Seen(event.Listener):
        # registered after ``vectorized``'s listener, so called after it (numba calls them in turn)
        def on_start(self, ev):
            seen[id(ev.data["dispatcher"])] = config.SLP_VECTORIZE

        def on_end(self, ev):
            pass

    @numba.njit
    def scale(value):
        return value * np.float32(3.0)

    def lanes(flat, at, out):
        # a pixel's four lanes and the next one's red, all read before any is stored; unsigned
        # indices, which numba does not test for wrapping around (a test between the lanes)
        def value(lane):
            return flat[at + np.uint64(lane)] * flat[at + np.uint64(lane + 4)] - flat[at + np.uint64(lane + 8)]

        a = value(0)
        b = value(1)
        c = value(2)
        d = value(3)
        out[0] = a
        out[1] = b
        out[2] = c
        out[3] = d
        return scale(a)

    vector = vectorized(numba.njit(lanes))
    plain = numba.njit(lanes)
    # a NUMBA_ variable set since numba last read them: its compiler reloads its settings
    monkeypatch.setenv("NUMBA_TEXBAKE_TEST_RELOAD", "1")
    before = config.SLP_VECTORIZE
    listener = Seen()
    event.register("numba:compile", listener)
    try:
        flat = np.random.default_rng(3).random(16, dtype=np.float32)
        a, b = np.empty(4, np.float32), np.empty(4, np.float32)
        assert vector(flat, np.uint64(2), a) == plain(flat, np.uint64(2), b)
        np.testing.assert_array_equal(a, b)
    finally:
        event.unregister("numba:compile", listener)
    assert seen == {id(vector): 1, id(scale): before, id(plain): before}
    assert config.SLP_VECTORIZE == before
    if platform.machine() in ("x86_64", "AMD64"):
        assert "mulps" in vector.inspect_asm(vector.signatures[0])
        assert "mulps" not in plain.inspect_asm(plain.signatures[0])
