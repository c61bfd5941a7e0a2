"""Run-time checks of a dataclass's field values against its type hints.

A dataclass does not check its field types; :func:`check_field_types` does, for the types
the config uses (literals, unions, tuples, dicts, paths, bool, int, float, str).
"""

from __future__ import annotations

import dataclasses
import types
import typing
from pathlib import Path
from typing import Annotated, Any, Literal, Union

from idsrl.errors import ConfigError


def _describe(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if origin is Annotated:
        return _describe(typing.get_args(tp)[0])
    if origin is Literal:
        return " or ".join(repr(a) for a in typing.get_args(tp))
    if origin in (Union, types.UnionType):
        return " or ".join(_describe(a) for a in typing.get_args(tp))
    if origin is tuple:
        return "a list of ints"
    if origin is dict:
        return "a JSON object"
    if tp is type(None):
        return "null"
    names = {Path: "a path", bool: "true or false", int: "an integer", float: "a number",
             str: "a string"}  # fmt: skip
    return names.get(tp, getattr(tp, "__name__", str(tp)))


def _matches(value: Any, tp: Any) -> bool:
    origin = typing.get_origin(tp)
    if origin is Annotated:
        return _matches(value, typing.get_args(tp)[0])
    if origin is Literal:
        return any(value == a and type(value) is type(a) for a in typing.get_args(tp))
    if origin in (Union, types.UnionType):
        return any(_matches(value, a) for a in typing.get_args(tp))
    if origin is tuple:
        return isinstance(value, (tuple, list)) and all(
            _matches(v, typing.get_args(tp)[0]) for v in value
        )
    if origin is dict:
        return isinstance(value, dict) and all(isinstance(k, str) for k in value)
    if tp is type(None):
        return value is None
    if tp is bool:
        return isinstance(value, bool)
    if tp is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if tp is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if tp is Path:
        return isinstance(value, (str, Path))
    return isinstance(value, tp)


def check_field_types(instance: Any) -> None:
    """Raise :class:`ConfigError` naming the first field of the dataclass ``instance`` whose
    value does not match its type hint."""
    cls = type(instance)
    hints = typing.get_type_hints(cls, include_extras=True)
    for f in dataclasses.fields(cls):
        value = getattr(instance, f.name)
        if not _matches(value, hints[f.name]):
            raise ConfigError(
                f"{f.name} must be {_describe(hints[f.name])}, got {value!r} "
                f"({type(value).__name__})"
            )
