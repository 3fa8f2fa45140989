"""Our own objects as plain data, for a checkpoint: pickle's job, without running any code.

The tracker's 3D state (spatial.py, fusion.py, motion3d.py) is a tree of our own small classes,
dicts with tuple keys, sets, Counters and numpy arrays, and has no ``to_state`` of its own.
``to_data`` turns such a tree into builtins that MessagePack takes (each non-trivial value a
tagged list), and ``from_data`` builds it back. Unlike pickle, reading calls no constructor and
no method chosen by the file: a class is found only among those already imported from this
project's own packages (``services.``, ``shared.``), made with ``object.__new__`` and given its
attributes. A file naming anything else is refused with ``ObjectStateError``. Shared references
are not kept (each is written out once per place): the trees this is for have none.
"""

from __future__ import annotations

import sys
from collections import Counter, deque
from typing import Any

import numpy as np

ALLOWED_PACKAGES = ("services.", "shared.")
"""Classes are written and read back only from these packages' modules."""
MAX_DEPTH = 64


class ObjectStateError(ValueError):
    """A value that cannot be written, or data that names something it may not."""


def _class_name(cls: type) -> str:
    return f"{cls.__module__}:{cls.__qualname__}"


def _find_class(name: str) -> type:
    module_name, _, qualname = name.partition(":")
    if not module_name.startswith(ALLOWED_PACKAGES):
        raise ObjectStateError(f"class {name!r} is not one of ours")
    module = sys.modules.get(module_name)  # already imported: reading never imports anything
    obj: Any = module
    for part in qualname.split("."):
        obj = getattr(obj, part, None)
    if not isinstance(obj, type) or obj.__module__ != module_name:
        raise ObjectStateError(f"class {name!r} is not known here")
    return obj


def to_data(value: Any, depth: int = 0) -> Any:
    """``value`` as builtins: scalars as they are, anything else a list ``[tag, ...]``."""
    if depth > MAX_DEPTH:
        raise ObjectStateError("nested too deep")
    if value is None or isinstance(value, (bool, int, float, str, bytes)):
        return value
    d = depth + 1
    if isinstance(value, np.ndarray):
        return ["ndarray", value.dtype.str, list(value.shape), np.ascontiguousarray(value).tobytes()]
    if isinstance(value, np.generic):
        return to_data(value.item(), d)
    if isinstance(value, (list, tuple, set, frozenset, deque)):
        return [type(value).__name__, [to_data(v, d) for v in value]]
    if isinstance(value, dict):  # Counter and defaultdict included: their items are what counts
        tag = "Counter" if isinstance(value, Counter) else "dict"
        return [tag, [[to_data(k, d), to_data(v, d)] for k, v in value.items()]]
    cls = type(value)
    if not cls.__module__.startswith(ALLOWED_PACKAGES) or not hasattr(value, "__dict__"):
        raise ObjectStateError(f"cannot write a {_class_name(cls)}")
    return ["object", _class_name(cls), [[k, to_data(v, d)] for k, v in vars(value).items()]]


_SEQUENCES: dict[str, Any] = {"list": list, "tuple": tuple, "set": set, "frozenset": frozenset, "deque": deque}


def _ndarray(data: list) -> np.ndarray:
    dtype, shape, raw = data
    dt = np.dtype(dtype)
    if dt.hasobject:
        raise ObjectStateError("an object array")
    return np.frombuffer(raw, dt).reshape(shape).copy()


def from_data(data: Any, depth: int = 0) -> Any:
    """The value ``to_data`` wrote; ``ObjectStateError`` for anything it would not have written."""
    if depth > MAX_DEPTH:
        raise ObjectStateError("nested too deep")
    if not isinstance(data, list):
        if data is None or isinstance(data, (bool, int, float, str, bytes)):
            return data
        raise ObjectStateError(f"unexpected {type(data).__name__}")
    d = depth + 1
    try:
        tag, *rest = data
        if tag == "ndarray":
            return _ndarray(rest)
        if tag in _SEQUENCES:
            return _SEQUENCES[tag](from_data(v, d) for v in rest[0])
        if tag in ("dict", "Counter"):
            items = {from_data(k, d): from_data(v, d) for k, v in rest[0]}
            return Counter(items) if tag == "Counter" else items
        if tag == "object":
            cls = _find_class(rest[0])
            obj: Any = object.__new__(cls)
            vars(obj).update({str(k): from_data(v, d) for k, v in rest[1]})
            return obj
    except ObjectStateError:
        raise
    except (TypeError, ValueError, AttributeError) as exc:
        raise ObjectStateError(f"malformed {data[0] if data else 'value'!r}: {exc}") from None
    raise ObjectStateError(f"unknown tag {tag!r}")
