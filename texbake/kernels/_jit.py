"""numba, loaded without its BLAS probe.

When a process first compiles or loads a kernel, numba's array-math module probes for a
BLAS by importing ``scipy.linalg`` (0.1-0.6 s of every texbake process on the 2-core
machine), only to choose how ``np.correlate`` and ``np.convolve`` take inner products.
texbake's kernels call neither, so the probe is answered "no BLAS" before numba asks:
those two would use numba's plain loop, while ``np.dot`` and ``np.linalg`` still look for
the BLAS themselves if a kernel ever calls them.  Kernel modules import numba from here.

``call_compiled`` lets a kernel call another through the address of its machine code, so
numba does not link the callee into the caller and optimise and emit it a second time there:
the area filter's task loop took 1.5-2.3 s of a first run for a loop of a few lines.

``linked`` goes a step further for the per-texel helpers several kernels call: a caller loads
the helper's address from a cell the JIT resolves by name, so neither numba's typing of the
caller compiles the helper nor LLVM optimises and emits it again inside every caller (the
area filter's tile kernels compiled 0.2-0.35 s longer each for the helpers linked into them),
and a first run's two processes compile callers and helpers side by side.

``min_of``, ``max_of`` and ``int_of`` are the builtins ``min``, ``max`` and ``int`` of numbers,
lowered in place as numba lowers them: the builtins are overloads that numba compiles as a
function of their own for every combination of argument types (32 of them, 0.8 s of the
demo scene's first bake, and again in each of a first run's two processes).

numba inlines a helper marked ``inline="always"`` by building its IR from the bytecode up
(and inlining the helpers it calls) at every call site, then copying that IR in.  texbake's
helpers' IR is built once a process and copied at each site instead (numba copies it before
changing anything), and copied with one memo for all its blocks, so that they share one copy
of the scope that lists every variable, as the helper's blocks do, where numba copied that
scope once a block.  The callers are the same (the same bytes from every kernel).  Inlining
took 1.17-1.39 s of the 9-11 s a default cube compiles on one process, 0.74-0.75 s so (0.89-0.92
s with the IR built once but copied block by block; runs alternating, two to three of each).

``BORROWS_ARRAYS`` is for helpers called per texel from a kernel's loop with arrays the
kernel owns: without numba's reference counting a call passes its arrays without an atomic
increment and decrement each (atomics the two threads contend for: 15-25% of the area
filter on real skies).  Such a helper cannot allocate; numba refuses to compile one that does.
Nor can Python call it: it is compiled without numba's Python and C entry points, whose
argument unboxing was 10-40% of each helper's compile (a first default cube 3.96 -> 3.60 s,
paired); tests call one through a jitted shim.
"""

import contextlib
import copy
import ctypes
import sys
import weakref
import zlib

import numba
import numba.np.linalg as _linalg
import numpy as np
from numba.core import cgutils, config, event, types
from numba.extending import intrinsic

__all__ = ["numba", "BORROWS_ARRAYS", "compiled_or_cached", "compiled_elsewhere", "ready_here", "compiling_here",
           "numpy_way_for", "vectorized",
           "call_compiled", "claim", "entry_point", "prefetch",
           "linked", "link", "min_of", "max_of", "int_of"]

#: njit options of a helper that only reads and writes the arrays it is given, called only from
#: other kernels (numba's private ``_nrt`` flag, in one place should numba rename it).
BORROWS_ARRAYS = {"_nrt": False, "no_cpython_wrapper": True, "no_cfunc_wrapper": True}


def _no_blas():
    raise ImportError("numba's BLAS probe is skipped by texbake")


if "numba.np.arraymath" not in sys.modules:
    _probe = _linalg.ensure_blas
    _linalg.ensure_blas = _no_blas
    try:
        import numba.np.arraymath  # noqa: F401
    finally:
        _linalg.ensure_blas = _probe


