"""Typed options: ``--option KEY=VALUE`` text and plain values checked against a dataclass's field types.

Task options (`rl_agents.tasks.base.TaskOptions` and each task's subclass) and `MAPPOConfig` are dataclasses
with annotated fields; `coerce` turns a value (the text of ``--option``, or a Python value from code or a
checkpoint) into the field's type, or raises `OptionError` naming the option, what it expects and what it got.

Field types understood: bool, int, float, str, ``Literal[...]`` choices, ``X | None``, ``tuple[int, ...]`` and
``dict[str, Any]``. Text for bool is true/false/yes/no/on/off/1/0; ``none``/``null`` is None where allowed.
"""

from __future__ import annotations

import ast
import dataclasses
import functools
import numbers
import types
import typing
from collections.abc import Iterable, Mapping, Sequence
from typing import Any, Literal, TypeVar, Union, get_args, get_origin

from frames.safe_input import did_you_mean
from rl_agents.errors import OptionError  # a ValueError the CLI prints as one line (exit 2); re-exported here

T = TypeVar("T")
_TRUE, _FALSE, _NONE = ("true", "yes", "on", "1"), ("false", "no", "off", "0"), ("none", "null")




def parse_pairs(pairs: Iterable[str] | None) -> dict[str, str]:
    """``["k=v", ...]`` -> ``{k: "v"}`` (values stay text until `coerce` knows their type); '-' in keys -> '_'."""
    out: dict[str, str] = {}
    for pair in pairs or ():
        key, sep, value = pair.partition("=")
        if not sep or not key.strip():
            raise OptionError(f"option {pair!r} is not key=value")
        out[key.strip().replace("-", "_")] = value.strip()
    return out


@functools.cache
def field_types(cls: type) -> dict[str, Any]:
    """The resolved annotation of every dataclass field of `cls` (string annotations evaluated)."""
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls)}


def field_names(cls: type) -> list[str]:
    return [f.name for f in dataclasses.fields(cls)]


def coerce(name: str, value: Any, tp: Any) -> Any:
    """`value` (text or a Python value) as type `tp`; `OptionError` naming option `name` if it is not one."""
    try:
        return _convert(value, tp)
    except _Mismatch:
        raise OptionError(f"option {name} must be {describe(tp)}, got {value!r}") from None


def describe(tp: Any) -> str:
    """What a value of type `tp` looks like, for error messages."""
    origin, args = get_origin(tp), get_args(tp)
    if origin in (Union, types.UnionType):
        return " or ".join("none" if a is type(None) else describe(a) for a in args)
    if origin is Literal:
        return "one of " + ", ".join(map(str, args))
    if origin is tuple:
        return "a tuple such as (64, 64)"
    return {bool: "true or false", int: "an integer", float: "a number", str: "text"}.get(
        tp, "a dict" if tp is dict or origin is dict else str(tp))


class _Mismatch(Exception):
    pass


def _convert(value: Any, tp: Any) -> Any:
    origin, args = get_origin(tp), get_args(tp)
    text = value.strip() if isinstance(value, str) else None
    if origin in (Union, types.UnionType):
        if type(None) in args and (value is None or (text is not None and text.lower() in _NONE)):
            return None
        for arm in (a for a in args if a is not type(None)):
            try:
                return _convert(value, arm)
            except _Mismatch:
                pass
        raise _Mismatch
    if origin is Literal:
        if (text if text is not None else value) in args:
            return text if text is not None else value
        raise _Mismatch
    if tp is bool:
        if isinstance(value, bool):
            return value
        if text is not None and text.lower() in _TRUE + _FALSE:
            return text.lower() in _TRUE
        raise _Mismatch
    if tp is int or tp is float:
        if text is not None:
            try:
                return tp(text)
            except ValueError:
                raise _Mismatch from None
        if isinstance(value, bool):
            raise _Mismatch
        if isinstance(value, numbers.Integral):
            return tp(int(value))
        if tp is float and isinstance(value, numbers.Real):
            return float(value)
        raise _Mismatch
    if tp is str:
        if text is None:
            raise _Mismatch
        return value
    if origin is tuple:
        items = _literal(text) if text is not None else value
        if isinstance(items, numbers.Integral) and not isinstance(items, bool):
            items = (items,)
        if not isinstance(items, Sequence) or isinstance(items, str):
            raise _Mismatch
        return tuple(_convert(v, args[0]) for v in items) if args and args[0] is not Any else tuple(items)
    if tp is dict or origin is dict:
        items = _literal(text) if text is not None else value
        if not isinstance(items, Mapping):
            raise _Mismatch
        return dict(items)
    if tp is Any:
        return _literal(text) if text is not None else value
    raise TypeError(f"field type {tp!r} is not supported by rl_agents.runtime.options")


def _literal(text: str) -> Any:
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError):
        return text


def coerce_all(cls: type, values: Mapping[str, Any], what: str) -> dict[str, Any]:
    """`values` with each coerced to the type of `cls`'s field of that name; an unknown name raises `OptionError`
    listing the valid ones (`what` says whose options they are, e.g. "task 'swap'")."""
    types_ = field_types(cls)
    unknown = sorted(set(values) - set(types_))
    if unknown:
        named = ", ".join(f"{name!r}{did_you_mean(name, types_)}" for name in unknown)
        raise OptionError(f"unknown option{'s' if len(unknown) > 1 else ''} {named} for "
                          f"{what}; valid options: {', '.join(types_)}")
    return {k: coerce(k, v, types_[k]) for k, v in values.items()}


def build(cls: type[T], values: Mapping[str, Any], what: str) -> T:
    """``cls(**values)`` with every value coerced to its field's type (`coerce_all`)."""
    return cls(**coerce_all(cls, values, what))
