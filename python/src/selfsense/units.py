"""Values with units, the one place where Python reads and writes them.

The daemon takes values with units as strings (``"5um"``, ``"100 ms"``, ``"20V"``) and
converts them itself (``crates/proto/src/units.rs``). This module follows the same grammar:
a decimal number, optional spaces, then a unit ``m``, ``N``, ``V``, ``s``, ``Hz`` or a rate
``m/s``, ``N/s``, ``V/s`` (any time unit below the bar: ``um/ms``), each with an optional SI
prefix ``p n u µ μ m k M G``; units are case-sensitive (``mN`` millinewton, ``MN``
meganewton).

How the client takes a value (:data:`Value`):

- a string is sent as written (the daemon checks it and its error quotes it);
- a :class:`Quantity` (:func:`metres`, :func:`volts`, ...) is an SI float with its dimension,
  sent in the canonical form ``"5e-06 m"``, which the daemon reads back to the same float;
- a plain ``float`` or ``int`` is SI where the field has a single dimension (a time in s, a
  frequency in Hz, a position in m, a rate in the unit of the level per second). A level
  (``ref``, a step's ``to``, a sine's amplitude) can be a displacement or a voltage, so a
  bare number there is refused with :class:`TypeError`: write ``"5um"``, ``metres(5e-6)`` or
  ``volts(20)``.

>>> parse("5um").value
5e-06
>>> str(metres(5e-6))
'5e-06 m'
>>> parse("10 um/ms", Dimension.LENGTH_RATE).value
0.01
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from enum import Enum

__all__ = [
    "Dimension",
    "Quantity",
    "UnitError",
    "Value",
    "parse",
    "metres",
    "volts",
    "newtons",
    "seconds",
    "hertz",
    "metres_per_second",
    "volts_per_second",
    "newtons_per_second",
]


class Dimension(Enum):
    """What a value measures; the enum's value is its SI unit as written on the wire."""

    LENGTH = "m"
    FORCE = "N"
    VOLTAGE = "V"
    TIME = "s"
    FREQUENCY = "Hz"
    LENGTH_RATE = "m/s"
    FORCE_RATE = "N/s"
    VOLTAGE_RATE = "V/s"

    @property
    def si_unit(self) -> str:
        """The SI unit: ``m``, ``N``, ``V``, ``s``, ``Hz``, ``m/s``, ``N/s``, ``V/s``."""
        return self.value

    @property
    def rate(self) -> Dimension | None:
        """The rate (per second) of a level dimension, ``None`` for the others."""
        return _RATES.get(self)


_RATES = {
    Dimension.LENGTH: Dimension.LENGTH_RATE,
    Dimension.FORCE: Dimension.FORCE_RATE,
    Dimension.VOLTAGE: Dimension.VOLTAGE_RATE,
}
_BASES = {
    "Hz": Dimension.FREQUENCY,
    "m": Dimension.LENGTH,
    "N": Dimension.FORCE,
    "V": Dimension.VOLTAGE,
    "s": Dimension.TIME,
}
_PREFIXES = {"": 0, "p": -12, "n": -9, "u": -6, "µ": -6, "μ": -6, "m": -3, "k": 3, "M": 6, "G": 9}
_NUMBER = re.compile(r"([+-]?(?:\d+\.?\d*|\.\d+))(?:[eE]([+-]?\d+))?")


class UnitError(ValueError):
    """A value that cannot be read: the message quotes it and says what is allowed."""


@dataclass(frozen=True, slots=True)
class Quantity:
    """An SI value with its dimension; ``str()`` is the wire form (``"5e-06 m"``)."""

    value: float
    dimension: Dimension

    def __post_init__(self) -> None:
        if not math.isfinite(self.value):
            raise UnitError(f"{self.value!r} {self.dimension.si_unit} is not a finite number")

    def __str__(self) -> str:
        return f"{float(self.value)!r} {self.dimension.si_unit}"


Value = str | Quantity | float | int
"""A value as the client's methods take it (see the module's docstring)."""


def metres(x: float) -> Quantity:
    """A displacement of ``x`` m."""
    return Quantity(float(x), Dimension.LENGTH)


def volts(x: float) -> Quantity:
    """A voltage of ``x`` V."""
    return Quantity(float(x), Dimension.VOLTAGE)


