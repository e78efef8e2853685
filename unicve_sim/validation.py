"""Type checks of config dataclasses from their annotations, so a bad value fails where it is given.

A NaN gain, a string where a number belongs or a float where a count belongs would otherwise pass a
frozen dataclass silently and surface later as a NaN action, a torch error or a MuJoCo abort, far from
the cause. ``check_fields(self)`` at the top of a config's ``__post_init__`` raises a ValueError naming
``Class.field`` and the value instead. It checks kinds (real, integer, bool, str, tuples of those,
``Literal`` choices, nested config dataclasses, ``X | None``) and that no real number is NaN; ranges
stay with each config.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import numbers
import types
import typing
from typing import Any

import numpy as np

_REAL = (numbers.Real, np.floating, np.integer)
_INT = (numbers.Integral, np.integer)
_BOOL = (bool, np.bool_)


@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    try:
        return typing.get_type_hints(cls)
    except Exception:  # noqa: BLE001 - an annotation that does not resolve at run time: check the rest
        out = {}
        for klass in reversed(cls.__mro__):
            mod = __import__(klass.__module__, fromlist=["_"]) if klass.__module__ != "builtins" else None
            for name, ann in getattr(klass, "__annotations__", {}).items():
                try:
                    out[name] = eval(ann, vars(mod)) if isinstance(ann, str) and mod else ann
                except Exception:  # noqa: BLE001
                    out.pop(name, None)
        return out


def _problem(value: Any, ann: Any) -> str | None:
    """Why ``value`` is not of kind ``ann`` (None: it is, or the kind is not one checked here)."""
    origin = typing.get_origin(ann)
    args = typing.get_args(ann)
    if ann is Any or ann is object:
        return None
    if origin in (typing.Union, types.UnionType):
        probs = [_problem(value, a) for a in args]
        if any(p is None for p in probs):
            return None
        return " or ".join(p for p in probs if p)
    if ann is type(None):
        return None if value is None else "must be None"
    if origin is typing.Literal:
        return None if value in args else f"must be one of {', '.join(map(repr, args))}"
    if ann is bool:
        return None if isinstance(value, _BOOL) else "must be True or False"
    if ann is int:
        return None if isinstance(value, _INT) and not isinstance(value, _BOOL) else "must be an integer"
    if ann is float:
        if not isinstance(value, _REAL) or isinstance(value, _BOOL):
            return "must be a real number"
        return "must not be NaN" if math.isnan(float(value)) else None
    if ann is str:
        return None if isinstance(value, str) else "must be a string"
    if isinstance(ann, type) and dataclasses.is_dataclass(ann):
        return None if isinstance(value, ann) else f"must be a {ann.__name__}"
    if ann is np.ndarray:  # what the array holds is the config's own check
        return None if isinstance(value, np.ndarray) else "must be an array"
    if ann is tuple:
        return None if isinstance(value, (tuple, list)) else "must be a tuple"
    if origin is tuple:
        if not isinstance(value, (tuple, list)):
            return "must be a tuple"
        if len(args) == 2 and args[1] is Ellipsis:
            kinds = [args[0]] * len(value)
        elif args == ((),):
            kinds = []
        else:
            if len(value) != len(args):
                return f"must have {len(args)} entries"
            kinds = list(args)
        for i, (v, a) in enumerate(zip(value, kinds)):
            p = _problem(v, a)
            if p:
                return f"entry {i} {p}"
        return None
    return None  # nested dataclasses, arrays, mappings, callables: their own checks


def check_fields(obj: Any) -> None:
    """Raise ValueError naming the first field of dataclass ``obj`` whose value is not of its annotated
    kind (or is NaN where a real number belongs)."""
    cls = type(obj)
    hints = _hints(cls)
    for f in dataclasses.fields(obj):
        if f.name not in hints:
            continue
        value = getattr(obj, f.name)
        p = _problem(value, hints[f.name])
        if p:
            raise ValueError(f"{cls.__name__}.{f.name} {p}, got {value!r}")


__all__ = ["check_fields"]
