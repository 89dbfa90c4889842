"""Checking what files and the command line hand the package: strict numbers
(`number`), and values parsed from TOML or JSON against a type (`check`, `check_table`),
each error naming the file, the key and what was expected.

A type is a Python annotation as the package's dataclasses write them (`int`,
`float`, `str`, `bool`, `float | None`, `tuple[float, float]`, `tuple[float, ...]`,
`list[str]`, `dict[str, float]`), or `Table`: a known set of keys, each with its
type. Everything is checked before anything is built from the values, so that a
value of the wrong shape is refused with its key named instead of failing later
inside the code that uses it."""

from __future__ import annotations

import math
import re
import types
import typing
from typing import Any

from ._errors import ParameterError

_NUMBER = re.compile(r"[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?")


def number(text: str, what: str | None = None, *, finite: bool = True) -> float:
    """`text` as a float, in the plain notation only (`1.5`, `-2e3`, `.5`): Python's
    `float` also reads `1_9` as 19 and `1,5` nowhere, which from a user are slips
    (19 m for 1.9 m). With `finite`, `inf` and `nan` are refused too, else taken.
    `what` names the value in the error ("Hs = '1_9': ...")."""
    s = text.strip()
    head = f"{what} = {text!r}" if what else repr(text)
    if _NUMBER.fullmatch(s):
        return float(s)
    if "_" in s and _NUMBER.fullmatch(s.replace("_", "")):
        raise ParameterError(f"{head}: write the number without '_' (e.g. {s.replace('_', '')})")
    if s.count(",") == 1 and _NUMBER.fullmatch(s.replace(",", ".")):
        raise ParameterError(f"{head}: use a point for the decimals (e.g. {s.replace(',', '.')})")
    if s.lower().lstrip("+-") in ("inf", "infinity", "nan"):
        if finite:
            raise ParameterError(f"{head} is not finite")
        return float(s)
    raise ParameterError(f"{head} is not a number")


class Table(typing.NamedTuple):
    """A table of known keys (`fields`: key -> type); `required` must be present."""

    fields: dict[str, Any]
    required: tuple[str, ...] = ()


def _describe(hint) -> str:
    if isinstance(hint, Table):
        return "a table"
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if hint is float:
        return "a number"
    if hint is int:
        return "an integer"
    if hint is str:
        return "a string"
    if hint is bool:
        return "true or false"
    if origin in (types.UnionType, typing.Union):
        return " or ".join(_describe(a) for a in args if a is not type(None))
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return f"a list of {_describe(args[0]).removeprefix('a ').removeprefix('an ')}s"
        return f"a list of {len(args)} {_describe(args[0]).removeprefix('a ').removeprefix('an ')}s"
    if origin is list:
        return f"a list of {_describe(args[0]).removeprefix('a ').removeprefix('an ')}s"
    if origin is dict:
        return "a table"
    return str(hint)


def check(value, hint, where: str) -> None:
    """`value` (from TOML or JSON) is of type `hint`, else a `ParameterError` naming
    `where` (e.g. "c.toml: search.span"), the value and what was expected. Numbers
    must be finite; `bool` is not an integer; a float annotation takes integers."""
    def bad():
        raise ParameterError(f"{where} = {value!r} must be {_describe(hint)}")

    if isinstance(hint, Table):
        check_table(value, hint, where)
        return
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (types.UnionType, typing.Union):
        options = [a for a in args if a is not type(None)]
        for a in options:
            try:
                check(value, a, where)
                return
            except ParameterError:
                continue
        bad()
    elif hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            bad()
        if not math.isfinite(value):
            raise ParameterError(f"{where} = {value!r} is not finite")
    elif hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            bad()
    elif hint is str:
        if not isinstance(value, str):
            bad()
    elif hint is bool:
        if not isinstance(value, bool):
            bad()
    elif origin in (tuple, list):
        if not isinstance(value, (list, tuple)):
            bad()
        if origin is tuple and not (len(args) == 2 and args[1] is Ellipsis):
            if len(value) != len(args):
                bad()
            for k, (v, a) in enumerate(zip(value, args)):
                check(v, a, f"{where}[{k}]")
        else:
            for k, v in enumerate(value):
                check(v, args[0], f"{where}[{k}]")
    elif origin is dict:
        if not isinstance(value, dict):
            bad()
        for k, v in value.items():
            check(k, args[0], f"{where}: key")
            check(v, args[1], f"{where}.{k}")
    else:  # pragma: no cover - a schema written with a type this checker does not know
        raise TypeError(f"check: unsupported type {hint!r} at {where}")


def check_table(doc, table: Table, where: str) -> None:
    """`doc` is a table with only `table`'s keys, its required ones present, each
    value of its type (`check`); `where` names the file (and the table within it)."""
    if not isinstance(doc, dict):
        raise ParameterError(f"{where} must be a table, got {doc!r}")
    unknown = sorted(set(doc) - set(table.fields))
    if unknown:
        raise ParameterError(f"{where}: unknown key(s) {unknown}; known: {sorted(table.fields)}")
    missing = [k for k in table.required if k not in doc]
    if missing:
        raise ParameterError(f"{where}: missing key(s) {missing}")
    for key, value in doc.items():
        check(value, table.fields[key], f"{where}.{key}" if not where.endswith(":") else f"{where} {key}")


def dataclass_table(cls) -> Table:
    """The `Table` of a dataclass's fields, typed by its annotations (`float | None`
    fields take a number: TOML has no null)."""
    hints = typing.get_type_hints(cls)
    return Table({f: hints[f] for f in cls.__dataclass_fields__})
