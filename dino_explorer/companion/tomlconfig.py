"""The one typed TOML loader: frozen dataclasses built from parsed TOML tables, with bounds.

Used by the daemon's configuration (:mod:`dino_explorer.companion.config`) and the simulator's scenarios
(``dino_explorer/sim/world/scenario.py``). The dataclass is the schema:

- field types: ``bool``, ``int``, ``float`` (an integer is accepted), ``str``, ``Literal[...]``
  (the valid choices), ``tuple[T, ...]`` (a list of ``T``), ``tuple[float, float]`` (a
  ``[min, max]`` range: min <= max) and a nested dataclass (a sub-table);
- ``metadata={"range": (lo, hi)}`` (see :func:`rng`) bounds a number, or each number of a
  tuple; ``None`` leaves that side open; NaN and inf are always rejected;
- a field without a default is required; ``metadata={"internal": True}`` is not read from TOML;
- ``__post_init__`` may raise ``ValueError`` for checks across fields.

Every problem is one :class:`~dino_explorer.companion.errors.UserError` line naming the file, the key, the
value and what is valid. Environment overrides (``<PREFIX><TABLE>_<KEY>``, upper case) are
parsed as the field's type and checked like file values; :func:`check_env` makes a variable
with the prefix that names no key an error.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import typing
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal, TypeVar

from dino_explorer.companion.errors import UserError

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

KeyPath = tuple[str, ...]
T = TypeVar("T", bound="DataclassInstance")


INTERNAL: dict[str, Any] = {"internal": True}  # field metadata: not a key (set by the code, not from TOML)


def rng(lo: float | None, hi: float | None) -> dict[str, Any]:
    """Field metadata: the closed range ``[lo, hi]`` (``None``: unbounded on that side)."""
    return {"range": (lo, hi)}


@dataclass(frozen=True)
class Where:
    """How a key path reads in messages: ``file [section].key`` or ``file: table.sub.key``."""

    source: str
    style: Literal["section", "dotted"] = "dotted"

    def __call__(self, path: KeyPath) -> str:
        if self.style == "section" and path:
            return f"{self.source} [{path[0]}]" + "".join(f".{k}" for k in path[1:])
        return f"{self.source}: {'.'.join(path) or '<top level>'}"

    def unknown(self, path: KeyPath, key: str) -> str:
        """``key`` found in the table at ``path``: the table's section, or the whole dotted key."""
        if self.style == "section" and path:
            return f"{self(path)}: unknown key {key!r}"
        return f"{self.source}: unknown key {'.'.join((*path, key))!r}"


def _choices(tp: Any) -> str:
    return "one of " + ", ".join(repr(a) for a in typing.get_args(tp))


def _is_pair(tp: Any) -> bool:
    return typing.get_origin(tp) is tuple and typing.get_args(tp) == (float, float)


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _coerce(value: Any, tp: Any, where: str) -> Any:
    """``value`` checked against the field type ``tp`` (ints are accepted for floats)."""
    origin = typing.get_origin(tp)
    if origin is Literal:
        if value not in typing.get_args(tp):
            raise UserError(f"{where} = {value!r} is not valid; choose {_choices(tp)}")
        return value
    if _is_pair(tp):
        if not (isinstance(value, list) and len(value) == 2 and all(_is_number(v) for v in value)):
            raise UserError(f"{where} = {value!r} must be a [min, max] pair of numbers")
        if value[0] > value[1]:
            raise UserError(f"{where} = {value!r}: min is larger than max")
        return (float(value[0]), float(value[1]))
    if origin in (list, tuple):
        (item_tp, *_rest) = typing.get_args(tp) or (Any,)
        if not isinstance(value, list):
            raise UserError(f"{where} = {value!r} must be a list")
        return tuple(_coerce(v, item_tp, f"{where}[{i}]") for i, v in enumerate(value))
    if tp is bool:
        if not isinstance(value, bool):
            raise UserError(f"{where} = {value!r} must be true or false")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise UserError(f"{where} = {value!r} must be an integer")
        return value
    if tp is float:
        if not _is_number(value):
            raise UserError(f"{where} = {value!r} must be a number")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise UserError(f"{where} = {value!r} must be a string")
        return value
    raise TypeError(f"unsupported config type {tp!r} at {where}")


def _parse_env(text: str, tp: Any, where: str) -> Any:
    origin = typing.get_origin(tp)
    if tp is bool:
        low = text.strip().lower()
        if low in ("1", "true", "yes", "on"):
            return True
        if low in ("0", "false", "no", "off"):
            return False
        raise UserError(f"{where} = {text!r} must be true or false")
    if tp is int:
        try:
            return int(text)
        except ValueError:
            raise UserError(f"{where} = {text!r} must be an integer") from None
    if tp is float:
        try:
            return float(text)
        except ValueError:
            raise UserError(f"{where} = {text!r} must be a number") from None
    if origin in (list, tuple):
        item_tp = (typing.get_args(tp) or (str,))[0]
        return [_parse_env(s.strip(), item_tp, where) for s in text.split(",") if s.strip()]
    return text


