"""Numerical kernels: arrays in, arrays out; no files, YAML or click.

Importing this package sets a default ``NUMBA_CACHE_DIR`` (a per-user cache
directory) so compiled kernels are reused across runs; farms can point every
worker at one shared place by setting the variable themselves.
"""

import os
import sys

os.environ.setdefault(
    "NUMBA_CACHE_DIR",
    os.path.join(os.environ.get("XDG_CACHE_HOME", os.path.expanduser("~/.cache")), "texbake", "numba"),
)
_numba_config = sys.modules.get("numba.core.config")
if _numba_config is not None and not _numba_config.CACHE_DIR:
    # numba, imported first, read its settings before the default above: the kernels' caches
    # would go into __pycache__ next to the sources (the source tree, or site-packages)
    _numba_config.CACHE_DIR = os.environ["NUMBA_CACHE_DIR"]


#: What to call once, just before a kernel with a numpy way to the same bits first compiles in
#: this process (``set_compile_notice``); None for nothing.
COMPILE_NOTICE = [None]
#: That call's line on a terminal: the compile of a run after the first, for an input larger
#: than those numpy's way takes (the half floats and block statistics of a 4096 x 2048 default
#: cube's second run: 2.1 s of compile events, 2.0 and 3.8 s longer than its third run, AMD
#: host, slow phases), or with tall texels (small faces of a big panorama: their sums,
#: ``resample.link_tall_sums``, 1.5-2 s by hand).
LARGE_INPUT_NOTICE = "texbake: compiling kernels for large inputs, about 2 s once (cached for later runs)"


def set_compile_notice(callback) -> None:
    """Have ``callback()`` called once, just before a kernel with a numpy way to the same bits
    (the half floats, cube mips, the area filter's block statistics) or the area filter's tall
    texels' sums (``resample.link_tall_sums``) first compiles in this process.  The former take
    numpy's way while they are not cached, for inputs up to ``_jit.NUMPY_WAY_VALUES`` values,
    and only small faces of a big panorama have the latter, so a first run's notice cannot say
    whether a later run compiles them: that depends on the input's size, known only as the bake
    runs.

    Parameters
    ----------
    callback : callable or None
        Called with no arguments (None: no call).
    """
    COMPILE_NOTICE[0] = callback


#: Rough first-run compile time per kernel module on the 2-core machine (seconds: compile
#: events of one bake's variants, numba's own overloads included).  Re-measured on the AMD host
#: (2026-12-24, after the linked helpers, both processes' events, rounded up): "resample" for a
#: default cube, 2.7 s in the bake and 2.9 s in the second process; "ggx" (the adaptive chain,
#: 1.2 s and 1.3 s), "sphere", "brdf", "noise" (Perlin) and "gradient" in the demo scene.
#: "mips", "halves" and "bc6h" are the Intel host's rough figures.
COMPILE_SECONDS = {"resample": 5.6, "mips": 1, "sphere": 0.2, "ggx": 2.5, "brdf": 0.5, "noise": 1, "gradient": 0.5,
                   "bc6h": 9, "halves": 1}
#: "resample" for cubes without the area filter: its tap tables and gather (0.8 s, AMD host).
TAP_FILTER_SECONDS = 1
#: What a second process compiling at the same time costs the first (2 vCPUs share a core's
#: caches and memory), as a share of the shorter lane: roughly fitted to a default cube's and
#: the demo scene's first runs with and without it.
SHARED_CORE_SLOWDOWN = 0.3
#: The part of "resample"'s figure that is the area filter's per-texel helpers
#: (``resample.AREA_AHEAD``, their compile events in the second process, AMD host), which the
#: second process can take over.
AREA_HELPER_SECONDS = 2.9
#: Modules whose kernels a first run's bake replaces by numpy's way to the same bits while
#: the second process compiles them (``_jit.compiled_elsewhere``): the half floats, and the
#: mips of cubes up to ``mips.NUMPY_HALVING_VALUES``.
NUMPY_WAY_MODULES = ("halves", "mips")
#: The kernel modules each asset type compiles.
ASSET_KERNELS = {"cube": ("resample", "mips", "sphere"), "noise3d": ("noise", "mips"),
                 "normalmap": ("gradient", "mips"), "brdf_lut": ("brdf",)}


