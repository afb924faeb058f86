"""One TOML table of a spec being read, field by field (`Table`).

Every reader names the file, the field (as ``[section] key``) and the value in the
`SpecError` it raises, and `Table.finish` refuses the keys nobody read.
"""

from __future__ import annotations

import math
from typing import Any

from empc_gen.errors import SpecError

N_AXES = 2  # the paper's outputs y = [x, y]
AXES_3D = 3  # with the altitude in the law: y = [x, y, z] (NED, z down)
AXIS_NAMES = "xyz"
MISSING = object()


class Table:
    """One TOML table being read: remembers which keys were used to refuse unknown ones."""

    def __init__(self, data: dict[str, Any], section: str, source: str) -> None:
        self.data = data
        self.section = section
        self.source = source
        self.used: set[str] = set()

    def where(self, key: str) -> str:
        """Return how a key is named in messages: ``[section] key``."""
        return f"[{self.section}] {key}" if self.section else key

    def fail(self, key: str, problem: str) -> SpecError:
        """Return the error for a key: the file, the field and the problem."""
        return SpecError(f"{self.source}: {self.where(key)}: {problem}")

    def raw(self, key: str) -> Any:
        """Return a key's value as read (`MISSING` when absent), marking it used."""
        self.used.add(key)
        if key not in self.data:
            return MISSING
        return self.data[key]

    def required(self, key: str) -> Any:
        """Return a key's value, refusing a missing one."""
        value = self.raw(key)
        if value is MISSING:
            raise self.fail(key, "missing (required field)")
        return value

    def number(self, key: str, *, positive: bool = False, maximum: float | None = None,
               why: str = "", minimum: float | None = None, why_min: str = "") -> float:
        """Return a finite number, within the bounds given (``why``: the reason for each)."""
        value = self.required(key)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.fail(key, f"expected a number, got {value!r}")
        number = float(value)
        if not math.isfinite(number):
            raise self.fail(key, f"must be finite, got {value!r}")
        if positive and number <= 0.0:
            raise self.fail(key, f"must be > 0, got {value!r}")
        if maximum is not None and number > maximum:
            raise self.fail(key, f"must be <= {maximum:g} ({why}), got {value!r}")
        if minimum is not None and number < minimum:
            raise self.fail(key, f"must be >= {minimum:g} ({why_min}), got {value!r}")
        return number

    def boolean(self, key: str, default: bool) -> bool:
        """Return true or false, ``default`` where the key is absent."""
        value = self.raw(key) if key in self.data else default
        if not isinstance(value, bool):
            raise self.fail(key, f"expected true or false, got {value!r}")
        return value

    def integer(self, key: str, *, minimum: int, why: str, maximum: int = 12,
                why_max: str = "the monomial form of eq. 9 loses accuracy beyond") -> int:
        """Return an integer within [minimum, maximum]."""
        value = self.required(key)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(key, f"expected an integer, got {value!r}")
        if value < minimum:
            raise self.fail(key, f"must be >= {minimum} ({why}), got {value!r}")
        if value > maximum:
            raise self.fail(key, f"must be <= {maximum} ({why_max}), got {value!r}")
        return value

    def axes(self, key: str, *, positive: bool = False, count: int | None = None,
             why: str = "") -> tuple[float, ...]:
        """Read a per-axis list: 2 numbers (x, y) or 3 (x, y, z); ``count`` (``why``) if given."""
        value = self.required(key)
        wanted = (f"{count} numbers ({', '.join(AXIS_NAMES[:count])}){why}" if count is not None
                  else f"{N_AXES} numbers (x, y) or {AXES_3D} (x, y, z)")
        if not isinstance(value, list):
            raise self.fail(key, f"expected a list of {wanted}, got {value!r}")
        if len(value) not in ((count,) if count is not None else (N_AXES, AXES_3D)):
            raise self.fail(key, f"expected {wanted}, got {len(value)}: {value!r}")
        out = []
        for item in value:
            if isinstance(item, bool) or not isinstance(item, int | float):
                raise self.fail(key, f"expected numbers, got {item!r} in {value!r}")
            if not math.isfinite(float(item)):
                raise self.fail(key, f"must be finite, got {value!r}")
            if positive and item <= 0:
                raise self.fail(key, f"every entry must be > 0, got {value!r}")
            out.append(float(item))
        return tuple(out)

    def string(self, key: str) -> str:
        """Return a string."""
        value = self.required(key)
        if not isinstance(value, str):
            raise self.fail(key, f"expected a string, got {value!r}")
        return value

    def table(self, key: str) -> Table:
        """Return a sub-table as a `Table` of its own."""
        value = self.required(key)
        if not isinstance(value, dict):
            raise self.fail(key, f"expected a table [{key}], got {value!r}")
        return Table(value, key, self.source)

    def finish(self) -> None:
        """Refuse the first key that nothing read (a typo, a field of another section)."""
        unknown = sorted(set(self.data) - self.used)
        if unknown:
            raise self.fail(unknown[0], f"unknown field (value {self.data[unknown[0]]!r})")
