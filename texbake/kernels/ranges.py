"""Bounds of the kernels' values that specs validate against, importable without numba:
a scene's specs are validated before its first run starts compiling (and its second process),
and importing numba first took 0.2-0.3 s of that."""

#: Single-octave Perlin: the exact maximum of |n| for edge gradients (``noise``).
PERLIN_BOUND = 1.03635
#: Simplex, scaled by ``noise.SIMPLEX_SCALE`` so that |n| <= 1.
SIMPLEX_BOUND = 1.0