def asset_kernels(asset_type: str, spec=None) -> tuple:
    """Kernel modules a bake of ``asset_type`` (with ``spec``'s stages) runs."""
    modules = ASSET_KERNELS.get(asset_type, ())
    if asset_type == "cube" and spec is not None and (spec.specular != "none" or spec.sh or spec.irradiance):
        modules = modules + ("ggx",)
    if spec is not None and getattr(spec, "format", "") == "bc6h":
        modules = modules + ("bc6h",)
    if spec is not None and any(str(getattr(spec, key, "")).endswith("16f") for key in ("format", "disp_format")):
        modules = modules + ("halves",)
    return modules


def asset_entry_kernels(asset_type: str, spec=None) -> dict:
    """The kernels, by module, whose cached code says that the part of a module an asset runs
    is compiled, where its settings select kernels of their own.

    Any one kernel of the module cached says nothing of these: after a bilinear cube, whose tap
    kernels were then cached, an area cube compiled the filter unannounced and alone (9.4 s
    against 4.4 s from an empty cache, riverwalk sky).

    Parameters
    ----------
    asset_type : str
        The asset's type.
    spec : Spec, optional
        Its settings.

    Returns
    -------
    dict of str to tuple of str
        Function names (``resample``: ``("_area", ...)``); modules not named here count as
        cached when any of their kernels is (``cold_modules``).
    """
    if spec is None:
        return {}
    entries = {}
    if asset_type == "cube":
        area = getattr(spec, "filter", "area") == "area"
        entries["resample"] = ("_area", "_area_tile", "_refine_tile") if area else ("_tap_records", "_gather")
        ggx = getattr(spec, "specular", "none") == "ggx"
        sampled = ggx and getattr(spec, "estimator", "adaptive") == "sampled"
        if ggx or getattr(spec, "sh", None) or getattr(spec, "irradiance", None):
            entries["ggx"] = (("_prefilter_sampled",) if sampled else ()) + (
                ("_prefilter_adaptive",) if ggx and not sampled else ()) + (
                ("_build_base",) if not sampled or spec.sh or spec.irradiance else ())
    elif asset_type == "noise3d":
        entries["noise"] = ("_simplex_grid",) if getattr(spec, "noise", "perlin") == "simplex" else ("_perlin_grid",)
    return entries


def assets_cold_modules(assets) -> tuple:
    """The kernel modules ``assets`` run and those of them not in numba's cache.

    Parameters
    ----------
    assets : iterable of tuple
        ``(asset type, Spec)`` pairs (more items are ignored).

    Returns
    -------
    tuple
        ``(needed, cold)``: sorted lists of module names (``asset_kernels``,
        ``cold_modules`` with each asset's ``asset_entry_kernels``).
    """
    needed, entries = set(), {}
    for asset_type, spec, *_ in assets:
        needed.update(asset_kernels(asset_type, spec))
        for module, names in asset_entry_kernels(asset_type, spec).items():
            entries.setdefault(module, set()).update(names)
    needed = sorted(needed)
    return needed, cold_modules(needed, entries)


def numba_cache_folder(source: str) -> str:
    """The folder numba caches the kernels of the module file ``source`` in, worked out as
    numba's ``UserProvidedCacheLocator`` does (``NUMBA_CACHE_DIR``, which this package sets,
    then the module's folder name and the SHA-1 of its absolute path): without importing numba,
    so that a first run can start its second process before its own 0.2-0.3 s import of numba
    (tested against numba's locator).

    Parameters
    ----------
    source : str
        The module's file, as its functions' code names it.

    Returns
    -------
    str
        The folder (it may not exist yet).
    """
    import hashlib

    if not os.environ.get("NUMBA_CACHE_DIR"):
        # set empty by the user: numba caches beside the sources (its InTreeCacheLocator; where
        # that is not writable it goes on to a user-wide folder, which this does not follow: the
        # run would then say it compiles, and start a second process that finds it all cached)
        return os.path.join(os.path.dirname(source), "__pycache__")
    folder = os.path.dirname(os.path.abspath(source))
    return os.path.join(os.environ["NUMBA_CACHE_DIR"],
                        f"{os.path.split(folder)[-1]}_{hashlib.sha1(folder.encode()).hexdigest()}")


