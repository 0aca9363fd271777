"""TOML table -> frozen dataclass, with errors that name the file, the key and what was expected.

Every tunable is a dataclass field with a default in code; a board or scenario file may
override it. An unknown key, a wrong type, a missing required key or a value outside its
range is a ConfigError: nothing the user wrote wrongly is silently defaulted.

    @dataclass(frozen=True)
    class Wheels:
        radius_m: float = setting(0.05, gt=0)
"""
from __future__ import annotations

import dataclasses
import math
import types
import typing
from typing import Any, Literal, get_args, get_origin, get_type_hints

from hal.errors import ConfigError

_MISSING = dataclasses.MISSING


def setting(default: Any = _MISSING, *, gt: float | None = None, ge: float | None = None,
            lt: float | None = None, le: float | None = None, doc: str = "") -> Any:
    """A dataclass field with an optional numeric range (for ints, floats and their tuples)."""
    meta = {"gt": gt, "ge": ge, "lt": lt, "le": le, "doc": doc}
    if isinstance(default, (list, dict, set)):
        raise TypeError("use a tuple default, settings are immutable")
    if default is _MISSING:
        return dataclasses.field(metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def required(*, gt: float | None = None, ge: float | None = None, lt: float | None = None,
             le: float | None = None, doc: str = "") -> Any:
    return setting(_MISSING, gt=gt, ge=ge, lt=lt, le=le, doc=doc)


def _type_name(tp: Any) -> str:
    origin = get_origin(tp)
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in get_args(tp))
    if origin in (typing.Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        return " or ".join(_type_name(a) for a in args)
    if origin is tuple:
        args = get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return f"an array of {_type_name(args[0])}"
        return f"an array of {len(args)} values ({', '.join(_type_name(a) for a in args)})"
    if dataclasses.is_dataclass(tp):
        return "a table"
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string"}.get(
        tp, getattr(tp, "__name__", str(tp)))


def _range_text(meta: dict) -> str:
    parts = []
    for key, sym in (("gt", ">"), ("ge", ">="), ("lt", "<"), ("le", "<=")):
        if meta.get(key) is not None:
            parts.append(f"{sym} {meta[key]}")
    return " and ".join(parts)


def _check_range(value: float, meta: dict) -> bool:
    if isinstance(value, float) and not math.isfinite(value):
        return False
    if meta.get("gt") is not None and not value > meta["gt"]:
        return False
    if meta.get("ge") is not None and not value >= meta["ge"]:
        return False
    if meta.get("lt") is not None and not value < meta["lt"]:
        return False
    if meta.get("le") is not None and not value <= meta["le"]:
        return False
    return True


def convert(tp: Any, value: Any, file: str, key: str, meta: dict | None = None) -> Any:
    """Check and convert one value to type tp; raise ConfigError naming file and key."""
    meta = meta or {}
    origin = get_origin(tp)

    def fail(extra: str = "") -> typing.NoReturn:
        expected = _type_name(tp)
        rng = _range_text(meta)
        if rng:
            expected += f" {rng}"
        raise ConfigError(file, key, f"expected {expected}{extra}, got {value!r}")

    if origin is Literal:
        if value in get_args(tp) and type(value) in {type(a) for a in get_args(tp)}:
            return value
        fail()
    if origin in (typing.Union, types.UnionType):
        args = get_args(tp)
        if value is None and type(None) in args:
            return None
        for arg in args:
            if arg is type(None):
                continue
            try:
                return convert(arg, value, file, key, meta)
            except ConfigError:
                continue
        fail()
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            fail()
        args = get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(convert(args[0], v, file, f"{key}[{i}]", meta) for i, v in enumerate(value))
        if len(value) != len(args):
            fail(f" (exactly {len(args)} values)")
        return tuple(convert(a, v, file, f"{key}[{i}]", meta) for i, (a, v) in enumerate(zip(args, value)))
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            fail()
        return from_dict(tp, value, file, key)
    if tp is bool:
        if isinstance(value, bool):
            return value
        fail()
    if tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            if not _check_range(value, meta):
                fail()
            return value
        fail()
    if tp is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            value = float(value)
            if not _check_range(value, meta):
                fail()
            return value
        fail()
    if tp is str:
        if isinstance(value, str):
            return value
        fail()
    if tp is Any:
        return value
    raise TypeError(f"schema: unsupported type {tp!r} for {key}")


def from_dict(cls: type, data: dict, file: str, where: str = "") -> Any:
    """Build dataclass cls from a TOML table. `where` is the dotted key prefix for messages."""
    prefix = f"{where}." if where else ""
    if not isinstance(data, dict):
        raise ConfigError(file, where or "(top)", f"expected a table, got {data!r}")
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        known = ", ".join(sorted(fields)) or "(none)"
        raise ConfigError(file, prefix + unknown[0], f"unknown key; known keys here: {known}")
    kwargs = {}
    for name, f in fields.items():
        if name in data:
            kwargs[name] = convert(hints[name], data[name], file, prefix + name, dict(f.metadata))
        elif f.default is _MISSING and f.default_factory is _MISSING:
            raise ConfigError(file, prefix + name, f"missing required key ({_type_name(hints[name])})")
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except ValueError as exc:  # a __post_init__ cross-field check
        raise ConfigError(file, where or "(top)", str(exc)) from None


def describe(cls: type) -> list[tuple[str, str, Any, str]]:
    """(key, type, default, doc) for every field: for docs and `robotapp check`."""
    hints = get_type_hints(cls)
    rows = []
    for f in dataclasses.fields(cls):
        default = f.default if f.default is not _MISSING else "(required)"
        rows.append((f.name, _type_name(hints[f.name]), default, f.metadata.get("doc", "")))
    return rows