def _remember_inlined_frontends() -> None:
    """Give numba's inliner the IR of a texbake helper it has already built (see the module's
    docstring); other packages' functions go through numba's own path."""
    try:
        from numba.core.inline_closurecall import InlineWorker
    except ImportError:
        return
    untyped = getattr(InlineWorker, "run_untyped_passes", None)
    if untyped is None or getattr(untyped, "remembers_texbake", False):
        return
    package = __name__.rsplit(".", 1)[0] + "."
    built = {}

    def run_untyped_passes(self, func, enable_ssa=False):
        # in SSA form it is for an overload's typed inlining, which changes the IR it is given
        if enable_ssa or not getattr(func, "__module__", "").startswith(package):
            return untyped(self, func, enable_ssa)
        # what the untyped passes read besides the function (loop lifting, parfors)
        key = (func, bool(self.flags.enable_looplift), repr(self.flags.auto_parallel))
        found = built.get(key)
        if found is None:
            found = built[key] = untyped(self, func, enable_ssa)
        else:
            # as numba's path leaves the caller's flags
            self.flags.enable_ssa = False
        return found

    run_untyped_passes.remembers_texbake = True
    InlineWorker.run_untyped_passes = run_untyped_passes

    import numba.core.inline_closurecall as inliner

    inline_ir = InlineWorker.inline_ir

    def inline_ir_sharing_copies(self, caller_ir, block, i, callee_ir, *args, **kwargs):
        function = getattr(callee_ir.func_id, "func", None)
        if not getattr(function, "__module__", "").startswith(package) or inliner.copy is not copy:
            return inline_ir(self, caller_ir, block, i, callee_ir, *args, **kwargs)
        # numba copies the callee's blocks one by one, each with the scope of every variable:
        # copied with one memo, they share one copy of the scope, as the callee's blocks do.
        # (The module's ``copy`` is swapped under numba's compiler lock, which every compile holds.)
        inliner.copy = _MemoSharingCopy()
        try:
            return inline_ir(self, caller_ir, block, i, callee_ir, *args, **kwargs)
        finally:
            inliner.copy = copy

    InlineWorker.inline_ir = inline_ir_sharing_copies


class _MemoSharingCopy:
    """The ``copy`` module as numba's inliner uses it, with one memo for all its deep copies."""

    copy = staticmethod(copy.copy)

    def __init__(self):
        self.memo = {}

    def deepcopy(self, value, memo=None):
        return copy.deepcopy(value, self.memo if memo is None else memo)


_remember_inlined_frontends()


#: The kernels LLVM's SLP vectorizer runs on (``vectorized``).
_VECTORIZED = weakref.WeakSet()
#: numba's setting before each open compile, innermost last: numba compiles one kernel at a time
#: (under its compiler lock), a callee's compile inside its caller's.
_SLP_BEFORE = []
#: Whether the listener below is registered (once a process).
_LISTENING = []


class _SlpVectorizing(event.Listener):
    """Turns numba's ``SLP_VECTORIZE`` on while a ``vectorized`` kernel compiles, and back to
    what it was for any other kernel compiled meanwhile (numba reads it when it optimises a
    compiled kernel, inside that kernel's compile event)."""

    def on_start(self, ev):
        # numba's compiler reloads its settings from the environment where a NUMBA_ variable
        # changed since (this package sets NUMBA_CACHE_DIR): done here first, that reload
        # leaves the setting below alone
        config.reload_config()
        _SLP_BEFORE.append(config.SLP_VECTORIZE)
        dispatcher = ev.data.get("dispatcher") if isinstance(ev.data, dict) else None
        if dispatcher is not None and dispatcher in _VECTORIZED:
            config.SLP_VECTORIZE = 1
        elif len(_SLP_BEFORE) > 1:
            config.SLP_VECTORIZE = _SLP_BEFORE[0]

    def on_end(self, ev):
        config.SLP_VECTORIZE = _SLP_BEFORE.pop()


