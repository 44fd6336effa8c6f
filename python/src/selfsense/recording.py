"""Loading the daemon's recordings (``crates/record``) into pandas.

A recording is ``NAME.csv`` (one row per tick and channel) with its sidecar
``NAME.meta.json``, and with ``record_start(format="hdf5")`` also ``NAME.h5`` (the same
columns as datasets, the sidecar's fields as root attributes; read with h5py).

:func:`load_recording` returns a :class:`Recording` whose ``data`` has, in SI:

==============  =======  ============================================================
column          unit     what
==============  =======  ============================================================
``tick``        --       tick number since the loop started (uint64)
``t_s``         s        loop time of the tick
``channel``     --       actuator channel (uint8)
``mode``        --       ``off``, ``observe``, ``control``, ``fault`` (categorical)
``y_ref_m``     m        displacement reference (NaN outside control)
``u_v``         V        voltage on the piezo over the interval ending at this sample
``uo_v``        V        charge-amplifier output
``y_hat_m``     m        estimated displacement
``f_hat_n``     N        estimated force
``y_hat_qs_m``  m        quasi-static estimate
``y_true_m``    m        true displacement (simulated plant; NaN on the bench)
``f_true_n``    N        true force (simulated plant; NaN on the bench)
``dropped``     --       frames lost just before this row (uint32)
``events``      --       the event bits (uint32), decoded into the columns below
``contact``     --       the observer's contact state, ``free`` or ``contact`` (categorical)
``ev_<name>``   --       one boolean column per bit of :data:`EVENTS` (``ev_clamped``, ...)
==============  =======  ============================================================

Dropped frames (a full telemetry ring or a writer error) are gaps in the data: the loader
counts them (``dropped_frames``: the sidecar's total when it is complete, else the sum of
the ``dropped`` column) and, by default, warns with :class:`DroppedFramesWarning`;
``on_dropped="raise"`` raises :class:`DroppedFramesError`, ``"ignore"`` only counts.
"""

from __future__ import annotations

import io
import json
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

if TYPE_CHECKING:
    import pandas as pd

__all__ = [
    "COLUMNS",
    "MODES",
    "EVENTS",
    "Recording",
    "DroppedFramesError",
    "DroppedFramesWarning",
    "decode_events",
    "load_recording",
]

COLUMNS = (
    "tick",
    "t_s",
    "channel",
    "mode",
    "y_ref_m",
    "u_v",
    "uo_v",
    "y_hat_m",
    "f_hat_n",
    "y_hat_qs_m",
    "y_true_m",
    "f_true_n",
    "dropped",
    "events",
)
"""The recording's columns, in order (``selfsense_telemetry::COLUMNS``)."""

MODES = ("off", "observe", "control", "fault")
"""The mode names; in HDF5 ``mode`` is their index (``selfsense_telemetry::Mode``)."""

EVENTS = {
    "clamped": 1 << 0,
    "slew_limited": 1 << 1,
    "non_finite": 1 << 2,
    "contact": 1 << 3,
    "bridging": 1 << 4,
    "uo_at_rail": 1 << 5,
    "reset_relay": 1 << 6,
    "io_read_error": 1 << 7,
    "io_write_error": 1 << 8,
    "overrun": 1 << 9,
    "mode_change": 1 << 10,
    "force_limit": 1 << 11,
    "ramping_down": 1 << 12,
    "auto_reset": 1 << 13,
    "uo_stuck": 1 << 14,
    "bridging_timeout": 1 << 15,
    "runaway_guard": 1 << 16,
}
"""The event bits of the ``events`` column (``selfsense_telemetry::events``): clamped to
``u_max_v``, slew-limited, non-finite estimate or output, in contact, bridging a reset or a
railed sample, U_o at the rail, reset relay closed, HAL read / write error, overrun, mode
change, force limit, ramping down to 0 V, automatic charge-amp reset, U_o stuck, bridging
too long, runaway guard."""

_FLOATS = (
    "t_s",
    "y_ref_m",
    "u_v",
    "uo_v",
    "y_hat_m",
    "f_hat_n",
    "y_hat_qs_m",
    "y_true_m",
    "f_true_n",
)
_CSV_DTYPES = {
    "tick": "uint64",
    "channel": "uint8",
    "mode": "category",
    "dropped": "uint32",
    "events": "uint32",
    **{c: "float64" for c in _FLOATS},
}


class DroppedFramesWarning(UserWarning):
    """A recording has gaps: frames were dropped."""


class DroppedFramesError(ValueError):
    """A recording has gaps and ``on_dropped="raise"`` was asked for."""


def decode_events(bits: int) -> list[str]:
    """The names of the event bits set in ``bits``, e.g. ``['contact', 'force_limit']``."""
    return [name for name, bit in EVENTS.items() if bits & bit]


