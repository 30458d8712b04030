"""How one parameter is declared and checked, and how a refused config says why.

:class:`ParamSpec` is the declaration of one field of :class:`csfilter.params.Params` (label,
unit, default, range, group, help, slider scale, and whether the dashboard features it among its
main controls); :func:`_p` makes the dataclass field that carries it. :class:`ConfigError` is what
every ``from_dict`` raises: the offending fields' paths and messages, bounded in number and size
(:func:`describe_value`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

__all__ = ["MAX_ERRORS", "UNLISTED", "ConfigError", "Kind", "ParamSpec", "describe_value"]

Kind = Literal["float", "int", "choice"]

MAX_ERRORS = 50
"""At most this many problems are listed in a :class:`ConfigError`; the rest are counted."""
UNLISTED = ("", "")
"""Appended instead of a problem once :data:`MAX_ERRORS` are listed: counted, never formatted
(a body can hold a hundred thousand bad items; describing each would cost more than reading it)."""


class ConfigError(ValueError):
    """Invalid configuration. ``errors`` lists ``(path, message)`` pairs, path like ``params.mass``.

    Only the first :data:`MAX_ERRORS` problems are kept and ``omitted`` counts the others, so an
    answer to a body with thousands of bad keys stays small (its size does not grow with them).
    """

    def __init__(self, errors: Sequence[tuple[str, str]], omitted: int = 0):
        errors = list(errors)
        self.errors: list[tuple[str, str]] = errors[:MAX_ERRORS]
        self.omitted: int = omitted + max(0, len(errors) - MAX_ERRORS)
        text = "; ".join(f"{p}: {m}" if p else m for p, m in self.errors)
        if self.omitted:
            text += f"; and {self.omitted} more problem(s) not listed"
        super().__init__(text)


def describe_value(value: object, limit: int = 60) -> str:
    """A short description of any value for an error message, bounded in size and work.

    Strings and numbers are shown as Python writes them (cut to about ``limit`` characters, with
    their length); containers only by their size, never by recursing into them, so a value nested
    a thousand levels deep or an integer of a million digits costs no more than a small one.
    """
    if isinstance(value, bool) or value is None:
        return repr(value)
    if isinstance(value, int):
        digits = _digits(value)
        if digits <= limit:
            return repr(value)
        if digits > 4000:  # beyond Python's int-to-text limit: describe it, do not convert it
            return f"an integer of about {digits} digits"
        text = str(value)
        return f"{text[:20]}… (an integer of {digits} digits)"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, str):
        if len(value) <= limit:
            return repr(value)
        return f"{value[:limit]!r}… ({len(value)} characters)"
    if isinstance(value, Mapping):
        return f"an object with {len(value)} key(s)"
    if isinstance(value, (list, tuple)):
        return f"a list of {len(value)} item(s)"
    return f"a value of type {type(value).__name__}"


def _digits(value: int) -> int:
    """Decimal digits of ``|value|`` (exact below 4000 digits, else within one), without str()."""
    bits = abs(value).bit_length()
    if bits < 13_000:
        return len(str(abs(value)))
    return int(bits * 0.30102999566398120) + 1


class _Listed:
    """Names an allowed list in the first error of its kind only; later ones point back to it.

    A body with 90 000 unknown keys would otherwise repeat the list of known names 90 000 times.
    """

    def __init__(self, what: str, allowed: Sequence[str]):
        self.what = what
        self.allowed = allowed
        self.first: str | None = None

    def __call__(self, path: str, detail: str = "") -> str:
        if self.first is None:
            self.first = path
            return f"{self.what}{detail}; allowed: {', '.join(self.allowed)}"
        return f"{self.what}{detail} (the allowed names are listed with {self.first or 'the first such error'})"


@dataclass(frozen=True)
class ParamSpec:
    """Declaration of one parameter: what it means, its unit and what values are allowed."""

    name: str
    label: str
    unit: str
    default: float | int | str
    kind: Kind
    group: str
    help: str
    lo: float | None = None
    hi: float | None = None
    choices: Sequence[str] = ()
    scale: Literal["linear", "log"] = "linear"
    step: float | None = None
    featured: bool = False
    """Shown among the dashboard's main controls (the others under "More parameters")."""

    def to_dict(self) -> dict[str, Any]:
        # Not dataclasses.asdict: it deep-copies ``choices``, which for resampling is a live view
        # of the registry (numba dispatchers), and two threads copying one dispatcher race.
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        d["choices"] = list(self.choices)
        return d

    def check(self, value: object) -> tuple[float | int | str | None, str | None]:
        """Return ``(coerced value, None)`` or ``(None, message)`` saying what is allowed."""
        if self.kind == "choice":
            if isinstance(value, str) and value in self.choices:
                return value, None
            return None, f"got {describe_value(value)}; allowed: {', '.join(self.choices)}"
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            what = describe_value(value)
            if isinstance(value, (bool, str)) or value is None:
                what = f"{type(value).__name__} {what}"
            return None, f"expected a number, got {what}"
        if isinstance(value, float) and not math.isfinite(value):
            return None, f"got {value!r}; must be a finite number"
        number: float | int
        if self.kind == "int":
            if isinstance(value, float) and not value.is_integer():
                return None, f"got {value!r}; must be a whole number"
            number = int(value)
        else:
            # an int too large for a float (≥ 1e309) is out of every range; compare it exactly
            number = float(value) if isinstance(value, float) or _digits(value) <= 300 else value
        if (self.lo is not None and number < self.lo) or (self.hi is not None and number > self.hi):
            unit = f" {self.unit}" if self.unit else ""
            shown = (
                f"{number:g}{unit}" if isinstance(number, float) or _digits(number) <= 300 else describe_value(number)
            )
            return None, f"got {shown}; allowed range is [{self.lo:g}, {self.hi:g}]{unit}"
        return number, None


def _p(
    default: float | int | str,
    label: str,
    unit: str,
    group: str,
    help: str,
    lo: float | None = None,
    hi: float | None = None,
    *,
    kind: Kind | None = None,
    choices: Sequence[str] = (),
    scale: Literal["linear", "log"] = "linear",
    step: float | None = None,
    featured: bool = False,
) -> Any:
    """A dataclass field whose metadata is its :class:`ParamSpec` (the name is filled in later)."""
    if kind is None:
        kind = "choice" if choices else ("int" if isinstance(default, int) else "float")
    spec = ParamSpec("", label, unit, default, kind, group, help, lo, hi, choices, scale, step, featured)
    return field(default=default, metadata={"spec": spec})