def vectorized(dispatcher):
    """``dispatcher``, compiled with LLVM's SLP vectorizer, which numba leaves off by default:
    it packs the same operations on neighbouring values into one vector instruction (a
    texel's four lanes of red, green, blue and a dropped fourth, where three lanes stayed
    scalar).  Without fast-math flags it changes no result, since it then reorders no sum (the
    area filter's tile kernel: the same bytes).  Other kernels, texbake's and the caller's,
    compile with numba's setting.

    Parameters
    ----------
    dispatcher : numba.core.registry.CPUDispatcher
        A jitted kernel.

    Returns
    -------
    numba.core.registry.CPUDispatcher
        The same dispatcher.
    """
    if not _LISTENING:
        event.register("numba:compile", _SlpVectorizing())
        _LISTENING.append(True)
    _VECTORIZED.add(dispatcher)
    return dispatcher


def compiled_or_cached(dispatcher, argument_types) -> bool:
    """Whether calling ``dispatcher`` with ``argument_types`` runs machine code already made:
    compiled in this process or in numba's cache (looked up without compiling).

    Parameters
    ----------
    dispatcher : numba.core.registry.CPUDispatcher
        An ``njit(cache=True)`` function.
    argument_types : tuple of numba.types.Type
        The types of a call's arguments (``numba.typeof`` of each).

    Returns
    -------
    bool
        False as well when numba's cache cannot be asked (its private API moved).
    """
    argument_types = tuple(argument_types)
    if argument_types in dispatcher.overloads:
        return True
    try:
        cache = dispatcher._cache
        # the class's lookup: not one a first run hooked to wait for its other process
        return type(cache).load_overload(cache, argument_types, dispatcher.targetctx) is not None
    except Exception:  # noqa: BLE001 - numba's internals moved: as if nothing were cached
        return False


#: Whether another process is compiling the kernels this one will meet (``compiled_elsewhere``).
_ELSEWHERE = [False]


def compiled_elsewhere(elsewhere: bool) -> None:
    """Say whether another process is compiling this one's kernels into numba's cache (a first
    run's second process, ``texbake.warmup.compiling_ahead``); while it is, the kernels that
    have a numpy way to the same bits (the half-float conversions, small cube mips) take it
    where they are neither compiled here nor cached, instead of compiling a second time.

    Parameters
    ----------
    elsewhere : bool
        True from the other process's start until it stops.
    """
    _ELSEWHERE[0] = bool(elsewhere)


#: Up to how many values a kernel with a numpy way to the same bits takes it whenever the
#: kernel is neither compiled here nor cached, another process compiling or not: milliseconds,
#: where a second run compiled them (1.9 s for a default cube: its first run's second process,
#: stopped when the bake ended, had not got to them).
NUMPY_WAY_VALUES = 1 << 22


@contextlib.contextmanager
def kernels_for_every_size():
    """Within the block, ``ready_here`` says to run the kernels for small inputs too: warming
    up and a first run's second process compile them for the runs after."""
    global NUMPY_WAY_VALUES
    kept, NUMPY_WAY_VALUES = NUMPY_WAY_VALUES, -1
    try:
        yield
    finally:
        NUMPY_WAY_VALUES = kept


#: Kernels that take their numpy way whenever neither compiled here nor cached (``numpy_way_for``).
_NUMPY_WAY_KERNELS: set = set()


@contextlib.contextmanager
def numpy_way_for(*kernels):
    """Within the block, ``ready_here`` says to take these kernels' numpy way, whatever the
    size, until they are compiled here or cached: a first run's second process leaves the
    half-float conversions for last (the bake takes numpy's way to them meanwhile, so compiling
    them first, 0.7 s, served only the runs after it)."""
    _NUMPY_WAY_KERNELS.update(kernels)
    try:
        yield
    finally:
        _NUMPY_WAY_KERNELS.difference_update(kernels)


#: How many values in all a process takes numpy's way to for one kernel, inputs of at most
#: ``NUMPY_WAY_VALUES`` each, before it compiles the kernel: a process baking many (a loop, the
#: bench) pays the compile once and runs the kernel after (the block statistics were 5 ms of a
#: 1024 x 512 sky's 8 ms area bake numpy's way); a CLI call's one cube stays well below.
NUMPY_WAY_BUDGET = 1 << 25
_NUMPY_WAY_SPENT: dict = {}


