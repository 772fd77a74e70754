"""What every baker's Spec shares: construction from a mapping, type checks, reports.

A Spec is a dataclass whose field names are both the CLI option names (with
``-`` for ``_``) and the YAML keys, with one set of defaults.
"""

from __future__ import annotations

import dataclasses
import time
import typing
from contextlib import contextmanager

import numpy as np

from ..errors import ConfigError
from ..formats.blocks import BLOCK_FORMATS


QUALITY_HELP = "Block-compression effort: fast, normal or best (block formats only)."


def value_format(name: str) -> str:
    """The uncompressed format whose values a storage format holds.

    A block format stores the values of its twin (``bc5`` those of ``rg8``), so a
    baker prepares them exactly as for the twin.
    """
    block = BLOCK_FORMATS.get(str(name).lower())
    return block.twin if block else name


def option(default=dataclasses.MISSING, *, help: str, metavar: str | None = None, choices=None, cli: bool = True,
           path: bool = False, default_text: str | None = None, default_factory=dataclasses.MISSING):
    """A Spec field with what the CLI, ``--help`` and the docs say about it.

    One declaration gives the YAML key, the CLI flag (``--`` + the name with ``-``
    for ``_``), the Python API keyword and the default, so they cannot drift.

    Parameters
    ----------
    default : object
        The default value.
    help : str
        One line for ``--help``.
    metavar : str, optional
        Placeholder for the value in ``--help`` (``N``, ``DEG``, ``BYTES``).
    choices : tuple of str, optional
        The allowed values (a ``click.Choice`` on the command line).
    cli : bool
        False for YAML-only fields (lists and mappings).
    path : bool
        The value is a file name.
    default_text : str, optional
        How ``--help`` shows the default, when ``repr`` would not say it well.
    default_factory : callable, optional
        For mutable defaults.

    Returns
    -------
    dataclasses.Field
    """
    metadata = {"help": help, "metavar": metavar, "choices": choices, "cli": cli, "path": path,
                "default_text": default_text}
    if default_factory is not dataclasses.MISSING:
        return dataclasses.field(default_factory=default_factory, metadata=metadata)
    return dataclasses.field(default=default, metadata=metadata)


def parse_triple(value, field: str, kind=int):
    """Parse ``N`` or ``X,Y,Z`` (string, number or sequence) into three values.

    Parameters
    ----------
    value : str, int, float or sequence
        The user's value.
    field : str
        For the error message.
    kind : type
        ``int`` or ``float``.

    Returns
    -------
    tuple
        Three values of ``kind``.
    """
    if isinstance(value, str):
        parts = [p.strip() for p in value.split(",")]
    elif isinstance(value, (list, tuple)):
        parts = list(value)
    else:
        parts = [value]
    if len(parts) == 1:
        parts = parts * 3
    if len(parts) != 3:
        raise ConfigError(f"{field}: expected one value or three (X,Y,Z), got {value!r}")
    out = []
    for part in parts:
        out.append(_coerce(part, kind, field))
    return tuple(out)


def _coerce(value, kind, field):
    if isinstance(value, bool):
        raise ConfigError(f"{field}: expected {kind.__name__}, got {value!r}")
    try:
        if kind is int:
            if isinstance(value, float):
                if not value.is_integer():
                    raise ValueError
                return int(value)
            return int(str(value).strip())
        if kind is float:
            result = float(value)
            if not np.isfinite(result):
                raise ValueError
            return result
    except (TypeError, ValueError):
        raise ConfigError(f"{field}: expected {'an integer' if kind is int else 'a finite number'}, got {value!r}") from None
    return value


def _field_kind(spec_cls, name):
    hints = typing.get_type_hints(spec_cls)
    return hints.get(name)


