"""The sweep's fields and values: ``--vary FIELD=VALUES`` parsed into combinations.

A FIELD is a dotted path into the base spec's TOML document (`KNOWN_FIELDS`, derived
from `empc_gen.spec.Spec`); a per-axis list field is varied whole or per axis
(``mpc.R.x``). `combinations` is the Cartesian product of the options, `apply` sets one
combination on the document.
"""

from __future__ import annotations

import copy
import dataclasses
import enum
import itertools
import re
import tomllib
import types
import typing
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from empc_gen.errors import EmpcError
from empc_gen.spec import AXES_3D, N_AXES, Spec

AXIS_NAMES = ("x", "y", "z")  # z: a 3-D base spec's third entry



@dataclass(frozen=True)
class Field:
    """A dotted path into the spec's TOML document.

    Attributes
    ----------
    path : tuple of str
        Keys from the document's top, e.g. ``("mpc", "R")``.
    kind : str
        "number", "integer", "boolean", "string" or "pair" (a per-axis list of numbers).
    axis : int or None
        For a pair varied per axis (``mpc.R.x``), the axis; None for the whole field.
    """

    path: tuple[str, ...]
    kind: str
    axis: int | None = None

    @property
    def name(self) -> str:
        """The field as written on the command line."""
        suffix = "" if self.axis is None else f".{AXIS_NAMES[self.axis]}"
        return ".".join(self.path) + suffix


def _kind(hint: Any) -> str | None:
    """Map a spec dataclass field's type to a Field kind."""
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        return _kind(args[0]) if len(args) == 1 else None
    if (typing.get_origin(hint) is typing.Literal or hint is str
            or (isinstance(hint, type) and issubclass(hint, enum.StrEnum))):
        return "string"
    if hint is bool:
        return "boolean"
    if hint is float:
        return "number"
    if hint is int:
        return "integer"
    if typing.get_origin(hint) is tuple:  # tuple[float, ...]: a per-axis list
        return "pair"
    return None


def _known_fields() -> dict[tuple[str, ...], str]:
    """Every field a spec has, by path, with its kind.

    Derived from `empc_gen.spec.Spec`: each field holding a dataclass is a TOML table
    whose keys are that dataclass's fields; the others (but ``source``, which says where
    the spec came from) are top-level keys.
    """
    out: dict[tuple[str, ...], str] = {}
    for top, hint in typing.get_type_hints(Spec).items():
        if dataclasses.is_dataclass(hint):
            for key, inner in typing.get_type_hints(hint).items():
                kind = _kind(inner)
                if kind is not None:
                    out[(top, key)] = kind
        elif top != "source" and (kind := _kind(hint)) is not None:
            out[(top,)] = kind
    # [limits] is read by its own parser (`empc_gen.limits`): its TOML keys, by hand.
    out |= {("limits", key): kind for key, kind in (
        ("speed_mps", "pair"), ("speed_up_mps", "number"), ("speed_down_mps", "number"),
        ("volume_min_m", "pair"), ("volume_max_m", "pair"), ("volume_range_m", "number"),
        ("penalty_linear", "number"), ("penalty_quadratic", "number"),
        ("pieces", "integer"), ("guard", "boolean"))}
    return out


KNOWN_FIELDS = _known_fields()


def parse_field(text: str) -> Field:
    """Return the Field a dotted path names; `EmpcError` naming it when there is none."""
    parts = tuple(text.strip().split("."))
    kind = KNOWN_FIELDS.get(parts)
    if kind is not None:
        return Field(path=parts, kind=kind)
    if len(parts) > 1 and KNOWN_FIELDS.get(parts[:-1]) == "pair":
        if parts[-1] in AXIS_NAMES:
            return Field(path=parts[:-1], kind="pair", axis=AXIS_NAMES.index(parts[-1]))
        raise EmpcError(f"--vary {text}: {'.'.join(parts[:-1])} is a per-axis list; "
                        f"vary it whole or per axis with .x, .y or .z, not .{parts[-1]}")
    known = ", ".join(".".join(p) for p in KNOWN_FIELDS)
    raise EmpcError(f"--vary {text}: unknown field path {text!r}; known fields: {known} "
                    f"(per-axis lists also as FIELD.x, FIELD.y, FIELD.z)")


def split_values(text: str) -> list[str]:
    """Split comma-separated values at the top level (not inside [...] or quotes)."""
    items, depth, quote, start = [], 0, "", 0
    for i, ch in enumerate(text):
        if quote:
            if ch == quote:
                quote = ""
        elif ch in "\"'":
            quote = ch
        elif ch == "[":
            depth += 1
        elif ch == "]":
            depth -= 1
        elif ch == "," and depth == 0:
            items.append(text[start:i])
            start = i + 1
    items.append(text[start:])
    return [item.strip() for item in items]


def is_number(value: Any) -> bool:
    """Return whether a value is a number (an int or a float, not a bool)."""
    return isinstance(value, int | float) and not isinstance(value, bool)


