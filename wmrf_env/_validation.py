"""Boundary validation helpers: every error names the field, its value and the allowed range."""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Mapping
from typing import Any

import numpy as np


def check_finite(name: str, value: float) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a real number, got {value!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return v


def check_fields(obj: Any, *, finite: tuple[str, ...] = (), positive: tuple[str, ...] = ()) -> None:
    """Check the named attributes of ``obj``: real and finite, or also > 0."""
    for name in finite:
        check_finite(name, getattr(obj, name))
    for name in positive:
        check_positive(name, getattr(obj, name))


def check_positive(name: str, value: float) -> float:
    v = check_finite(name, value)
    if v <= 0.0:
        raise ValueError(f"{name} must be > 0, got {value!r}")
    return v


def check_nonnegative(name: str, value: float) -> float:
    v = check_finite(name, value)
    if v < 0.0:
        raise ValueError(f"{name} must be >= 0, got {value!r}")
    return v


def check_range(
    name: str, value: float, lo: float, hi: float, *, lo_open: bool = False, hi_open: bool = False
) -> float:
    v = check_finite(name, value)
    bad_lo = v <= lo if lo_open else v < lo
    bad_hi = v >= hi if hi_open else v > hi
    if bad_lo or bad_hi:
        lb = "(" if lo_open else "["
        rb = ")" if hi_open else "]"
        raise ValueError(f"{name} must be in {lb}{lo}, {hi}{rb}, got {value!r}")
    return v


def check_int(name: str, value: Any, lo: int, hi: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    v = int(value)
    if v < lo or (hi is not None and v > hi):
        rng = f"[{lo}, {hi}]" if hi is not None else f">= {lo}"
        raise ValueError(f"{name} must be an integer in {rng}, got {value!r}")
    return v


def check_pair(
    name: str,
    value: Any,
    lo: float = -math.inf,
    hi: float = math.inf,
    *,
    ordered: str = "<=",
) -> tuple[float, float]:
    """Two finite reals in ``[lo, hi]``; ``ordered`` ``"<="``, ``"<"`` or ``""`` (any order).

    A string, a mapping, a scalar or a sequence of another length is a ``ValueError`` that
    names ``name``, the value and what is allowed.
    """
    what = "a (low, high) pair" if ordered else "a pair"
    if isinstance(value, (str, bytes, Mapping)) or not hasattr(value, "__iter__"):
        raise ValueError(f"{name} must be {what} of numbers, got {value!r}")
    items = list(value)
    if len(items) != 2:
        raise ValueError(f"{name} must be {what} of numbers, got {len(items)} entries: {value!r}")
    out = []
    for i, x in enumerate(items):
        if isinstance(x, bool):
            raise ValueError(f"{name}[{i}] must be a real number, got {x!r}")
        v = check_finite(f"{name}[{i}]", x)
        if not lo <= v <= hi:
            raise ValueError(f"{name}[{i}] must be in [{lo}, {hi}], got {x!r}")
        out.append(v)
    a, b = out
    if (ordered == "<=" and a > b) or (ordered == "<" and a >= b):
        raise ValueError(f"{name} must satisfy low {ordered} high, got {value!r}")
    return a, b


def as_vector(name: str, value: Any, size: int) -> np.ndarray:
    """A finite float vector of exactly ``size`` entries (a scalar is not broadcast)."""
    arr = np.asarray(value, dtype=float)
    if arr.shape != (size,):
        raise ValueError(f"{name} must have shape ({size},), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()!r}")
    return arr


def as_spd_matrix(name: str, value: Any, size: int) -> np.ndarray:
    """A symmetric positive-definite matrix; a length-``size`` vector is taken as its diagonal."""
    arr = np.asarray(value, dtype=float)
    if arr.shape == (size,):
        arr = np.diag(arr)
    if arr.shape != (size, size):
        raise ValueError(
            f"{name} must have shape ({size}, {size}) or ({size},), got shape {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()!r}")
    if not np.allclose(arr, arr.T, rtol=1e-12, atol=1e-12):
        raise ValueError(f"{name} must be symmetric, got {arr.tolist()!r}")
    eig = np.linalg.eigvalsh(arr)
    if eig.min() <= 0.0:
        raise ValueError(
            f"{name} must be positive definite (all eigenvalues > 0), "
            f"got smallest eigenvalue {eig.min():.3g}"
        )
    return arr


class UnknownKeywordError(TypeError, ValueError):
    """An unknown keyword or config key.

    A ``TypeError``, as Python and Gymnasium raise for an unexpected keyword argument, and a
    ``ValueError``, as the package's other bad input.
    """


def _dataclass_of(tp: Any) -> type | None:
    """The dataclass that a field annotation names (``C`` or ``C | None``), else None."""
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        return tp
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        found = [
            a for a in typing.get_args(tp) if isinstance(a, type) and dataclasses.is_dataclass(a)
        ]
        if len(found) == 1:
            return found[0]
    return None


def from_mapping(cls: type, data: Mapping[str, Any], *, where: str | None = None) -> Any:
    """Build a dataclass from a mapping (a JSON object, ``--set`` values).

    Unknown keys are rejected by name; a field typed as a dataclass is built from a nested
    mapping the same way.
    """
    label = where or cls.__name__
    if not isinstance(data, Mapping):
        raise TypeError(f"{label} must be a mapping, got {type(data).__name__}")
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise UnknownKeywordError(
            f"{label} got an unexpected keyword argument {unknown[0]!r} "
            f"(unknown key(s) for {label}: {', '.join(unknown)}; "
            f"valid keys: {', '.join(sorted(names))})"
        )
    hints = typing.get_type_hints(cls)
    kw = dict(data)
    for name, value in kw.items():
        sub = _dataclass_of(hints.get(name))
        if sub is not None and isinstance(value, Mapping):
            kw[name] = from_mapping(sub, value, where=f"{label}.{name}")
    return cls(**kw)


def config_field(obj: Any, name: str, cls: type, *, where: str, optional: bool = True) -> None:
    """Build ``obj.name`` (a frozen dataclass's field) from a mapping, or check its type.

    A mapping becomes ``cls`` (:func:`from_mapping`, labelled ``where``); ``None`` passes
    when ``optional``; anything else that is not a ``cls`` is a ``TypeError`` naming it.
    """
    value = getattr(obj, name)
    if isinstance(value, Mapping):
        object.__setattr__(obj, name, from_mapping(cls, value, where=where))
    elif not (isinstance(value, cls) or (optional and value is None)):
        kinds = f"a {cls.__name__}, a mapping" + (" or None" if optional else "")
        raise TypeError(f"{name} must be {kinds}, got {value!r}")


def validate_seeds(seeds, where: str = "seeds") -> tuple[int, ...]:
    """A non-empty tuple of distinct integers >= 0, or ``ValueError`` naming the problem."""
    if isinstance(seeds, (str, bytes)) or not hasattr(seeds, "__iter__"):
        raise ValueError(f"{where}: seeds must be a list of integers, got {seeds!r}")
    out = []
    for s in seeds:
        if isinstance(s, bool) or not isinstance(s, int) and not hasattr(s, "__index__"):
            raise ValueError(f"{where}: seeds must be integers, got {s!r}")
        s = int(s)
        if s < 0 or s >= 2**63:
            raise ValueError(f"{where}: seeds must be in [0, 2**63), got {s}")
        out.append(s)
    if not out:
        raise ValueError(f"{where}: seeds must not be empty")
    dup = sorted({s for s in out if out.count(s) > 1})
    if dup:
        raise ValueError(f"{where}: seeds must be distinct, repeated: {dup}")
    return tuple(out)


def parse_seeds(text: str) -> list[int]:
    """``"a:b"`` (``range(a, b)``) or ``"a,b,c"``; ``ValueError`` on anything else or empty."""
    try:
        if ":" in text:
            a, b = (int(x) for x in text.split(":"))
            seeds = list(range(a, b))
        else:
            seeds = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise ValueError(f"seeds must be 'a:b' or 'a,b,c', got {text!r}") from None
    if not seeds:
        raise ValueError(f"seeds must not be empty, got {text!r}")
    return seeds
