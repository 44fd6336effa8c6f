"""The loader on recordings written here in the daemon's formats (crates/record): the cases a
running daemon does not produce on demand (a crash's cut line, drops, no sidecar)."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from selfsense import (
    DroppedFramesError,
    DroppedFramesWarning,
    decode_events,
    load_recording,
)
from selfsense.recording import MODES

# The columns of a recording (crates/telemetry COLUMNS), as test data.
COLUMNS = (
    "tick,t_s,channel,mode,y_ref_m,u_v,uo_v,y_hat_m,f_hat_n,y_hat_qs_m,y_true_m,f_true_n,dropped,events"
).split(",")

ROWS = [
    # tick, t_s, channel, mode, y_ref_m, u_v, uo_v, y_hat_m, f_hat_n, y_hat_qs_m, y_true_m,
    # f_true_n, dropped, events
    "10,0.0005,0,observe,nan,0.0,0.001,1.5e-9,2e-5,1e-9,1.4e-9,0.0,0,0",
    "11,0.00055,0,control,5e-6,8.25,-1.2,5.123e-6,-0.0,5e-6,5.1e-6,0.0,0,1026",
    "12,0.0006,0,control,5e-6,8.3,-1.2,5.2e-6,3e-3,5e-6,5.1e-6,3.1e-3,{dropped},2056",
]


def write(tmp_path: Path, dropped: int = 0, tail: str = "", sidecar: bool = True) -> Path:
    csv = tmp_path / "rec.csv"
    lines = [",".join(COLUMNS)] + [r.format(dropped=dropped) for r in ROWS]
    csv.write_text("\n".join(lines) + "\n" + tail)
    if sidecar:
        meta = {
            "format": "selfsense-csv-1",
            "columns": list(COLUMNS),
            # The bits these rows use, as a writer's sidecar names them.
            "events": {"slew_limited": 2, "contact": 8, "mode_change": 1024, "force_limit": 2048},
            "sample_rate_hz": 20000.0,
            "channels": [0],
            "complete": True,
            "frames": 3,
            "dropped_frames": dropped,
        }
        (tmp_path / "rec.meta.json").write_text(json.dumps(meta))
    return csv


def test_columns_modes_events(tmp_path: Path) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        rec = load_recording(write(tmp_path).with_suffix(""))  # NAME means NAME.csv
    df = rec.data
    assert list(df.columns[: len(COLUMNS)]) == list(COLUMNS)
    assert df["tick"].dtype == np.uint64 and df["events"].dtype == np.uint32
    assert list(df["mode"]) == ["observe", "control", "control"]
    assert list(df["mode"].cat.categories) == list(MODES)
    assert np.isnan(df["y_ref_m"].iloc[0])
    assert df["y_hat_m"].iloc[1] == 5.123e-6  # bit-exact
    assert list(df["contact"]) == ["free", "free", "contact"]
    assert list(df["ev_mode_change"]) == [False, True, False]  # 1026 = mode_change | slew
    assert list(df["ev_slew_limited"]) == [False, True, False]
    assert list(df["ev_force_limit"]) == [False, False, True]  # 2056 = force_limit | contact
    assert decode_events(2056, rec.events) == ["contact", "force_limit"]
    assert {f"ev_{n}" for n in rec.events} <= set(df.columns)
    assert rec.dropped_frames == 0 and rec.complete and rec.sample_rate_hz == 20000.0
    assert len(rec.channel(0)) == 3 and rec.channel(1).empty


def test_dropped_frames_warn_raise_or_ignore(tmp_path: Path) -> None:
    csv = write(tmp_path, dropped=4)
    with pytest.warns(DroppedFramesWarning, match="4 frames dropped"):
        rec = load_recording(csv)
    assert rec.dropped_frames == 4 and rec.warnings
    with pytest.raises(DroppedFramesError, match="4 frames dropped"):
        load_recording(csv, on_dropped="raise")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert load_recording(csv, on_dropped="ignore").dropped_frames == 4


def test_a_crashed_recording(tmp_path: Path) -> None:
    # kill -9: a cut last line, the sidecar of the start, the drops counted from the rows.
    csv = write(tmp_path, dropped=2, tail="13,0.00065,0,cont", sidecar=False)
    with pytest.warns(UserWarning) as caught:
        rec = load_recording(csv)
    messages = [str(w.message) for w in caught]
    assert any("truncated" in m for m in messages) and any("no sidecar" in m for m in messages)
    assert len(rec.data) == 3 and rec.dropped_frames == 2 and not rec.complete


def test_unknown_mode_is_refused(tmp_path: Path) -> None:
    csv = write(tmp_path)
    csv.write_text(csv.read_text().replace("observe", "hover"))
    with pytest.raises(ValueError, match="unknown mode"):
        load_recording(csv)


def test_hdf5_layout(tmp_path: Path) -> None:
    # The layout of selfsense-record's Hdf5Recorder (crates/record/src/hdf5.rs).
    h5py = pytest.importorskip("h5py")
    csv = load_recording(write(tmp_path)).data
    path = tmp_path / "rec.h5"
    with h5py.File(path, "w") as f:
        for c in COLUMNS:
            values = csv[c].cat.codes.to_numpy().astype(np.uint8) if c == "mode" else csv[c]
            ds = f.create_dataset(c, data=np.asarray(values), maxshape=(None,), chunks=True)
            if c == "mode":
                ds.attrs["names"] = "off,observe,control,fault"
        f.attrs["format"] = "selfsense-hdf5-1"
        f.attrs["columns"] = ",".join(COLUMNS)
        f.attrs["events"] = "slew_limited=2,contact=8,mode_change=1024,force_limit=2048"
        f.attrs["sample_rate_hz"] = 20000.0
        f.attrs["channels"] = np.array([0], dtype=np.uint8)
        f.attrs["complete"] = np.uint8(1)
        f.attrs["dropped_frames"] = np.uint64(0)
    rec = load_recording(path)
    assert rec.complete and rec.channels == [0] and rec.sample_rate_hz == 20000.0
    assert rec.meta["columns"] == list(COLUMNS)
    assert rec.events == {"slew_limited": 2, "contact": 8, "mode_change": 1024, "force_limit": 2048}
    pd.testing.assert_frame_equal(rec.data, csv)
