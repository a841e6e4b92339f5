"""Locked dataclass configs and a small dataclass -> argparse bridge.

Every method has one dataclass config whose fields carry a one-line docstring
(the string literal right after the field, CleanRL style). [`add_dataclass_arguments`][trainers.core.options.add_dataclass_arguments]
turns the fields into typed ``--kebab-case`` options whose ``--help`` text is
that docstring, grouped as the config's ``option_groups`` say; [`layered_config`][trainers.core.options.layered_config]
builds a config from three layers, each overriding the one before: the defaults (the
dataclass's, under the env's), a preset or a JSON config file, and the options given on
the command line. Unknown keys anywhere are an error (robomimic-style locked config),
never a silently ignored default.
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
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal, get_args, get_origin

__all__ = [
    "ConfigError",
    "add_dataclass_arguments",
    "check_choices",
    "config_from_dict",
    "config_to_dict",
    "field_docs",
    "flat_fields",
    "flat_value",
    "given_options",
    "option_groups",
    "layered_config",
    "read_config_file",
]


class ConfigError(ValueError):
    """A config has an unknown key or a value of the wrong type (message names it)."""


@functools.cache
def field_docs(cls: type) -> dict[str, str]:
    """``{field name: docstring}`` read from the string literal after each field in ``cls``'s source."""
    docs: dict[str, str] = {}
    for part in _parts(cls).values():
        docs.update(field_docs(part))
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
    for f in flat_fields(cls):
        if "help" in f.metadata:
            docs[f.name] = f.metadata["help"]
    return docs


def _parts(cls: type) -> dict[str, type]:
    """A composed config's nested configs, ``{field: config class}`` (its ``flat_parts``): their fields are the
    composed config's own on the command line and in JSON (one flat namespace)."""
    return dict(vars(cls).get("flat_parts", {})) if isinstance(cls, type) else _parts(type(cls))


def flat_fields(cls: type) -> list[dataclasses.Field]:
    """The fields a config shows on the command line and in JSON: a nested part's fields, then its own."""
    parts = _parts(cls)
    out = [f for part in parts.values() for f in flat_fields(part)]
    return out + [f for f in dataclasses.fields(cls) if f.name not in parts]


def _hints(cls: type) -> dict[str, Any]:
    hints = {}
    for part in _parts(cls).values():
        hints.update(_hints(part))
    return {**hints, **typing.get_type_hints(cls)}


def _strip_optional(tp: Any) -> tuple[Any, bool]:
    origin = get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        if len(args) == 1 and len(get_args(tp)) == 2:
            return args[0], True
    return tp, False


def _one_of(values: tuple) -> str:
    """``'a', 'b' or 'c'``"""
    quoted = [repr(v) for v in values]
    return quoted[0] if len(quoted) == 1 else f"{', '.join(quoted[:-1])} or {quoted[-1]}"


def check_choices(config: Any) -> None:
    """Every ``Literal`` field of the dataclass ``config`` holds one of its allowed values (None where the field is
    optional). The one check behind a config's choices: ``--help`` lists the same values (``choices``), and a JSON
    config file is checked by the same rule. Raises [`ConfigError`][trainers.core.options.ConfigError] naming the option."""
    for name, hint in typing.get_type_hints(type(config)).items():
        tp, optional = _strip_optional(hint)
        if get_origin(tp) is not Literal or not hasattr(config, name):
            continue
        value = getattr(config, name)
        if not (value in get_args(tp) or (optional and value is None)):
            raise ConfigError(f"--{name.replace('_', '-')} must be {_one_of(get_args(tp))}, got {value!r}")