def cold_modules(names, entries=None) -> list:
    """The kernel modules among ``names`` whose compiled code is not in numba's cache.

    A module is warm when its cache folder holds an index written after the source
    was last changed (numba recompiles when the source's stamp differs): one of each
    function ``entries`` names for it, or else any one.

    Parameters
    ----------
    names : iterable of str
        Module names in this package (``resample``, ``ggx``, ...).
    entries : dict of str to iterable of str, optional
        Function names by module (``asset_entry_kernels``).

    Returns
    -------
    list of str
    """
    from pathlib import Path

    # as numba names a kernel's file (its code's file name, made absolute, not resolved)
    folder = os.path.dirname(os.path.abspath(__file__))
    cold = []
    for name in names:
        source = Path(folder) / f"{name}.py"
        cache = Path(numba_cache_folder(str(source)))
        stamp = source.stat().st_mtime

        def cached(pattern):
            return any(index.stat().st_mtime >= stamp for index in cache.glob(pattern))

        functions = (entries or {}).get(name)
        # numba's index files are named <module>.<function>-<line>.<python>.nbi
        if not (all(cached(f"{name}.{function}-*.nbi") for function in functions) if functions
                else cached(f"{name}.*.nbi")):
            cold.append(name)
    return cold


def compile_lanes(cold, area: bool = False) -> tuple:
    """Estimated compile seconds of the two processes of a first run that compiles ahead.

    Parameters
    ----------
    cold : list of str
        The kernel modules not in numba's cache (``cold_modules``).
    area : bool
        Whether a cube with the area filter is among the assets.

    Returns
    -------
    tuple
        ``(bake, ahead, area_ahead)``: seconds the bake's process compiles (the cube filter),
        seconds the second process compiles (the rest), and whether the second process
        compiles the area filter's per-texel helpers too: whenever the bake compiles the area
        filter, since the bake waits for what the other process is compiling rather than
        compile it again (``warmup._sharing_compiles``; the demo scene's first bake 12.9-13.5 ->
        12.1-12.6 s with them taken ahead, four paired rounds on the AMD host).
    """
    bake = _module_seconds("resample", area) if "resample" in cold else 0
    ahead = sum(_module_seconds(name, area) for name in cold) - bake
    area_ahead = bool(area and bake)
    if area_ahead:
        bake, ahead = bake - AREA_HELPER_SECONDS, ahead + AREA_HELPER_SECONDS
    return bake, ahead, area_ahead


def _module_seconds(name: str, area: bool) -> float:
    """``COMPILE_SECONDS`` of a cold module (``area``: a cube with the area filter is baked)."""
    if name == "resample" and not area:
        return TAP_FILTER_SECONDS
    return COMPILE_SECONDS.get(name, 2)


def first_use_notice(names, ahead: bool = False, area: bool = False, cold=None) -> str | None:
    """One line announcing a first-run compile of ``names``, or None when all are cached.

    With ``ahead`` (``texbake.warmup.compiling_ahead`` will run), the cube filter compiles in
    one process and the rest in the other (``compile_lanes``; ``area``: a cube with the area
    filter is among the assets), so the wait is about the longer of the two, or half the sum
    where the bake, done first, shares the rest.  ``cold``:
    ``cold_modules(names)``, when the caller has it already."""
    if cold is None:
        cold = cold_modules(names)
    if not [name for name in cold if name not in NUMPY_WAY_MODULES]:
        # those take numpy's way for inputs up to ``_jit.NUMPY_WAY_VALUES`` values while not
        # cached, so they may stay uncompiled: a notice at every run would cry wolf (bigger
        # inputs compile them, and say so then: ``set_compile_notice``)
        return None
    seconds = sum(_module_seconds(name, area) for name in cold)
    if ahead:
        bake, other, area_ahead = compile_lanes(cold, area)
        # with the area helpers taken ahead the bake, done with the filter first, then shares
        # the rest: it waits for what the other process is on and takes the other assets in
        # the opposite order; what has a numpy way to the same bits (``NUMPY_WAY_MODULES``)
        # it does not wait for
        shared = other - sum(COMPILE_SECONDS.get(name, 2) for name in cold if name in NUMPY_WAY_MODULES)
        longer = max(bake, (bake + shared) / 2) if area_ahead else max(bake, shared)
        seconds = longer + SHARED_CORE_SLOWDOWN * min(bake, other)
    return f"texbake: compiling kernels for first use, about {max(1, round(seconds))} s (cached for later runs)"
