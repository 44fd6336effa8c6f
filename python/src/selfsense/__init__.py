"""selfsense from Python: the client of ``selfsensed``'s control socket and the loader of its
recordings.

- :class:`Client`: every command of the socket protocol (``docs/daemon.md``) as a method,
  answers as dataclasses (:class:`Status`, :class:`Frame`, ...), errors as
  :class:`DaemonError`; :meth:`Client.watch` streams frames, :meth:`Client.recording`
  records a block.
- :mod:`selfsense.units`: values with units (``"5um"``, ``metres(5e-6)``).
- :func:`load_recording`: a recording (CSV, or HDF5 with h5py) as a pandas DataFrame in SI,
  modes, contact and event bits decoded, dropped frames checked.
- :class:`SimDaemon`: a ``selfsensed`` on the simulated plant in a temporary directory.

Example::

    import selfsense

    with selfsense.Client() as c:
        c.mode("control")
        with c.recording("/tmp/steps.csv") as rec:
            c.ref(selfsense.Step("5um"))
            c.wait_ticks(4000)
    selfsense.load_recording(rec.path).data[["t_s", "y_ref_m", "y_hat_m"]]
"""

from .client import (
    DEFAULT_SOCKET,
    Client,
    DaemonError,
    GraspError,
    Ramp,
    Scope,
    Sine,
    Step,
    Table,
    Watch,
)
from .payloads import (
    CalibrationParameter,
    CalibrationState,
    ChannelCalibration,
    ChannelStatus,
    Frame,
    LatencyHistograms,
    LatencySummary,
    Limits,
    LoopState,
    LoopTiming,
    ProtocolError,
    RealtimeGrant,
    MinMax,
    RecordingInfo,
    ScopeBatch,
    ScopeChannel,
    Status,
    WatchCalibration,
    WatchChannel,
)
from .recording import (
    MODES,
    DroppedFramesError,
    DroppedFramesWarning,
    Recording,
    decode_events,
    load_recording,
)
from .sim import SimDaemon
from .units import (
    Quantity,
    UnitError,
    hertz,
    metres,
    metres_per_second,
    newtons,
    seconds,
    volts,
    volts_per_second,
)

__version__ = "0.1.0"

__all__ = [
    "DEFAULT_SOCKET",
    "MODES",
    "CalibrationParameter",
    "CalibrationState",
    "ChannelCalibration",
    "ChannelStatus",
    "Client",
    "DaemonError",
    "GraspError",
    "DroppedFramesError",
    "DroppedFramesWarning",
    "Frame",
    "LatencyHistograms",
    "LatencySummary",
    "Limits",
    "LoopState",
    "LoopTiming",
    "MinMax",
    "ProtocolError",
    "Quantity",
    "Ramp",
    "RealtimeGrant",
    "Recording",
    "RecordingInfo",
    "Scope",
    "ScopeBatch",
    "ScopeChannel",
    "SimDaemon",
    "Sine",
    "Table",
    "Status",
    "Step",
    "UnitError",
    "Watch",
    "WatchCalibration",
    "WatchChannel",
    "decode_events",
    "hertz",
    "load_recording",
    "metres",
    "metres_per_second",
    "newtons",
    "seconds",
    "volts",
    "volts_per_second",
]
