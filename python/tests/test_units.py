"""Units: the daemon's grammar (crates/proto/src/units.rs), and what the client sends."""

from __future__ import annotations

import pytest

from selfsense import Ramp, Sine, Step, UnitError, metres, volts
from selfsense.units import Dimension, Quantity, parse, to_wire


@pytest.mark.parametrize(
    ("text", "value", "dim"),
    [
        ("5um", 5e-6, Dimension.LENGTH),
        ("-2.5 µm", -2.5e-6, Dimension.LENGTH),
        ("5e-6 m", 5e-6, Dimension.LENGTH),
        ("100 ms", 0.1, Dimension.TIME),
        ("20V", 20.0, Dimension.VOLTAGE),
        ("1.5mN", 1.5e-3, Dimension.FORCE),
        ("2 kHz", 2000.0, Dimension.FREQUENCY),
        ("10 um/ms", 0.01, Dimension.LENGTH_RATE),
        ("100V/s", 100.0, Dimension.VOLTAGE_RATE),
        (".5 nm", 0.5e-9, Dimension.LENGTH),
    ],
)
def test_parse(text: str, value: float, dim: Dimension) -> None:
    q = parse(text)
    assert q == Quantity(value, dim)
    assert parse(str(q)) == q  # the wire form reads back to the same float


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("5", "has no unit: write e.g. 5um"),
        ("um", "does not start with a number"),
        ("5 UM", "unknown unit 'UM'"),
        ("5 um/m", "unknown unit"),
        ("1e400 m", "not a finite number"),
    ],
)
def test_parse_errors(text: str, message: str) -> None:
    with pytest.raises(UnitError, match=message):
        parse(text)


def test_expected_dimension() -> None:
    assert parse("3 ms", Dimension.TIME).value == 0.003
    with pytest.raises(UnitError, match="expected s"):
        parse("3 um", Dimension.TIME)


def test_wire_values() -> None:
    assert to_wire("5 um", "ref") == "5 um"  # strings go as written
    assert to_wire(metres(5e-6), "ref") == "5e-06 m"
    assert to_wire(0.1, "ref.at", Dimension.TIME) == "0.1 s"
    with pytest.raises(TypeError, match="displacement or a voltage"):
        to_wire(5e-6, "ref")
    with pytest.raises(TypeError):
        to_wire(True, "ref.at", Dimension.TIME)
    with pytest.raises(UnitError):
        volts(float("nan"))


def test_waveforms_on_the_wire() -> None:
    assert Step("5um").wire() == {"waveform": "step", "to": "5um"}
    assert Step(metres(1e-6), at=0.1).wire() == {"waveform": "step", "to": "1e-06 m", "at": "0.1 s"}
    assert Ramp("5um", rate=1e-4).wire() == {"waveform": "ramp", "to": "5um", "rate": "0.0001 m/s"}
    assert Ramp(volts(20), rate=100).wire()["rate"] == "100.0 V/s"
    assert Ramp("5um", duration="2s").wire() == {"waveform": "ramp", "to": "5um", "duration": "2s"}
    assert Sine("1um", 5, offset=3e-6, cycles=2).wire() == {
        "waveform": "sine",
        "amplitude": "1um",
        "frequency": "5.0 Hz",
        "offset": "3e-06 m",
        "cycles": 2,
    }
