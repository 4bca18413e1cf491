"""The rules at the border, in one place for the CLI flags, ``forgevla.toml``, the experiment config and
the Flower run config: numbers finite and in their ranges, names from a safe character set, and output
templates filled by plain substitution (a dataset's paths are kept inside it by
:func:`forgevla_cli.dataset.meta.data_path`).

A flag and its config key share one :class:`Bound`, so ``--rate 0`` and ``rate = 0`` fail alike; only the
label of the error differs (``--rate`` or ``forgevla.toml: [ingest] rate``)."""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, fields
from typing import Any

from forgevla_cli.errors import ForgevlaError, UsageError


@dataclass(frozen=True)
class Bound:
    """A finite number in a range (``None``: unbounded on that side); ``integer`` for counts."""

    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    integer: bool = False

    def holds(self, value: Any) -> bool:
        if isinstance(value, bool) or not isinstance(value, int | float):
            return False
        if self.integer and not isinstance(value, int):
            return False
        if isinstance(value, float) and not math.isfinite(value):
            return False
        if self.low is not None and (value < self.low or (self.low_open and value == self.low)):
            return False
        return not (self.high is not None and (value > self.high or (self.high_open and value == self.high)))

    def describe(self) -> str:
        kind = "an integer" if self.integer else "a finite number"

        def show(x: float) -> str:
            return str(int(x)) if self.integer else f"{x:g}"

        if self.low is not None and self.high is not None:
            left, right = "(" if self.low_open else "[", ")" if self.high_open else "]"
            return f"{kind} in {left}{show(self.low)}, {show(self.high)}{right}"
        if self.low is not None:
            return f"{kind} {'>' if self.low_open else '>='} {show(self.low)}"
        if self.high is not None:
            return f"{kind} {'<' if self.high_open else '<='} {show(self.high)}"
        return kind


POSITIVE = Bound(0, low_open=True)
NON_NEGATIVE = Bound(0)
FRACTION = Bound(0, 1)
COUNT = Bound(1, integer=True)
NON_NEGATIVE_COUNT = Bound(0, integer=True)
SEED_LIMIT = 2**64
SEED = Bound(0, SEED_LIMIT - 1, integer=True)
"""Every seed a user gives: what both numpy (>= 0) and torch (< 2**64) accept."""


def seed64(seed: int) -> int:
    """A seed derived from a user's (``seed * 100_000 + round``, ...) folded into what torch accepts; a seed
    already in range is itself, so every run seeded before stays as it was."""
    return seed % SEED_LIMIT


def flag_label(name: str) -> str:
    """``lr_encoder`` -> ``--lr-encoder``: how a field is named where it came from the command line."""
    return "--" + name.replace("_", "-")


def check_bounds(
    options: Any,
    bounds: Mapping[str, Bound],
    label: Callable[[str], str] = flag_label,
    error: type[ForgevlaError] = UsageError,
) -> None:
    """Each bounded field of the dataclass ``options`` that is set (not None) holds its bound; else one
    line naming it by ``label`` (a flag, a toml key, a run-config key)."""
    for f in fields(options):
        bound = bounds.get(f.name)
        value = getattr(options, f.name)
        if bound is not None and value is not None:
            check_value(value, bound, label(f.name), error)


def check_value(value: Any, bound: Bound, label: str, error: type[ForgevlaError] = UsageError) -> Any:
    """``value`` if it holds ``bound``, else one line naming it by ``label``."""
    if not bound.holds(value):
        raise error(f"{label} must be {bound.describe()}, not {value!r}")
    return value


NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,127}")
"""A name that may become part of a file name (client id, camera): letters, digits, ``_.-``, no leading
dot, no ``..``, at most 128 characters."""


def is_name(value: Any) -> bool:
    return isinstance(value, str) and NAME.fullmatch(value) is not None and ".." not in value


def check_name(value: Any, what: str, error: type[ForgevlaError] = UsageError) -> str:
    """``value`` if it is a safe name, else one line saying what is allowed."""
    if not is_name(value):
        raise error(
            f"{what} {value!r} is not a valid name: 1-128 letters, digits, '_', '.' or '-', "
            "starting with a letter or digit, without '..'"
        )
    return str(value)


FIELD = re.compile(r"\{([^{}]*)\}")


def fill_template(template: str, values: Mapping[str, str], what: str) -> str:
    """``template`` with each ``{key}`` of ``values`` replaced by plain substitution (no format
    mini-language: no attribute lookups, indexing or conversions); any other brace is an error."""
    unknown = [m.group(0) for m in FIELD.finditer(template) if m.group(1) not in values]
    rest = FIELD.sub("", template)
    if unknown or "{" in rest or "}" in rest:
        bad = unknown[0] if unknown else "a lone brace"
        allowed = " and ".join("{" + k + "}" for k in values)
        raise UsageError(f"{what} {template}: only {allowed} can be filled in (found {bad})")
    return FIELD.sub(lambda m: values[m.group(1)], template)