@dataclass
class Recording:
    """A loaded recording: ``data`` (one row per tick and channel, the module's columns),
    ``meta`` (the sidecar, or the HDF5 root attributes), the frames lost and the warnings."""

    path: Path
    data: pd.DataFrame
    meta: dict[str, Any]
    dropped_frames: int
    """Frames lost in the recording (gaps); see the module's docstring."""
    warnings: list[str] = field(default_factory=list)
    """What the loader noticed: a cut last line, an incomplete sidecar, dropped frames."""

    @property
    def sample_rate_hz(self) -> float:
        """The loop rate, Hz (NaN without a sidecar)."""
        return float(self.meta.get("sample_rate_hz", "nan"))

    @property
    def channels(self) -> list[int]:
        """The actuator channels recorded."""
        return [int(c) for c in self.meta.get("channels", sorted(self.data["channel"].unique()))]

    @property
    def complete(self) -> bool:
        """The recording was closed normally (``False`` after a crash, or no sidecar)."""
        return bool(self.meta.get("complete", False))

    def channel(self, n: int) -> pd.DataFrame:
        """The rows of channel ``n``, indexed from 0."""
        return self.data[self.data["channel"] == n].reset_index(drop=True)


def load_recording(
    path: str | os.PathLike[str],
    on_dropped: Literal["warn", "raise", "ignore"] = "warn",
) -> Recording:
    """Load ``NAME.csv`` (or ``NAME``: the ``.csv``) with its sidecar, or ``NAME.h5``
    (needs h5py). See the module's docstring for the columns and ``on_dropped``."""
    import pandas as pd

    p = Path(path)
    if p.suffix not in (".csv", ".h5"):
        p = p.with_name(p.name + ".csv")
    notes: list[str] = []
    if p.suffix == ".h5":
        columns, meta = _read_h5(p)
        df = pd.DataFrame(columns)
    else:
        df = _read_csv(p, notes)
        meta = _read_sidecar(p, notes)
    bad = set(df["mode"].cat.categories) - set(MODES)
    if bad:
        raise ValueError(f"{p}: unknown mode(s) {sorted(bad)}: this loader knows {MODES}")
    df["mode"] = df["mode"].cat.set_categories(MODES)
    _decode(df)
    if meta.get("complete"):
        dropped = int(meta.get("dropped_frames", 0))
    else:
        dropped = int(df["dropped"].sum())
        if meta:
            notes.append(f"{p}: the recording was not closed (crash?): counts from its rows")
    for note in notes:
        warnings.warn(note, stacklevel=2)
    if dropped and on_dropped != "ignore":
        msg = f"{p}: {dropped} frames dropped (ring full or writer error): the data have gaps"
        if on_dropped == "raise":
            raise DroppedFramesError(msg)
        warnings.warn(msg, DroppedFramesWarning, stacklevel=2)
        notes.append(msg)
    return Recording(path=p, data=df, meta=meta, dropped_frames=dropped, warnings=notes)


def _read_csv(p: Path, notes: list[str]) -> pd.DataFrame:
    import pandas as pd

    with open(p, "rb") as f:
        f.seek(0, os.SEEK_END)
        size = f.tell()
        f.seek(max(0, size - 1))
        whole = size == 0 or f.read(1) == b"\n"
        if whole:
            source: Any = p
        else:
            # The writer ends every line; a cut last line is a crash's: skip it.
            f.seek(0)
            data = f.read()
            source = io.BytesIO(data[: data.rfind(b"\n") + 1])
            notes.append(f"{p}: last line truncated (crash?): skipped")
    df = pd.read_csv(source, dtype=_CSV_DTYPES, float_precision="round_trip")
    if tuple(df.columns) != COLUMNS:
        raise ValueError(f"{p}: columns {list(df.columns)} are not a recording's {list(COLUMNS)}")
    return df


def _read_sidecar(p: Path, notes: list[str]) -> dict[str, Any]:
    side = p.with_name(p.stem + ".meta.json")
    try:
        with open(side, encoding="utf-8") as f:
            meta: dict[str, Any] = json.load(f)
    except FileNotFoundError:
        notes.append(f"{p}: no sidecar {side.name}")
        return {}
    return meta


def _read_h5(p: Path) -> tuple[dict[str, Any], dict[str, Any]]:
    try:
        import h5py
    except ImportError as e:
        raise ImportError(
            f"{p}: reading HDF5 needs h5py (pip install h5py, Debian python3-h5py); "
            "the CSV beside it has the same data"
        ) from e
    import numpy as np
    import pandas as pd

    with h5py.File(p, "r") as f:
        meta = {k: _attr(v) for k, v in f.attrs.items()}
        cols: dict[str, Any] = {c: f[c][()] for c in COLUMNS}
        names = _attr(f["mode"].attrs.get("names", ",".join(MODES))).split(",")
    meta["columns"] = meta.get("columns", ",".join(COLUMNS)).split(",")
    meta["complete"] = bool(meta.get("complete", False))
    cols["mode"] = pd.Categorical.from_codes(cols["mode"].astype(np.int64), categories=names)
    return cols, meta


def _attr(v: Any) -> Any:
    """An HDF5 attribute as a plain Python value."""
    if isinstance(v, bytes):
        return v.decode()
    if hasattr(v, "tolist"):
        return v.tolist()
    return v


def _decode(df: pd.DataFrame) -> None:
    """Adds ``contact`` and one ``ev_<name>`` column per event bit."""
    import pandas as pd

    ev = df["events"].to_numpy()
    in_contact = (ev & EVENTS["contact"]) != 0
    df["contact"] = pd.Categorical.from_codes(in_contact.astype("int8"), ["free", "contact"])
    for name, bit in EVENTS.items():
        df[f"ev_{name}"] = (ev & bit) != 0