def argument_kind(value) -> tuple:
    """What of a kernel's argument its numba type is made of: cheaper to ask than
    ``numba.typeof`` (a few microseconds an array), and the same for values of the same type."""
    if not isinstance(value, np.ndarray):
        return type(value)
    flags = value.flags
    return value.dtype.num, value.ndim, flags.c_contiguous, flags.f_contiguous, flags.writeable, flags.aligned


#: (kernel, its arguments' kinds) that ``ready_here`` found compiled: their answer stays yes.
_READY: set = set()


def _ready(kernel, args) -> bool:
    key = (kernel, tuple(argument_kind(a) for a in args))
    if key in _READY:
        return True
    # numba.typeof of two or three arrays took 16-19 us, 2% of a bake at W/8, every bake
    if compiled_or_cached(kernel, [numba.typeof(a) for a in args]):
        _READY.add(key)
        return True
    return False


def compiling_here(kernel, *args) -> None:
    """Before ``kernel(*args)`` runs where it may not be compiled yet: the compile notice
    (``kernels.set_compile_notice``), once, if it is neither compiled here nor cached."""
    from . import COMPILE_NOTICE

    callback = COMPILE_NOTICE[0]
    if callback is not None and not _ready(kernel, args):
        COMPILE_NOTICE[0] = None
        callback()


def ready_here(kernel, *args, values: int | None = None) -> bool:
    """Whether ``kernel(*args)`` should run rather than its numpy way: compiled here or in the
    cache; or else no other process compiling it (``compiled_elsewhere``) and the input not
    small (more than ``NUMPY_WAY_VALUES`` ``values``, or past ``NUMPY_WAY_BUDGET`` in all): then
    it compiles here, after the compile notice (``compiling_here``)."""
    if kernel in _NUMPY_WAY_KERNELS:
        return _ready(kernel, args)
    alone = not _ELSEWHERE[0]
    if alone:
        if values is None or values > NUMPY_WAY_VALUES:
            compiling_here(kernel, *args)
            return True
        spent = _NUMPY_WAY_SPENT.get(kernel, 0) + values
        if spent > NUMPY_WAY_BUDGET:
            compiling_here(kernel, *args)
            return True
    if _ready(kernel, args):
        return True
    if alone:
        _NUMPY_WAY_SPENT[kernel] = spent
    return False


def _types_key(argument_types) -> int:
    """A number for a tuple of numba types, the same in every process (their names)."""
    return zlib.crc32(repr(tuple(str(t) for t in argument_types)).encode())


@intrinsic
def call_compiled(typingctx, address, key, arguments):
    """``kernel(*arguments)`` for the kernel whose machine code ``entry_point`` found at
    ``address`` for ``key``; False, without calling, when ``key`` is not that of these
    arguments' types (a caller whose types drifted from the entry point's raises on it
    rather than call code compiled for other types).

    The kernel returns nothing, raises nothing and is compiled with ``BORROWS_ARRAYS``."""
    if not (isinstance(address, types.Integer) and isinstance(key, types.Integer)
            and isinstance(arguments, types.BaseTuple)):
        return None
    argument_types = tuple(arguments.types)
    expected = _types_key(argument_types)

    def codegen(context, builder, signature, args):
        function_type = context.call_conv.get_function_type(types.none, argument_types)
        matches = builder.icmp_unsigned("==", args[1], context.get_constant(key, expected))
        with builder.if_then(matches):
            function = builder.inttoptr(args[0], function_type.as_pointer())
            values = cgutils.unpack_tuple(builder, args[2], len(argument_types))
            context.call_conv.call_function(builder, function, types.none, argument_types, values)
        return matches

    return types.boolean(address, key, arguments), codegen