def _check_value(field: Field, value: Any) -> str | None:
    """Return what is wrong with a value for a field (None: it is the right shape)."""
    if field.kind == "pair" and field.axis is None:
        if isinstance(value, list):
            if len(value) not in (N_AXES, AXES_3D) or not all(is_number(v) for v in value):
                return (f"expected a number or a list of {N_AXES} numbers (x, y) or "
                        f"{AXES_3D} (x, y, z)")
            return None
        return None if is_number(value) else (f"expected a number or a list of {N_AXES} or "
                                              f"{AXES_3D} numbers")
    if field.kind in ("pair", "number"):
        return None if is_number(value) else "expected a number"
    if field.kind == "boolean":
        return None if isinstance(value, bool) else "expected true or false"
    if field.kind == "integer":
        return (None if isinstance(value, int) and not isinstance(value, bool)
                else "expected an integer")
    return None if isinstance(value, str) else "expected a string"


def parse_value(field: Field, item: str, option: str) -> Any:
    """Parse one TOML value for a field; `EmpcError` naming the option and the value."""
    if not item:
        raise EmpcError(f"--vary {option}: empty value (values are comma-separated)")
    try:
        value = tomllib.loads(f"v = {item}\n")["v"]
    except tomllib.TOMLDecodeError:
        if field.kind == "string" and re.fullmatch(r"[A-Za-z0-9_.+-]+", item):
            value = item  # a bare word for a string field
        else:
            raise EmpcError(f"--vary {option}: bad value {item!r}: not a TOML value") from None
    problem = _check_value(field, value)
    if problem is not None:
        raise EmpcError(f"--vary {option}: bad value {item!r} for {field.name}: {problem}")
    return value


@dataclass(frozen=True)
class Vary:
    """One ``--vary FIELD=VALUES`` option, parsed."""

    field: Field
    values: tuple[Any, ...]
    option: str


def parse_vary(option: str) -> Vary:
    """Parse ``FIELD=VALUES``; `EmpcError` naming the option on bad input."""
    name, sep, text = option.partition("=")
    if not sep or not name.strip():
        raise EmpcError(f"--vary {option}: expected FIELD=VALUES, e.g. mpc.check_points=3,5")
    field = parse_field(name)
    if not text.strip():
        raise EmpcError(f"--vary {option}: no values after '='")
    values = tuple(parse_value(field, item, option) for item in split_values(text))
    return Vary(field=field, values=values, option=option)


def parse_varies(options: Sequence[str]) -> list[Vary]:
    """Parse every option and refuse a field varied twice (or whole and per axis)."""
    if not options:
        raise EmpcError("sweep: give at least one --vary FIELD=VALUES")
    varies = [parse_vary(option) for option in options]
    for a, b in itertools.combinations(varies, 2):
        if a.field.path == b.field.path and (a.field.axis is None or b.field.axis is None
                                             or a.field.axis == b.field.axis):
            raise EmpcError(f"--vary {b.option}: {b.field.name} is already varied by "
                            f"--vary {a.option}")
    return varies


def format_value(value: Any) -> str:
    """Write a value compactly for labels and tables (TOML-like)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, list):
        return "[" + ",".join(format_value(v) for v in value) + "]"
    return str(value)


@dataclass(frozen=True)
class Combination:
    """One point of the sweep: a value for each varied field, in option order."""

    index: int
    settings: tuple[tuple[Field, Any], ...]

    @property
    def label(self) -> str:
        """E.g. ``mpc.check_points=3 mpc.degree=4``."""
        return " ".join(f"{f.name}={format_value(v)}" for f, v in self.settings) or "base"

    @property
    def values(self) -> dict[str, Any]:
        """The varied values by field name."""
        return {f.name: v for f, v in self.settings}

    @property
    def directory(self) -> str:
        """A file-system-safe subdirectory name for this combination's build."""
        slug = re.sub(r"[^A-Za-z0-9._=+-]+", "_", self.label).strip("_")
        return f"{self.index + 1:03d}_{slug}"[:120]


def combinations(varies: Sequence[Vary]) -> list[Combination]:
    """Return the Cartesian product of the options, the first option varying slowest."""
    product = itertools.product(*[[(v.field, value) for value in v.values] for v in varies])
    return [Combination(index=i, settings=tuple(settings)) for i, settings in enumerate(product)]


def combination(settings: Mapping[str, Any], index: int = 0) -> Combination:
    """Return a Combination from ``{field path: value}`` (values already parsed)."""
    out = []
    for name, value in settings.items():
        field = parse_field(name)
        problem = _check_value(field, value)
        if problem is not None:
            raise EmpcError(f"{name}={value!r}: {problem}")
        out.append((field, value))
    return Combination(index=index, settings=tuple(out))


def apply(base: Mapping[str, Any], settings: Iterable[tuple[Field, Any]]) -> dict[str, Any]:
    """Return a deep copy of the TOML document with each field set."""
    data = copy.deepcopy(dict(base))
    for field, value in settings:
        table = data
        for key in field.path[:-1]:
            table = table.setdefault(key, {})
            if not isinstance(table, dict):
                raise EmpcError(f"{field.name}: {key} is not a table in the base spec")
        key = field.path[-1]
        if field.kind != "pair":
            table[key] = copy.deepcopy(value)
        elif field.axis is None:
            current = table.get(key)
            width = len(current) if isinstance(current, list) else N_AXES
            table[key] = list(value) if isinstance(value, list) else [value] * width
        else:
            current = table.get(key)
            if not isinstance(current, list) or len(current) <= field.axis:
                raise EmpcError(f"{field.name}: the base spec has no per-axis list "
                                f"{'.'.join(field.path)} with a {AXIS_NAMES[field.axis]} "
                                f"entry")
            table[key] = [value if axis == field.axis else item
                          for axis, item in enumerate(current)]
    return data
