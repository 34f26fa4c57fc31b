"""Typed dataclass trees: their fields by dotted path, values checked against the field's type, and a tree
rebuilt from its plain-dict form (``dataclasses.asdict``) exactly. Torch-free.

A value must have its field's type; an int is taken for a float and a list for a tuple (JSON has no
tuples), and nothing else is converted.
"""

from __future__ import annotations

import dataclasses
import functools
import types
import typing
from typing import Any, Union

__all__ = ["Path", "leaf_paths", "typed_value", "set_path", "from_dict"]

#: A field's place in a tree: the field names from the root down, e.g. ("rewards", "posture", "weight").
Path = tuple[str, ...]


@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _is_node(hint: Any) -> bool:
    return isinstance(hint, type) and dataclasses.is_dataclass(hint)


@functools.cache
def leaf_paths(cls: type) -> dict[Path, Any]:
    """Every non-dataclass field under the dataclass ``cls``, by path, with its type hint."""
    out = {}
    for f in dataclasses.fields(cls):
        hint = _hints(cls)[f.name]
        if _is_node(hint):
            out.update({(f.name, *p): h for p, h in leaf_paths(hint).items()})
        else:
            out[(f.name,)] = hint
    return out


def _hint_text(hint: Any) -> str:
    return hint.__name__ if isinstance(hint, type) else str(hint).replace("typing.", "")


def typed_value(value: Any, hint: Any, name: str) -> Any:
    """``value`` as a value of type ``hint`` (see the module docstring); ValueError naming ``name`` (the
    field), its type and the value otherwise."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (Union, types.UnionType):
        for option in args:
            try:
                return typed_value(value, option, name)
            except ValueError:
                continue  # the next option of the union
    elif hint is Any or (hint is type(None) and value is None):
        return value
    elif hint is float and isinstance(value, int | float) and not isinstance(value, bool):
        return float(value)
    elif hint in (bool, str) and isinstance(value, hint):
        return value
    elif hint is int and isinstance(value, int) and not isinstance(value, bool):
        return value
    elif origin is tuple and isinstance(value, tuple | list):
        items = args[:1] * len(value) if args[-1:] == (Ellipsis,) else args
        if len(items) == len(value):
            try:
                return tuple(typed_value(v, h, name) for v, h in zip(value, items, strict=True))
            except ValueError:
                pass  # an item of the wrong type: the error below names the whole field
    raise ValueError(f"env config field {name!r} must be {_hint_text(hint)}, got {value!r}")


def set_path(root: Any, path: Path, value: Any) -> None:
    """Set the field at ``path`` under ``root`` to ``value``, checked against the field's type."""
    node = root
    for part in path[:-1]:
        node = getattr(node, part)
    setattr(node, path[-1], typed_value(value, _hints(type(node))[path[-1]], ".".join(path)))


def from_dict(cls: type, data: dict, where: str = "") -> Any:
    """The ``cls`` tree that ``data`` (``dataclasses.asdict`` of one) describes: every value checked and
    set; a field ``data`` lacks keeps its default (a field added since it was written). ValueError on a
    key ``cls`` has no field for, naming it."""
    if not isinstance(data, dict):
        raise ValueError(f"env config section {where.rstrip('.') or cls.__name__!r} must be a dict, got "
                         f"{type(data).__name__}")
    hints, fields = _hints(cls), {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - fields)
    if unknown:
        raise ValueError(f"unknown env config field {where + unknown[0]!r} ({cls.__name__} has no such "
                         "field)")
    kwargs = {}
    for name, value in data.items():
        hint = hints[name]
        kwargs[name] = (from_dict(hint, value, f"{where}{name}.") if _is_node(hint)
                        else typed_value(value, hint, where + name))
    return cls(**kwargs)
