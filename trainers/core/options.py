"""Locked dataclass configs and a small dataclass -> argparse bridge.

Every method has one dataclass config whose fields carry a one-line docstring
(the string literal right after the field, CleanRL style). [`add_dataclass_arguments`][trainers.core.options.add_dataclass_arguments]
turns the fields into typed ``--kebab-case`` options whose ``--help`` text is
that docstring, grouped as the config's ``option_groups`` say; [`layered_config`][trainers.core.options.layered_config]
builds a config from three layers, each overriding the one before: the defaults (the
dataclass's, under the env's), a preset or a JSON config file, and the options given on
the command line. Unknown keys anywhere are an error (robomimic-style locked config),
never a silently ignored default.

A field declared with [`option`][trainers.core.options.option] carries its rules with it: a range
(``minimum``, ``above``, ``maximum``, ``below``), the allowed values of a list not known when the
code is written (``choices``), or how it shows on the command line (``positional``, ``metavar``,
``exclusive``). The range is written once, on the field: [`check_config`][trainers.core.options.check_config]
enforces it for a config made in Python, read from JSON or parsed from the command line alike, and
``--help`` shows the allowed values. Every ``pico-train`` command's options are such a dataclass
(training configs here and in ``trainers/methods/``, the other commands' in ``trainers/commands.py``).
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import functools
import inspect
import json
import math
import textwrap
import types
import typing
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, Literal, get_args, get_origin

__all__ = [
    "ConfigError",
    "add_dataclass_arguments",
    "check_choices",
    "check_config",
    "check_ranges",
    "config_from_dict",
    "config_to_dict",
    "field_docs",
    "flat_fields",
    "flat_value",
    "given_options",
    "option_groups",
    "layered_config",
    "option",
    "parse_options",
    "current_names",
    "read_config_file",
    "renamed_keys",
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


def option(
    default: Any = dataclasses.MISSING,
    *,
    default_factory: Any = dataclasses.MISSING,
    minimum: float | None = None,
    above: float | None = None,
    maximum: float | None = None,
    below: float | None = None,
    choices: Callable[[], Sequence[str]] | None = None,
    positional: bool = False,
    metavar: str | None = None,
    exclusive: str | None = None,
    cli: bool = True,
    help: str | None = None,
) -> Any:
    """A dataclass field with its rules declared once (its help stays the string literal after it).

    - ``minimum`` / ``above``: the value is ``>=`` / ``>`` this; ``maximum`` / ``below``: ``<=`` / ``<`` this. A
      number field must then be finite; a tuple field's entries are checked each; None passes where the field is
      optional. [`check_ranges`][trainers.core.options.check_ranges] enforces them.
    - ``choices``: a function returning the allowed values (a registry's names), for lists a ``Literal`` cannot
      spell; checked by [`check_choices`][trainers.core.options.check_choices] like a ``Literal``.
    - ``positional``: a positional command-line argument (a tuple field takes one or more); a field without a
      default is a required ``--option``.
    - ``metavar``: the placeholder in ``--help``; ``exclusive``: fields with the same key are mutually exclusive
      on the command line; ``cli=False``: not a command-line option (set by the command itself).
    - ``help``: the ``--help`` text where it is not a plain string literal after the field (an f-string).
    """
    meta = {
        k: v
        for k, v in {
            "minimum": minimum,
            "above": above,
            "maximum": maximum,
            "below": below,
            "choices": choices,
            "positional": positional or None,
            "metavar": metavar,
            "exclusive": exclusive,
            "cli": None if cli else False,
            "help": help,
        }.items()
        if v is not None
    }
    return dataclasses.field(default=default, default_factory=default_factory, metadata=meta)


def _rules(cls: type, name: str) -> dict[str, Any]:
    """The [`option`][trainers.core.options.option] rules of field ``name`` of ``cls``, merged along its bases: a
    subclass that only changes a field's default (``batch_size: int = 6``) keeps the range its base declared."""
    out: dict[str, Any] = {}
    for klass in reversed(cls.__mro__):
        f = vars(klass).get("__dataclass_fields__", {}).get(name)
        if f is not None:
            out.update(f.metadata)
    return out


def _fields_of(config: Any) -> list[tuple[str, Any, dict[str, Any]]]:
    """``[(name, type hint, rules)]`` of a dataclass instance's own fields (a composed config's parts check themselves)."""
    cls = type(config)
    hints = typing.get_type_hints(cls)
    return [(f.name, hints[f.name], _rules(cls, f.name)) for f in dataclasses.fields(config) if f.name in hints]


def _allowed(rules: Mapping[str, Any], tp: Any) -> tuple | None:
    if get_origin(tp) is Literal:
        return get_args(tp)
    if "choices" in rules:
        return tuple(rules["choices"]())
    return None


def check_choices(config: Any) -> None:
    """Every ``Literal`` field (or field with ``choices``) of the dataclass ``config`` holds one of its allowed values
    (None where the field is optional; each entry of a tuple field). The one check behind a config's choices:
    ``--help`` lists the same values, and a JSON config file is checked by the same rule. Raises
    [`ConfigError`][trainers.core.options.ConfigError] naming the option."""
    for name, hint, rules in _fields_of(config):
        tp, optional = _strip_optional(hint)
        each = get_origin(tp) is tuple
        allowed = _allowed(rules, get_args(tp)[0] if each and get_args(tp) else tp)
        value = getattr(config, name)
        if allowed is None or (optional and value is None):
            continue
        for v in value if each else (value,):
            if v not in allowed:
                raise ConfigError(f"--{name.replace('_', '-')} must be {_one_of(allowed)}, got {v!r}")


def _range_words(meta: Mapping[str, Any], integer: bool) -> str:
    """``'an integer >= 1'``, ``'a finite number > 0'``, ``'in [0, 1)'``: what a field's range allows."""
    low = ("[", meta["minimum"]) if "minimum" in meta else ("(", meta["above"]) if "above" in meta else None
    high = ("]", meta["maximum"]) if "maximum" in meta else (")", meta["below"]) if "below" in meta else None
    if low and high:
        return f"{'an integer ' if integer else ''}in {low[0]}{low[1]:g}, {high[1]:g}{high[0]}"
    kind = "an integer" if integer else "a finite number"
    if low:
        return f"{kind} {'>=' if low[0] == '[' else '>'} {low[1]:g}"
    return f"{kind} {'<=' if high[0] == ']' else '<'} {high[1]:g}"  # type: ignore[index]


def _in_range(v: Any, meta: Mapping[str, Any], integer: bool) -> bool:
    if isinstance(v, bool) or not isinstance(v, int if integer else (int, float)):
        return False
    if not math.isfinite(v):
        return False
    return not (
        ("minimum" in meta and v < meta["minimum"])
        or ("above" in meta and v <= meta["above"])
        or ("maximum" in meta and v > meta["maximum"])
        or ("below" in meta and v >= meta["below"])
    )


_RANGE_KEYS = ("minimum", "above", "maximum", "below")


def check_ranges(config: Any) -> None:
    """Every field of the dataclass ``config`` declared with a range ([`option`][trainers.core.options.option]) is
    in it: the one place a range rule is enforced. Raises [`ConfigError`][trainers.core.options.ConfigError] like
    ``--episodes must be an integer >= 1, got 0``."""
    for name, hint, rules in _fields_of(config):
        if not any(k in rules for k in _RANGE_KEYS):
            continue
        tp, optional = _strip_optional(hint)
        value = getattr(config, name)
        if value is None and optional:
            continue
        each = get_origin(tp) is tuple
        elem = get_args(tp)[0] if each else tp
        integer = elem is int
        for v in value if each else (value,):
            if not _in_range(v, rules, integer):
                words = _range_words(rules, integer) + (" each" if each else " (or none)" if optional else "")
                raise ConfigError(f"--{name.replace('_', '-')} must be {words}, got {v!r}")


def check_config(config: Any) -> None:
    """The declared rules of a config: its choices ([`check_choices`][trainers.core.options.check_choices]) and
    ranges ([`check_ranges`][trainers.core.options.check_ranges]); a config class calls it in ``__post_init__``."""
    check_choices(config)
    check_ranges(config)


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


def renamed_keys(cls: type) -> dict[str, str]:
    """``{old name: current name}`` of the fields ``cls`` (or a base, or a part) renamed since files were written
    with them: each config declares its own as ``renamed_keys`` (``PicoConfig``: ``new_primitives`` ->
    ``gap_primitives``). The one table behind reading old files (JSON configs, checkpoints, recorded results)."""
    out: dict[str, str] = {}
    for klass in [*reversed(cls.__mro__), *_parts(cls).values()]:
        out.update(vars(klass).get("renamed_keys", {}))
    return out


def current_names(cls: type, data: Mapping[str, Any]) -> dict[str, Any]:
    """``data`` with the keys of renamed fields ([`renamed_keys`][trainers.core.options.renamed_keys]) under their
    current names; an old and a new name of one field both given is a [`ConfigError`][trainers.core.options.ConfigError]."""
    renamed = renamed_keys(cls)
    out = {}
    for k, v in data.items():
        new = renamed.get(k, k)
        if new in out or (new != k and new in data):
            raise ConfigError(f"{k!r} is the old name of {new!r}: give one of them")
        out[new] = v
    return out


def config_from_dict(cls: type, data: dict[str, Any], base: Any | None = None) -> Any:
    """Build ``cls`` from ``data`` (over ``base`` or the defaults); unknown keys raise [`ConfigError`][trainers.core.options.ConfigError]. A composed
    config (``flat_parts``) takes its parts' keys flat, beside its own. A field's old name
    ([`renamed_keys`][trainers.core.options.renamed_keys]) is read as its current one."""
    data = current_names(cls, data)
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
    """Add one ``--field-name`` option per field of ``cls`` (a positional argument where the field says so),
    grouped by [`option_groups`][trainers.core.options.option_groups]. Defaults are resolved later
    ([`layered_config`][trainers.core.options.layered_config], [`parse_options`][trainers.core.options.parse_options]):
    an option not given is left out of the parsed namespace."""
    docs = field_docs(cls)
    hints = _hints(cls)
    owner = {f.name: part for part in [cls, *_parts(cls).values()] for f in flat_fields(part)}
    rules = {name: _rules(klass, name) for name, klass in owner.items()}
    fields = {f.name: f for f in flat_fields(cls) if rules[f.name].get("cli", True) and f.name not in skip}
    exclusive: dict[tuple[int, str], Any] = {}
    for f in fields.values():
        if rules[f.name].get("positional"):
            _add_field(parser, f, hints[f.name], docs.get(f.name, ""), rules[f.name])
    for title, names in option_groups(cls).items():
        group = None
        for name in names:
            f = fields.get(name)
            if f is None or rules[name].get("positional"):
                continue
            group = group or (parser if title == "options" else parser.add_argument_group(title))
            where = group
            if "exclusive" in rules[name]:
                key = (id(group), rules[name]["exclusive"])
                if key not in exclusive:
                    exclusive[key] = group.add_mutually_exclusive_group()
                where = exclusive[key]
            _add_field(where, f, hints[name], docs.get(name, ""), rules[name])


def _metavar(rules: Mapping[str, Any], elem: Any) -> str:
    allowed = _allowed(rules, elem)
    if "metavar" in rules:
        return rules["metavar"]
    if allowed is not None:  # the allowed values shown in --help; checked with the config's other rules
        return "{" + ",".join(str(v) for v in allowed) + "}"
    return getattr(elem, "__name__", "VALUE").upper()


def _add_field(group, f: dataclasses.Field, hint: Any, doc: str, rules: Mapping[str, Any]) -> None:
    tp, optional = _strip_optional(hint)
    required = f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
    default = None if required else f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc]
    positional = bool(rules.get("positional"))
    checked = get_args(tp)[0] if get_origin(tp) is tuple else tp  # the type a range applies to (a tuple's entries)
    notes = [_range_words(rules, checked is int)] if any(k in rules for k in _RANGE_KEYS) else []
    if not (required or positional or "default" in doc):  # a help that says its default itself keeps its words
        notes.append(f"default: {default!r}")
    shown = f" ({'; '.join(notes)})" if notes else ""
    kw: dict[str, Any] = {"default": _NOT_GIVEN, "help": f"{doc}{shown}".replace("%", "%%")}
    if not positional:
        kw["dest"] = f.name
        if required:
            kw["required"] = True
    name = f.name if positional else "--" + f.name.replace("_", "-")
    origin = get_origin(tp)
    if origin in (typing.Union, types.UnionType):  # e.g. float | str | None: the text, read by the config's own check
        optional = type(None) in get_args(tp)
        tp = origin = str
    if tp is bool:
        group.add_argument(name, action=argparse.BooleanOptionalAction, **kw)
        return
    elem = tp
    if origin is tuple:
        args = get_args(tp)
        elem = args[0] if args else str
        variable = not args or (len(args) == 2 and args[1] is Ellipsis)
        kw["nargs"] = ("*" if default == () else "+") if variable else len(args)
        kw["type"] = elem
    else:
        kw["type"] = _parse_none(tp) if optional else tp
    if get_origin(elem) is Literal:
        kw["type"] = type(get_args(elem)[0])
    if not positional or "metavar" in rules or _allowed(rules, elem) is not None:  # a positional shows its name
        kw["metavar"] = _metavar(rules, elem)
    group.add_argument(name, **kw)


def parse_options(cls: type, args: argparse.Namespace, **given: Any) -> Any:
    """The ``cls`` config of a command line parsed with [`add_dataclass_arguments`][trainers.core.options.add_dataclass_arguments]:
    the options given (and ``given``) over the dataclass's defaults, checked as any config (types, choices, ranges)."""
    return config_from_dict(cls, {**given_options(cls, args), **given})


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
    try:
        data = current_names(cls, data)
    except ConfigError as exc:
        raise ConfigError(f"--config: {path}: {exc}") from None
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
