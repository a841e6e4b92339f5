"""Locked dataclass configs and a small dataclass -> argparse bridge.

Every method has one dataclass config whose fields carry a one-line docstring
(the string literal right after the field, CleanRL style). :func:`add_dataclass_arguments`
turns the fields into typed ``--kebab-case`` options whose ``--help`` text is
that docstring; :func:`resolve_config` merges, in increasing priority, the
dataclass defaults, per-env defaults, a JSON config file and the options given
on the command line. Unknown keys anywhere are an error (robomimic-style
locked config), never a silently ignored default.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import functools
import inspect
import json
import textwrap
import types
import typing
from pathlib import Path
from typing import Any, Literal, get_args, get_origin

__all__ = ["ConfigError", "add_dataclass_arguments", "config_from_dict", "config_to_dict", "field_docs", "resolve_config"]


class ConfigError(ValueError):
    """A config has an unknown key or a value of the wrong type (message names it)."""


@functools.cache
def field_docs(cls: type) -> dict[str, str]:
    """``{field name: docstring}`` read from the string literal after each field in ``cls``'s source."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass):
            continue
        try:
            tree = ast.parse(textwrap.dedent(inspect.getsource(klass)))
        except (OSError, TypeError, SyntaxError):
            continue
        body = tree.body[0].body  # type: ignore[attr-defined]
        for node, nxt in zip(body, body[1:]):
            if (
                isinstance(node, ast.AnnAssign)
                and isinstance(node.target, ast.Name)
                and isinstance(nxt, ast.Expr)
                and isinstance(nxt.value, ast.Constant)
                and isinstance(nxt.value.value, str)
            ):
                docs[node.target.id] = " ".join(nxt.value.value.split())
    for f in dataclasses.fields(cls):
        if "help" in f.metadata:
            docs[f.name] = f.metadata["help"]
    return docs


def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _strip_optional(tp: Any) -> tuple[Any, bool]:
    origin = get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        if len(args) == 1 and len(get_args(tp)) == 2:
            return args[0], True
    return tp, False


def _coerce(name: str, tp: Any, value: Any) -> Any:
    """Check/convert a JSON-ish ``value`` to the field type ``tp`` (tuples from lists, ints to floats)."""
    base, optional = _strip_optional(tp)
    if value is None:
        if optional:
            return None
        raise ConfigError(f"config key {name!r} must not be null")
    origin = get_origin(base)
    if origin is Literal:
        if value not in get_args(base):
            raise ConfigError(f"config key {name!r} must be one of {list(get_args(base))}, got {value!r}")
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"config key {name!r} must be a list, got {value!r}")
        args = get_args(base)
        elem = args[0] if args and (len(args) == 2 and args[1] is Ellipsis) else None
        if elem is None and args and len(args) != len(value):
            raise ConfigError(f"config key {name!r} must have {len(args)} entries, got {value!r}")
        return tuple(_coerce(name, elem if elem is not None else args[i], v) for i, v in enumerate(value))
    if base is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"config key {name!r} must be true or false, got {value!r}")
        return value
    if base is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"config key {name!r} must be an integer, got {value!r}")
        return value
    if base is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"config key {name!r} must be a number, got {value!r}")
        return float(value)
    if base is str:
        if not isinstance(value, str):
            raise ConfigError(f"config key {name!r} must be a string, got {value!r}")
        return value
    return value


def config_from_dict(cls: type, data: dict[str, Any], base: Any | None = None) -> Any:
    """Build ``cls`` from ``data`` (over ``base`` or the defaults); unknown keys raise :class:`ConfigError`."""
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(f"unknown {cls.__name__} key(s) {unknown}; valid keys are {sorted(names)}")
    hints = _hints(cls)
    values = config_to_dict(base) if base is not None else {}
    values.update({k: _coerce(k, hints[k], v) for k, v in data.items()})
    return cls(**{k: _coerce(k, hints[k], v) for k, v in values.items()})


def config_to_dict(config: Any) -> dict[str, Any]:
    """The config as a JSON-serializable dict (tuples become lists)."""
    out = {}
    for f in dataclasses.fields(config):
        v = getattr(config, f.name)
        out[f.name] = list(v) if isinstance(v, tuple) else v
    return out


# ---------------------------------------------------------------- argparse bridge

_NOT_GIVEN = argparse.SUPPRESS


def _parse_none(conv):
    def parse(s: str):
        return None if s.lower() in ("none", "null") else conv(s)

    parse.__name__ = getattr(conv, "__name__", "value")
    return parse


def add_dataclass_arguments(parser: argparse.ArgumentParser, cls: type, skip: tuple[str, ...] = ()) -> None:
    """Add one ``--field-name`` option per field of ``cls`` (defaults are resolved later, see :func:`resolve_config`)."""
    docs = field_docs(cls)
    hints = _hints(cls)
    group = parser.add_argument_group(f"{cls.__name__} options", (cls.__doc__ or "").strip().splitlines()[0])
    for f in dataclasses.fields(cls):
        if f.name in skip:
            continue
        tp, optional = _strip_optional(hints[f.name])
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc]
        flag = "--" + f.name.replace("_", "-")
        help_text = f"{docs.get(f.name, '')} (default: {default!r})".replace("%", "%%")
        kw: dict[str, Any] = {"dest": f.name, "default": _NOT_GIVEN, "help": help_text}
        origin = get_origin(tp)
        if tp is bool:
            group.add_argument(flag, action=argparse.BooleanOptionalAction, **kw)
            continue
        if origin is Literal:
            kw["choices"] = list(get_args(tp))
            kw["type"] = type(get_args(tp)[0])
        elif origin is tuple:
            args = get_args(tp)
            elem = args[0] if args else str
            kw["nargs"] = "*" if (len(args) == 2 and args[1] is Ellipsis) else len(args)
            kw["type"] = elem
            kw["metavar"] = elem.__name__.upper()
        else:
            kw["type"] = _parse_none(tp) if optional else tp
            kw["metavar"] = getattr(tp, "__name__", "VALUE").upper()
        group.add_argument(flag, **kw)


def resolve_config(
    cls: type,
    args: argparse.Namespace,
    env_defaults: dict[str, Any] | None = None,
    config_file: str | Path | None = None,
) -> Any:
    """Defaults < ``env_defaults`` < JSON ``config_file`` < options given on the command line."""
    values: dict[str, Any] = dict(env_defaults or {})
    if config_file is not None:
        path = Path(config_file)
        try:
            data = json.loads(path.read_text())
        except FileNotFoundError:
            raise ConfigError(f"config file not found: {str(path)!r}") from None
        except json.JSONDecodeError as exc:
            raise ConfigError(f"{path}: not valid JSON ({exc})") from None
        if not isinstance(data, dict):
            raise ConfigError(f"{path}: a config file must hold a JSON object of {cls.__name__} keys")
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ConfigError(f"{path}: unknown {cls.__name__} key(s) {unknown}; valid keys are {sorted(names)}")
        values.update(data)
    for f in dataclasses.fields(cls):
        if hasattr(args, f.name):
            v = getattr(args, f.name)
            values[f.name] = list(v) if isinstance(v, tuple) else v
    return config_from_dict(cls, values)