def spec_from_mapping(spec_cls, values: dict, where: str = ""):
    """Build a Spec from a mapping, rejecting unknown keys and wrong scalar types.

    Parameters
    ----------
    spec_cls : type
        A Spec dataclass.
    values : dict
        Field values (YAML mapping or CLI options); ``None`` means "default".
    where : str
        Prefix for messages (e.g. ``assets.sky``).

    Returns
    -------
    Spec
        Constructed and validated.

    Raises
    ------
    ConfigError
        ``field: what is wrong``.
    """
    names = {f.name for f in dataclasses.fields(spec_cls)}
    prefix = f"{where}." if where else ""
    unknown = sorted(set(values) - names)
    if unknown:
        raise ConfigError(f"{prefix}{unknown[0]}: unknown key (expected one of {', '.join(sorted(names))})")
    kwargs = {}
    for name, value in values.items():
        if value is None:
            continue
        kind = _field_kind(spec_cls, name)
        field = f"{prefix}{name}"
        if kind is bool:
            if not isinstance(value, bool):
                raise ConfigError(f"{field}: expected true or false, got {value!r}")
        elif kind is int:
            value = _coerce(value, int, field)
        elif kind is float:
            value = _coerce(value, float, field)
        elif kind is str:
            if not isinstance(value, str):
                raise ConfigError(f"{field}: expected a string, got {value!r}")
        kwargs[name] = value
    try:
        spec = spec_cls(**kwargs)
        spec.validate()
    except ConfigError as exc:
        if prefix and not exc.message.startswith(prefix):
            raise ConfigError(prefix + exc.message) from None
        raise
    return spec


def check_zstd(level) -> None:
    """Raise ConfigError unless ``level`` is 0 (off) or a Zstandard level 1-22."""
    if isinstance(level, bool) or not isinstance(level, int) or not 0 <= level <= 22:
        raise ConfigError(f"zstd: expected a Zstandard level from 1 to 22, or 0 for none, got {level!r}")


def spec_to_dict(spec) -> dict:
    """Plain-data view of a Spec (for reports, manifests and cache keys)."""
    out = {}
    for f in dataclasses.fields(spec):
        value = getattr(spec, f.name)
        if isinstance(value, tuple):
            value = list(value)
        out[f.name] = value
    return out


def check_memory(estimate: int, budget: int, what: str) -> None:
    """Refuse a bake whose estimated memory exceeds ``budget``.

    Parameters
    ----------
    estimate : int
        Bytes the bake would allocate.
    budget : int
        Allowed bytes (``max_memory``).
    what : str
        Description for the message.

    Raises
    ------
    ConfigError
    """
    if estimate > budget:
        raise ConfigError(
            f"size: {what} needs about {estimate / 2**30:.2f} GiB, above the memory budget of "
            f"{budget / 2**30:.2f} GiB; raise max_memory (--max-memory) to allow it"
        )


def parse_memory(value) -> int:
    """Parse ``8G``, ``512M``, ``1e9`` or an integer byte count.

    Parameters
    ----------
    value : str or int
        The budget.

    Returns
    -------
    int
        Bytes.
    """
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        value = repr(value)
    text = str(value).strip().upper().rstrip("B").rstrip("I")
    scale = {"K": 1 << 10, "M": 1 << 20, "G": 1 << 30, "T": 1 << 40}.get(text[-1:], 1)
    number = text[:-1] if text[-1:] in "KMGT" else text
    try:
        result = int(float(number) * scale)
    except (ValueError, OverflowError):
        raise ConfigError(f"max_memory: expected bytes like 8G or 512M, got {value!r}") from None
    if result <= 0:
        raise ConfigError(f"max_memory: must be positive, got {value!r}")
    return result


class Timer:
    """Collects wall-clock seconds per named stage for the ``--json`` reports."""

    def __init__(self):
        self.stages = {}

    @contextmanager
    def stage(self, name: str):
        """Time the enclosed block under ``name`` (accumulating)."""
        start = time.perf_counter()
        try:
            yield
        finally:
            self.stages[name] = self.stages.get(name, 0.0) + time.perf_counter() - start


def first_nonfinite(array: np.ndarray, rows_per_chunk: int = 64):
    """Count of non-finite values and the (x, y) of the first such pixel, or None.

    Scans ``rows_per_chunk`` rows at a time, so the check of a large image needs no
    image-sized temporary (fresh memory is slow to touch on some machines).
    """
    count = 0
    first = None
    for start in range(0, max(len(array), 1), rows_per_chunk):
        bad = ~np.isfinite(array[start:start + rows_per_chunk])
        found = int(np.count_nonzero(bad))
        if found and first is None:
            flat = np.argwhere(bad.any(axis=-1) if bad.ndim == 3 else bad)[0]
            first = (int(flat[1]), int(flat[0]) + start) if len(flat) >= 2 else (int(flat[0]) + start, 0)
        count += found
    return count, first