def _coerce(name: str, tp: Any, value: Any) -> Any:
    """Check/convert a JSON-ish ``value`` to the field type ``tp`` (tuples from lists, ints to floats)."""
    base, optional = _strip_optional(tp)
    option = "--" + name.replace("_", "-")
    if value is None:
        if optional:
            return None
        raise ConfigError(f"{option} must not be null")
    origin = get_origin(base)
    if origin is Literal:
        if value not in get_args(base):
            raise ConfigError(f"{option} must be {_one_of(get_args(base))}, got {value!r}")
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{option} must be a list, got {value!r}")
        args = get_args(base)
        elem = args[0] if args and (len(args) == 2 and args[1] is Ellipsis) else None
        if elem is None and args and len(args) != len(value):
            raise ConfigError(f"{option} must have {len(args)} entries, got {value!r}")
        return tuple(_coerce(name, elem if elem is not None else args[i], v) for i, v in enumerate(value))
    if base is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{option} must be true or false, got {value!r}")
        return value
    if base is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{option} must be an integer, got {value!r}")
        return value
    if base is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{option} must be a number, got {value!r}")
        return float(value)
    if base is str:
        if not isinstance(value, str):
            raise ConfigError(f"{option} must be a string, got {value!r}")
        return value
    return value


def config_from_dict(cls: type, data: dict[str, Any], base: Any | None = None) -> Any:
    """Build ``cls`` from ``data`` (over ``base`` or the defaults); unknown keys raise [`ConfigError`][trainers.core.options.ConfigError]. A composed
    config (``flat_parts``) takes its parts' keys flat, beside its own."""
    names = {f.name for f in flat_fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(f"unknown {cls.__name__} key(s) {unknown}; valid keys are {sorted(names)}")
    hints = _hints(cls)
    values = config_to_dict(base) if base is not None else {}
    values.update({k: _coerce(k, hints[k], v) for k, v in data.items()})
    nested, taken = {}, set()
    for field, part in _parts(cls).items():
        own = {f.name for f in flat_fields(part)}
        part_defaults = dict(vars(cls).get("part_defaults", {}).get(field, {}))
        nested[field] = config_from_dict(part, {**part_defaults, **{k: v for k, v in values.items() if k in own}})
        taken |= own
    rest = {k: _coerce(k, hints[k], v) for k, v in values.items() if k not in taken}
    return cls(**nested, **rest)


def config_to_dict(config: Any) -> dict[str, Any]:
    """The config as a flat JSON-serializable dict (tuples become lists; a composed config's parts flattened)."""
    out = {}
    parts = _parts(config)
    for f in dataclasses.fields(config):
        v = getattr(config, f.name)
        if f.name in parts:
            out.update(config_to_dict(v))
        else:
            out[f.name] = list(v) if isinstance(v, tuple) else v
    return out


# ---------------------------------------------------------------- argparse bridge

_NOT_GIVEN = argparse.SUPPRESS


def _parse_none(conv):
    def parse(s: str):
        return None if s.lower() in ("none", "null") else conv(s)

    parse.__name__ = getattr(conv, "__name__", "value")
    return parse


def option_groups(cls: type) -> dict[str, tuple[str, ...]]:
    """``{group title: field names}`` for ``--help``: the config's ``option_groups`` (merged along its bases, the
    class's own first), fields in no group last, under the class's name."""
    groups: dict[str, list[str]] = {}
    for klass in [*cls.__mro__, *(k for part in _parts(cls).values() for k in part.__mro__)]:
        for title, names in vars(klass).get("option_groups", {}).items():
            groups.setdefault(title, [])
            groups[title] += [n for n in names if all(n not in g for g in groups.values())]
    fields = [f.name for f in flat_fields(cls)]
    rest = [n for n in fields if all(n not in g for g in groups.values())]
    out = {title: tuple(n for n in names if n in fields) for title, names in groups.items()}
    if rest:
        out[f"other {cls.__name__} options"] = tuple(rest)
    return {t: n for t, n in out.items() if n}


def add_dataclass_arguments(parser: argparse.ArgumentParser, cls: type, skip: tuple[str, ...] = ()) -> None:
    """Add one ``--field-name`` option per field of ``cls``, grouped by [`option_groups`][trainers.core.options.option_groups] (defaults are resolved
    later, see [`layered_config`][trainers.core.options.layered_config])."""
    docs = field_docs(cls)
    hints = _hints(cls)
    fields = {f.name: f for f in flat_fields(cls)}
    for title, names in option_groups(cls).items():
        group = parser.add_argument_group(title)
        for name in names:
            if name not in skip:
                _add_field(group, fields[name], hints[name], docs.get(name, ""))


def _add_field(group, f: dataclasses.Field, hint: Any, doc: str) -> None:
    tp, optional = _strip_optional(hint)
    default = f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc]
    flag = "--" + f.name.replace("_", "-")
    kw: dict[str, Any] = {
        "dest": f.name,
        "default": _NOT_GIVEN,
        "help": f"{doc} (default: {default!r})".replace("%", "%%"),
    }
    origin = get_origin(tp)
    if tp is bool:
        group.add_argument(flag, action=argparse.BooleanOptionalAction, **kw)
        return
    if origin is Literal:  # the allowed values shown in --help; checked with the config's other rules (check_choices)
        kw["metavar"] = "{" + ",".join(str(v) for v in get_args(tp)) + "}"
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


