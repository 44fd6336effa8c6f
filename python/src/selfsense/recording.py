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
``ev_<name>``   --       one boolean column per bit of ``Recording.events`` (``ev_clamped``, ...)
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
    "MODES",
    "Recording",
    "DroppedFramesError",
    "DroppedFramesWarning",
    "decode_events",
    "load_recording",
]

MODES = ("off", "observe", "control", "fault", "force")
"""The mode names by code, as a recording's sidecar lists them (``modes``; in HDF5 the
``mode`` dataset's ``names``), here for recordings written before the sidecar had them."""

_INTEGERS = {"tick": "uint64", "channel": "uint8", "dropped": "uint32", "events": "uint32"}
"""The integer columns and their types; ``mode`` is text (a category); every other column
of a recording is a float in SI units (the names say which: ``_m``, ``_v``, ``_n``, ``_s``)."""

_REQUIRED = ("tick", "t_s", "channel", "mode", "u_v", "uo_v", "y_hat_m", "f_hat_n", "events")
"""The columns the loader needs; the rest are taken as the recording names them."""


class DroppedFramesWarning(UserWarning):
    """A recording has gaps: frames were dropped."""


class DroppedFramesError(ValueError):
    """A recording has gaps and ``on_dropped="raise"`` was asked for."""


def decode_events(bits: int, events: dict[str, int]) -> list[str]:
    """The names of the event bits set in ``bits``, e.g. ``['contact', 'force_limit']``, by
    a recording's table (``Recording.events``)."""
    return [name for name, bit in events.items() if bits & bit]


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
    events: dict[str, int] = field(default_factory=dict)
    """The ``events`` column's bits by name, from the recording itself (its sidecar's
    ``events``, the HDF5 root attribute ``events``): the writer's table, not a copy."""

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
    modes = tuple(meta.get("modes") or MODES)
    bad = set(df["mode"].cat.categories) - set(modes)
    if bad:
        raise ValueError(f"{p}: unknown mode(s) {sorted(bad)}: the recording knows {modes}")
    df["mode"] = df["mode"].cat.set_categories(modes)
    events = _event_table(meta)
    if not events:
        notes.append(
            f"{p}: its sidecar has no event table (a recording older than the table): the "
            "events column is left undecoded"
        )
    _decode(df, events)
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
    return Recording(
        path=p, data=df, meta=meta, dropped_frames=dropped, warnings=notes, events=events
    )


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
    with open(p, "rb") as f:
        names = f.readline().decode("utf-8", "replace").strip().split(",")
    missing = [c for c in _REQUIRED if c not in names]
    if missing:
        raise ValueError(f"{p}: columns {names} lack {missing}: not a selfsense recording")
    dtypes = {c: _INTEGERS.get(c, "category" if c == "mode" else "float64") for c in names}
    df = pd.read_csv(source, dtype=dtypes, float_precision="round_trip")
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
        if isinstance(meta.get("events"), str):
            meta["events"] = {
                n: int(b) for n, b in (kv.split("=") for kv in meta["events"].split(",") if kv)
            }
        names = _attr(f.attrs.get("columns", "")).split(",")
        missing = [c for c in _REQUIRED if c not in names]
        if missing:
            raise ValueError(f"{p}: its columns attribute lacks {missing}: not a recording")
        cols: dict[str, Any] = {c: f[c][()] for c in names}
        modes = _attr(f["mode"].attrs.get("names", ",".join(MODES))).split(",")
    meta["columns"] = names
    meta["complete"] = bool(meta.get("complete", False))
    cols["mode"] = pd.Categorical.from_codes(cols["mode"].astype(np.int64), categories=modes)
    return cols, meta


def _attr(v: Any) -> Any:
    """An HDF5 attribute as a plain Python value."""
    if isinstance(v, bytes):
        return v.decode()
    if hasattr(v, "tolist"):
        return v.tolist()
    return v


def _event_table(meta: dict[str, Any]) -> dict[str, int]:
    """The recording's event bits by name (its sidecar's ``events``), empty if it has none."""
    table = meta.get("events") or {}
    return {str(k): int(v) for k, v in table.items()}


def _decode(df: pd.DataFrame, events: dict[str, int]) -> None:
    """Adds ``contact`` and one ``ev_<name>`` column per event bit of ``events``."""
    import pandas as pd

    ev = df["events"].to_numpy()
    if "contact" in events:
        in_contact = (ev & events["contact"]) != 0
        df["contact"] = pd.Categorical.from_codes(in_contact.astype("int8"), ["free", "contact"])
    for name, bit in events.items():
        df[f"ev_{name}"] = (ev & bit) != 0