@intrinsic
def prefetch(typingctx, flat, index):
    """Ask the CPU to bring the cache line of ``flat[index]`` in ahead of its use (LLVM's
    ``prefetch`` for reading, kept in all cache levels).  A hint: nothing is read, an index
    outside the array faults nothing, and no value depends on it."""
    if not (isinstance(flat, types.Array) and flat.ndim == 1 and flat.layout == "C"
            and isinstance(index, types.Integer)):
        return None

    def codegen(context, builder, signature, args):
        from llvmlite import ir

        array = context.make_array(signature.args[0])(context, builder, args[0])
        byte_pointer, word = ir.IntType(8).as_pointer(), ir.IntType(32)
        function = cgutils.get_or_insert_function(
            builder.module, ir.FunctionType(ir.VoidType(), [byte_pointer, word, word, word]), "llvm.prefetch.p0")
        address = builder.bitcast(builder.gep(array.data, [args[1]]), byte_pointer)
        builder.call(function, [address, word(0), word(3), word(1)])
        return context.get_dummy_value()

    return types.none(flat, index), codegen


@intrinsic
def claim(typingctx, counter):
    """The next task: ``counter[0]`` (an int64 array), incremented in one atomic step, so that
    threads sharing the counter take each task once (``run_tasks``' ``claims``)."""
    if not (isinstance(counter, types.Array) and counter.dtype == types.int64 and counter.ndim == 1
            and counter.layout == "C"):
        return None

    def codegen(context, builder, signature, args):
        from llvmlite import ir

        array = context.make_array(signature.args[0])(context, builder, args[0])
        return builder.atomic_rmw("add", array.data, ir.Constant(ir.IntType(64), 1), "monotonic")

    return types.int64(counter), codegen


def entry_point(dispatcher, argument_types) -> tuple[int, int]:
    """The address of ``dispatcher``'s machine code for ``argument_types`` (compiled here or
    loaded from numba's cache first) and their key, as ``call_compiled`` takes them.

    Parameters
    ----------
    dispatcher : numba.core.registry.CPUDispatcher
        A kernel that returns nothing, raises nothing and borrows its arrays (``BORROWS_ARRAYS``).
    argument_types : tuple of numba.types.Type
        Exactly the types of the caller's arguments to it.

    Returns
    -------
    tuple of int
        ``(address, key)``; the address stays valid while the process runs.
    """
    argument_types = tuple(argument_types)
    dispatcher.compile(argument_types)
    result = dispatcher.overloads[argument_types]
    address = result.library.get_pointer_to_function(result.fndesc.llvm_func_name)
    return address, _types_key(argument_types)


#: The cells of the ``linked`` helpers, by the intrinsic that calls each: (cell, its argument types, result).
_LINKS: dict = {}


def linked(symbol: str, signature, result):
    """An intrinsic that calls a helper through the address in a cell named ``symbol``, filled
    by ``link``: ``caller((argument, ...))`` in a kernel returns the helper's ``result``.

    The caller's machine code holds the cell's name, not the helper, so it stays valid in
    numba's cache whatever process compiled the helper.  The arguments must convert to
    ``signature`` as a call would (a kernel calling with other types does not compile), and the
    helper, compiled with ``BORROWS_ARRAYS``, must raise nothing: its status is not looked at.

    Parameters
    ----------
    symbol : str
        The cell's name, unique in the process (``texbake_<helper>``).
    signature : str or tuple
        The helper's argument types, as numba's ``compile`` takes them.
    result : numba.types.Type
        What the helper returns.

    Returns
    -------
    intrinsic
        Call it from jitted code only, after ``link`` filled its cell.
    """
    from llvmlite import binding

    cell = ctypes.c_void_p(0)
    binding.add_symbol(symbol, ctypes.addressof(cell))
    formal = []

    def formal_types():
        if not formal:
            from numba.core import sigutils

            formal.extend(sigutils.normalize_signature(signature)[0])
        return tuple(formal)

    @intrinsic
    def call(typingctx, arguments):
        if not isinstance(arguments, types.BaseTuple):
            return None
        expected = formal_types()
        if len(arguments.types) != len(expected) or any(
                typingctx.can_convert(actual, wanted) is None for actual, wanted in zip(arguments.types, expected)):
            return None

        def codegen(context, builder, call_signature, args):
            from llvmlite import ir

            variable = builder.module.globals.get(symbol)
            if variable is None:
                variable = ir.GlobalVariable(builder.module, ir.IntType(8).as_pointer(), symbol)
            function_type = context.call_conv.get_function_type(result, expected)
            function = builder.bitcast(builder.load(variable), function_type.as_pointer())
            values = [context.cast(builder, value, actual, wanted) for value, actual, wanted
                      in zip(cgutils.unpack_tuple(builder, args[0], len(expected)), arguments.types, expected)]
            _, value = context.call_conv.call_function(builder, function, result, expected, values)
            return value

        return result(arguments), codegen

    _LINKS[call] = (cell, formal_types, result)
    return call