def read_config_file(cls: type, path: str | Path) -> dict[str, Any]:
    """The settings of a JSON config file (an object of ``cls`` field names); a missing file, bad JSON or an unknown key is a
    [`ConfigError`][trainers.core.options.ConfigError] naming the file."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"--config: config file not found: {str(path)!r}") from None
    except json.JSONDecodeError as exc:
        raise ConfigError(f"--config: {path}: not valid JSON ({exc})") from None
    if not isinstance(data, dict):
        raise ConfigError(f"--config: {path}: a config file must hold a JSON object of {cls.__name__} keys")
    names = {f.name for f in flat_fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(f"--config: {path}: unknown {cls.__name__} key(s) {unknown}; valid keys are {sorted(names)}")
    return data


def given_options(cls: type, args: argparse.Namespace) -> dict[str, Any]:
    """The ``cls`` fields set on the command line
    ([`add_dataclass_arguments`][trainers.core.options.add_dataclass_arguments] leaves the others out of ``args``)."""
    out = {}
    for f in flat_fields(cls):
        if hasattr(args, f.name):
            v = getattr(args, f.name)
            out[f.name] = list(v) if isinstance(v, tuple) else v
    return out


def layered_config(
    cls: type,
    defaults: Mapping[str, Any],
    settings: Mapping[str, Any],
    options: Mapping[str, Any],
    fixed: Mapping[str, Any] | None = None,
) -> Any:
    """A config from its three layers, each overriding the one before:

    1. ``defaults``: the dataclass's own, under the env's (its task spec's training defaults);
    2. ``settings``: a preset's or a JSON file's (``--preset`` or ``--config``: one of them);
    3. ``options``: those given on the command line.

    ``fixed`` are the fields a method variant is defined by (``taco-mlp``: ``network="mlp"``): they hold whatever
    the layers say, and a layer that sets one otherwise is a [`ConfigError`][trainers.core.options.ConfigError].
    """
    fixed = dict(fixed or {})
    for layer, what in ((settings, "the preset or config file"), (options, "the command line")):
        clash = sorted(k for k in fixed if k in layer and _plain(layer[k]) != _plain(fixed[k]))
        if clash:
            raise ConfigError(
                f"--{clash[0].replace('_', '-')}: this method fixes "
                + ", ".join(f"{k}={fixed[k]!r}" for k in clash)
                + f" ({what} sets it otherwise); drop it or pick another method"
            )
    return config_from_dict(cls, {**defaults, **settings, **options, **fixed})


def flat_value(config: Any, name: str) -> Any:
    """Field ``name`` of ``config`` by its flat name (in a composed config, the part that holds it)."""
    for field, part in _parts(config).items():
        if name in {f.name for f in flat_fields(part)}:
            return flat_value(getattr(config, field), name)
    return getattr(config, name)


def _plain(v: Any) -> Any:
    return list(v) if isinstance(v, tuple) else v