def _check_range(value: Any, f: dataclasses.Field[Any], where: str) -> None:
    lo, hi = f.metadata.get("range", (None, None))
    items = value if isinstance(value, tuple) else (value,)
    shown = list(value) if isinstance(value, tuple) else value  # as written in TOML
    for v in items:
        if not _is_number(v):
            continue
        if not math.isfinite(v):  # NaN, inf: never meant
            raise UserError(f"{where} = {shown!r} must be a finite number")
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            raise UserError(f"{where} = {shown!r} is out of range [{lo}, {hi}]")


def build(
    cls: type,
    data: Any,
    where: Where,
    path: KeyPath = (),
    env: Mapping[str, str] | None = None,
    env_prefix: str = "",
) -> Any:
    """An instance of the dataclass ``cls`` from the table ``data`` found at ``path``.

    A missing key takes the field's default (a missing sub-table is built from ``{}``, so the
    environment still applies); without a default it is an error. ``env``: overrides named
    ``env_prefix + "_".join(path + (key,)).upper()``; they win over the file.
    """
    if not isinstance(data, Mapping):
        raise UserError(f"{where(path)} must be a table, got {data!r}")
    hints = typing.get_type_hints(cls)
    fields = [f for f in dataclasses.fields(cls) if not f.metadata.get("internal")]
    names = [f.name for f in fields]
    for key in data:
        if key not in names:
            raise UserError(f"{where.unknown(path, key)}; valid keys: {', '.join(names)}")
    values: dict[str, Any] = {}
    for f in fields:
        key_path = (*path, f.name)
        tp = hints[f.name]
        if isinstance(tp, type) and dataclasses.is_dataclass(tp):
            values[f.name] = build(tp, data.get(f.name, {}), where, key_path, env, env_prefix)
            continue
        env_name = env_prefix + "_".join(key_path).upper()
        if env is not None and env_name in env:
            value = _coerce(_parse_env(env[env_name], tp, env_name), tp, env_name)
            _check_range(value, f, env_name)
        elif f.name in data:
            value = _coerce(data[f.name], tp, where(key_path))
            _check_range(value, f, where(key_path))
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise UserError(f"{where(key_path)}: missing key")
        else:
            continue
        values[f.name] = value
    try:
        return cls(**values)
    except (ValueError, TypeError) as exc:
        raise UserError(f"{where(path)}: {exc}") from exc


def override(obj: T, key: str, value: Any, where: str) -> T:
    """The dataclass tree ``obj`` with its dotted ``key`` set to ``value``, checked as a file
    value of that field would be (type, bounds, ``__post_init__``); errors name ``where`` (the
    command-line flag). The bounds live in one place: the field."""
    head, _, rest = key.partition(".")
    fields = {f.name: f for f in dataclasses.fields(obj)}
    if head not in fields:
        raise KeyError(f"{type(obj).__name__} has no field {head!r}")
    if rest:
        new: Any = override(getattr(obj, head), rest, value, where)
    else:
        tp = typing.get_type_hints(type(obj))[head]
        new = _coerce(list(value) if isinstance(value, tuple) else value, tp, where)
        _check_range(new, fields[head], where)
    try:
        return dataclasses.replace(obj, **{head: new})
    except (ValueError, TypeError) as exc:
        raise UserError(f"{where}: {exc}") from exc


def leaf_keys(cls: type, prefix: str = "") -> list[str]:
    """Every dotted leaf key of the dataclass ``cls`` (for docs and tests)."""
    hints = typing.get_type_hints(cls)
    keys: list[str] = []
    for f in dataclasses.fields(cls):
        if f.metadata.get("internal"):
            continue
        if isinstance(hints[f.name], type) and dataclasses.is_dataclass(hints[f.name]):
            keys += leaf_keys(hints[f.name], f"{prefix}{f.name}.")
        else:
            keys.append(f"{prefix}{f.name}")
    return keys


def env_names(cls: type, prefix: str, skip: tuple[str, ...] = ()) -> list[str]:
    """The environment variable of every leaf key of ``cls`` (as :func:`build` reads them)."""
    return [prefix + k.replace(".", "_").upper() for k in leaf_keys(cls) if k.split(".")[0] not in skip]


def check_env(
    cls: type, env: Mapping[str, str], prefix: str, other: frozenset[str] = frozenset(), skip: tuple[str, ...] = ()
) -> None:
    """A UserError for the first variable in ``env`` that starts with ``prefix`` but names no key
    of ``cls`` (and is not one of ``other``), with the closest valid name."""
    valid = env_names(cls, prefix, skip)
    known = set(valid) | other
    for name in sorted(k for k in env if k.startswith(prefix) and k not in known):
        close = difflib.get_close_matches(name, valid, n=1, cutoff=0.6)
        hint = f"; did you mean {close[0]}?" if close else f"; variables are {prefix}<SECTION>_<KEY>"
        raise UserError(f"environment variable {name}: unknown key{hint}")
