"""Pickles of navsim / nuPlan objects, read and written without either devkit installed.

Reading (`load_foreign`): a restricted unpickler. numpy arrays, paths and plain containers are
rebuilt as themselves; every other class the pickle names (navsim dataclasses, nuPlan's
`DetectionsTracks`, `Agent`, `OrientedBox`, `StateSE2`, enums, ...) becomes a `Foreign` record
of its module, class name, constructor arguments and state, so nothing outside this list is
ever imported or run. `field(obj, name)` reads a record's attribute whether the class kept it
in `__dict__` or in `__slots__` (nuPlan's `StateSE2`, `StateVector2D`, `TimePoint`).

Writing (`dump_foreign`, the C pickler): `Named(module, class, state)` pickles as
`copyreg._reconstructor(class, object, None)` with `state` set on it (what protocol 0/1 pickles
of plain and `__slots__` classes hold), `Call(module, class, args)` as the call `class(*args)`
(enums: `TrackedObjectType(0)`), so the devkits unpickle their own classes; while writing,
importable stand-ins of those classes exist in `sys.modules` (the pickler checks names).
`Foreign` records are written back the same way (their state as a plain dict).
"""

from __future__ import annotations

import copyreg
import io
import pickle
import sys
import threading
import types
from contextlib import contextmanager
from typing import Any

__all__ = ["Call", "Foreign", "Named", "dump_foreign", "field", "load_foreign"]

_REAL = {("builtins", n) for n in ("set", "frozenset", "complex", "slice", "range",
                                   "bytearray", "list", "dict", "tuple", "int", "float",
                                   "str", "bool", "bytes", "object")}
_REAL |= {("collections", "OrderedDict"), ("collections", "defaultdict"),
          ("pathlib", "PosixPath"), ("pathlib", "PurePosixPath"), ("pathlib", "Path"),
          ("copyreg", "_reconstructor"), ("_codecs", "encode")}
_NUMPY = ("numpy", "numpy.core.multiarray", "numpy._core.multiarray", "numpy.core.numeric",
          "numpy._core.numeric", "numpy.dtypes")


class Foreign:
    """An instance of a class this process does not import: `module`, `name` (class),
    `args` (constructor or call arguments) and `state` (what the pickle set on it)."""

    module = ""
    name = ""
    args: tuple = ()
    state: dict = {}  # replaced per instance by __setstate__

    def __new__(cls, *args, **kwargs):
        obj = object.__new__(cls)
        obj.args, obj.state = args, {}
        return obj

    def __init__(self, *args, **kwargs) -> None:  # a pickled call: state stays empty
        pass

    def __setstate__(self, state) -> None:
        if isinstance(state, tuple) and len(state) == 2:  # (__dict__ or None, __slots__)
            merged = dict(state[0] or {})
            merged.update(state[1] or {})
            state = merged
        self.state = dict(state) if isinstance(state, dict) else {"": state}

    def __repr__(self) -> str:
        return f"Foreign({self.module}.{self.name})"


def field(obj: Any, *names: str, default: Any = None) -> Any:
    """The first of `names` that `obj` (a `Foreign` record, a dict or an object) holds."""
    for name in names:
        if isinstance(obj, Foreign) and name in obj.state:
            return obj.state[name]
        if isinstance(obj, dict) and name in obj:
            return obj[name]
        if not isinstance(obj, (Foreign, dict)) and hasattr(obj, name):
            return getattr(obj, name)
    return default


class _Unpickler(pickle.Unpickler):
    _classes: dict = {}

    def find_class(self, module: str, name: str):
        if (module, name) in _REAL or module in _NUMPY or module.startswith("numpy."):
            return super().find_class(module, name)
        key = (module, name)
        if key not in self._classes:
            self._classes[key] = type(name, (Foreign,), {"module": module, "name": name})
        return self._classes[key]


def load_foreign(data: bytes) -> Any:
    """Unpickle `data` with foreign classes as `Foreign` records (see the module docstring)."""
    return _Unpickler(io.BytesIO(data)).load()


class Named:
    """Pickled as an instance of `module.name` whose attributes are `state`."""

    def __init__(self, module: str, name: str, state: dict) -> None:
        self.module, self.name, self.state = module, name, state


class Call:
    """Pickled as the call `module.name(*args)`."""

    def __init__(self, module: str, name: str, args: tuple) -> None:
        self.module, self.name, self.args = module, name, tuple(args)


_LOCK = threading.Lock()


@contextmanager
def _stand_ins(classes: set[tuple[str, str]]):
    """Importable stand-ins of `classes` while a pickle is written (the C pickler checks that a
    class it names by module and name is that object); removed afterwards."""
    added_modules, added_names, out = [], [], {}
    with _LOCK:
        try:
            for module, name in sorted(classes):
                parts = module.split(".")
                for i in range(1, len(parts) + 1):
                    prefix = ".".join(parts[:i])
                    if prefix not in sys.modules:
                        sys.modules[prefix] = types.ModuleType(prefix)
                        added_modules.append(prefix)
                holder = sys.modules[module]
                if not hasattr(holder, name):
                    cls = type(name, (), {"__module__": module, "__qualname__": name})
                    setattr(holder, name, cls)
                    added_names.append((holder, name))
                out[(module, name)] = getattr(holder, name)
            yield out
        finally:
            for holder, name in added_names:
                delattr(holder, name)
            for prefix in reversed(added_modules):
                sys.modules.pop(prefix, None)


def _named(obj, found: set) -> None:
    stack = [obj]
    while stack:
        item = stack.pop()
        if isinstance(item, (Named, Call)):
            found.add((item.module, item.name))
            stack.append(item.state if isinstance(item, Named) else item.args)
        elif isinstance(item, Foreign):  # a record read by `load_foreign`, written back
            found.add((item.module, item.name))
            stack.extend([item.state, item.args])
        elif isinstance(item, dict):
            stack.extend(item.values())
        elif isinstance(item, (list, tuple)):
            stack.extend(item)


def dump_foreign(obj: Any, protocol: int = 4) -> bytes:
    """Pickle `obj` with its `Named` / `Call` parts as the classes they name."""
    classes: set = set()
    _named(obj, classes)
    with _stand_ins(classes) as table:
        class _Pickler(pickle.Pickler):
            def reducer_override(self, item):
                if isinstance(item, Named):
                    cls = table[(item.module, item.name)]  # object.__new__(cls), then state
                    return copyreg._reconstructor, (cls, object, None), item.state
                if isinstance(item, Call):
                    return table[(item.module, item.name)], item.args
                if isinstance(item, Foreign):
                    cls = table[(item.module, item.name)]
                    if item.state:
                        return copyreg._reconstructor, (cls, object, None), item.state
                    return cls, item.args
                return NotImplemented

        buffer = io.BytesIO()
        _Pickler(buffer, protocol=protocol).dump(obj)
        return buffer.getvalue()