def link(caller, dispatcher, notice: bool = False) -> None:
    """Fill the cell of ``caller`` (a ``linked`` intrinsic) with ``dispatcher``'s machine code
    for its signature, compiled here or loaded from numba's cache first; before any kernel that
    uses ``caller`` runs (one that calls an empty cell crashes the process).

    Parameters
    ----------
    caller : intrinsic
        From ``linked``.
    dispatcher : numba.core.registry.CPUDispatcher
        The helper, compiled with ``BORROWS_ARRAYS``.
    notice : bool
        Where it compiles here (neither compiled nor cached), first the compile notice
        (``kernels.set_compile_notice``), once: for a helper that only large inputs need, and
        whose compile a first run's notice does not count.
    """
    cell, formal_types, result = _LINKS[caller]
    if not cell.value:
        if notice:
            from . import COMPILE_NOTICE

            callback = COMPILE_NOTICE[0]
            if callback is not None and not compiled_or_cached(dispatcher, formal_types()):
                COMPILE_NOTICE[0] = None
                callback()
        address, _ = entry_point(dispatcher, formal_types())
        returned = dispatcher.overloads[formal_types()].signature.return_type
        if returned != result:
            raise TypeError(f"link: {dispatcher.py_func.__name__} returns {returned}, its callers expect {result}")
        cell.value = address


def _numbers(values) -> bool:
    return len(values) > 0 and all(isinstance(value, (types.Number, types.Boolean)) for value in values)


def _extremum(typingctx, values, comparison):
    """The typing and lowering of ``min_of`` and ``max_of``: numba's ``do_minmax``, which
    compares pairwise from the left in each pair's unified type."""
    if not _numbers(values):
        return None
    result = typingctx.unify_types(*values)
    if result is None:
        return None
    result = types.unliteral(result)

    def codegen(context, builder, signature, args):
        import functools

        from numba.cpython.builtins import do_minmax

        kinds = list(signature.args[0].types)
        value = do_minmax(context, builder, kinds, cgutils.unpack_tuple(builder, args[0]), comparison)
        return context.cast(builder, value, functools.reduce(context.typing_context.unify_types, kinds),
                            signature.return_type)

    return result(types.StarArgTuple.from_types(values)), codegen


@intrinsic
def min_of(typingctx, *values):
    """``min(*values)`` of numbers, as numba's builtin computes it (Python's order of
    comparisons, so a NaN is kept or passed over as Python would)."""
    import operator

    return _extremum(typingctx, values, operator.lt)


@intrinsic
def max_of(typingctx, *values):
    """``max(*values)`` of numbers, as numba's builtin computes it."""
    import operator

    return _extremum(typingctx, values, operator.gt)


@intrinsic
def int_of(typingctx, value):
    """``int(value)`` of a number, as numba's builtin: an integer keeps its type, a float or a
    bool becomes an intp (a float truncated towards zero)."""
    if not isinstance(value, (types.Integer, types.Boolean, types.Float)):
        return None
    result = types.unliteral(value) if isinstance(value, types.Integer) else types.intp

    def codegen(context, builder, signature, args):
        return context.cast(builder, args[0], signature.args[0], signature.return_type)

    return result(value), codegen