def newtons(x: float) -> Quantity:
    """A force of ``x`` N."""
    return Quantity(float(x), Dimension.FORCE)


def seconds(x: float) -> Quantity:
    """A time of ``x`` s."""
    return Quantity(float(x), Dimension.TIME)


def hertz(x: float) -> Quantity:
    """A frequency of ``x`` Hz."""
    return Quantity(float(x), Dimension.FREQUENCY)


def metres_per_second(x: float) -> Quantity:
    """A displacement rate of ``x`` m/s."""
    return Quantity(float(x), Dimension.LENGTH_RATE)


def volts_per_second(x: float) -> Quantity:
    """A voltage rate of ``x`` V/s."""
    return Quantity(float(x), Dimension.VOLTAGE_RATE)


def newtons_per_second(x: float) -> Quantity:
    """A force rate of ``x`` N/s."""
    return Quantity(float(x), Dimension.FORCE_RATE)


def _simple_unit(unit: str) -> tuple[int, Dimension] | None:
    for base, dim in _BASES.items():
        if unit.endswith(base):
            exp = _PREFIXES.get(unit[: -len(base)])
            if exp is not None:
                return exp, dim
    return None


def _unit(unit: str) -> tuple[int, Dimension] | None:
    """``um`` -> (-6, LENGTH); ``um/ms`` -> (-3, LENGTH_RATE); ``None`` if not a unit."""
    num, bar, den = unit.partition("/")
    top = _simple_unit(num.strip())
    if not bar:
        return top
    bottom = _simple_unit(den.strip())
    if top is None or bottom is None or bottom[1] is not Dimension.TIME or top[1].rate is None:
        return None
    return top[0] - bottom[0], top[1].rate


def parse(text: str, expect: Dimension | None = None, field: str = "value") -> Quantity:
    """Read ``text`` (``"5um"``, ``"-2.5 µm"``, ``"100 ms"``) into an SI :class:`Quantity`.

    With ``expect``, a value of another dimension is refused. Raises :class:`UnitError`,
    whose message names ``field`` and quotes ``text`` (the daemon's messages are alike).
    The conversion is correctly rounded: ``"5um"`` and ``"5e-6 m"`` give the same float.
    """
    t = text.strip()
    m = _NUMBER.match(t)
    if m is None:
        raise UnitError(f"{field} '{t}' does not start with a number: write e.g. 5um")
    unit = t[m.end() :].strip()
    if not unit:
        raise UnitError(f"{field} '{t}' has no unit: write e.g. {t}um")
    found = _unit(unit)
    if found is None:
        raise UnitError(
            f"{field} '{t}' has an unknown unit '{unit}': use m, N, V, s, Hz or m/s, N/s, V/s, "
            "with an optional prefix p, n, u (or µ), m, k, M, G"
        )
    exp, dim = found
    if expect is not None and dim is not expect:
        raise UnitError(f"{field} '{t}' is in {dim.si_unit}, expected {expect.si_unit}")
    value = float(f"{m.group(1)}e{int(m.group(2) or 0) + exp}")
    if not math.isfinite(value):
        raise UnitError(f"{field} '{t}' is not a finite number")
    return Quantity(value, dim)


def dimension_of(value: Value) -> Dimension | None:
    """The dimension of a string or :class:`Quantity`; ``None`` for a bare number."""
    if isinstance(value, Quantity):
        return value.dimension
    if isinstance(value, str):
        return parse(value).dimension
    return None


def to_wire(value: Value, field: str, dimension: Dimension | None = None) -> str:
    """The wire string of ``value`` for the request field ``field``.

    A string goes as written, a :class:`Quantity` in its canonical form, a bare number as SI
    of ``dimension``; a bare number for a field without a single dimension (``dimension``
    ``None``: a level) raises :class:`TypeError`.
    """
    if isinstance(value, str):
        return value
    if isinstance(value, Quantity):
        return str(value)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise TypeError(
            f"{field} must be a string such as '5um', a Quantity or a number, got {value!r}"
        )
    if dimension is None:
        raise TypeError(
            f"{field} {value!r} has no unit, and it can be a displacement or a voltage: write "
            f"a string such as '5um' or '20V', or metres({value!r}) / volts({value!r})"
        )
    return str(Quantity(float(value), dimension))
