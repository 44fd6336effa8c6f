"""The daemon's answers and watch frames as typed dataclasses.

Field names are the wire's (``crates/proto/src/status.rs``): SI values with the unit in the
name (``y_hat_m`` m, ``f_hat_n`` N, ``u_v`` V, ``*_ns`` nanoseconds). A float the daemon sends
as ``null`` (a diverged estimate) is ``nan``; ``y_ref_m`` is ``None`` outside control.
Fields a newer daemon adds are ignored here (:attr:`Status.raw` keeps the whole answer).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import types
import typing
from dataclasses import dataclass, field
from typing import Any, TypeVar

__all__ = [
    "ProtocolError",
    "LoopState",
    "ChannelStatus",
    "LatencySummary",
    "LoopTiming",
    "RealtimeGrant",
    "RecordingInfo",
    "CalibrationState",
    "Status",
    "Limits",
    "CalibrationParameter",
    "ChannelCalibration",
    "LatencyHistograms",
    "WatchCalibration",
    "WatchChannel",
    "Frame",
    "MinMax",
    "ScopeChannel",
    "ScopeBatch",
]


class ProtocolError(Exception):
    """A line from the daemon that is not a message of protocol v1."""


@dataclass(frozen=True, slots=True)
class LoopState:
    """The loop's lifecycle: ``configured``, ``inactive``, ``active`` or ``fault``."""

    state: str
    reason: str | None = None
    """Why the loop is in fault (``state == "fault"`` only)."""


@dataclass(frozen=True, slots=True)
class ChannelStatus:
    """One channel of :class:`Status`."""

    channel: int
    mode: str
    """``observe``, ``control``, ``force`` or ``off`` (a faulted channel reports ``off``)."""
    contact: str
    """The observer's contact state: ``free`` or ``contact``."""
    contact_weight: float
    y_ref_m: float | None
    """Displacement reference, m; ``None`` when not in control."""
    y_hat_m: float
    """Estimated displacement, m."""
    f_hat_n: float
    """Estimated force, N."""
    u_v: float
    """Voltage on the piezo, V."""
    uo_v: float
    """Charge-amplifier output, V."""
    fault: str | None
    """Why the channel is in fault, if it is."""
    grasp: str | None = None
    """Where the finger is in a grasp (``approach``, ``touched``, ``squeeze``, ``held``,
    ``slipped``, ``no-object``, ``releasing``); ``None``: no grasp."""
    f_ref_n: float | None = None
    """Force reference, N; ``None`` when not in force mode."""


@dataclass(frozen=True, slots=True)
class LatencySummary:
    """One latency histogram of the loop, ns (percentiles: their bucket's upper edge)."""

    count: int
    min_ns: int
    p50_ns: int
    p99_ns: int
    p999_ns: int
    p9999_ns: int
    max_ns: int
    mean_ns: float


@dataclass(frozen=True, slots=True)
class LoopTiming:
    """Timing of the real-time loop."""

    period_ns: int
    ticks: int
    overruns: int
    skipped_periods: int
    consecutive_overruns: int
    max_consecutive_overruns: int
    wake_lateness: LatencySummary
    """Wake time minus deadline."""
    compute: LatencySummary
    """End of the tick minus wake time."""


@dataclass(frozen=True, slots=True)
class RealtimeGrant:
    """What the loop thread was granted at start-up."""

    preempt_rt: bool
    sched_fifo_priority: int | None
    memory_locked: bool
    cpus: list[int] | None
    stack_prefaulted_kib: int
    refusals: list[str]
    """One sentence per thing asked for and refused."""


@dataclass(frozen=True, slots=True)
class RecordingInfo:
    """A recording: the CSV's path and the format (``csv``, or ``hdf5``: the CSV plus ``.h5``)."""

    path: str
    format: str


@dataclass(frozen=True, slots=True)
class CalibrationState:
    """The state of a channel's free-motion self-calibration."""

    configured: bool
    """The model has an ``[observer.calibration]`` (false: nothing else is meaningful)."""
    enabled: bool
    learns: str
    """When it learns: ``declared-free`` or ``auto-free``."""
    updates: int
    """Blocks learnt from since start or the last reset."""
    applies: str = dataclasses.field(default="", kw_only=True)
    """Whether the corrections apply: ``applied``, ``fading in (40 %)`` or ``applies after
    20 s of free moves (12.3 s so far)`` (the excitation check; empty from ``calibration
    show``, which gives the numbers)."""


@dataclass(frozen=True, slots=True)
class Status:
    """The answer to ``status``: the protocol's report and the daemon's extra fields."""

    loop_state: LoopState
    sample_rate_hz: float
    channels: list[ChannelStatus]
    timing: LoopTiming | None
    realtime: RealtimeGrant | None
    recording: RecordingInfo | None
    """The recording in progress, if any."""
    telemetry_dropped: int
    """Telemetry frames dropped since start (ring full)."""
    backend: str | None = None
    """``sim`` or ``comedi``."""
    ticks: int | None = None
    """The loop's heartbeat: ticks run."""
    modes: list[str] | None = None
    """Each channel's mode as recorded: ``off``, ``observe``, ``control`` or ``fault``."""
    frames_tick: int | None = None
    """The tick of the latest frame the channel rows come from (``ticks`` minus it: how far
    the daemon's logger is behind its loop; on a loaded machine up to a second of frames)."""
    recording_error: str | None = None
    last_recording: str | None = None
    recording_hdf5: str | None = None
    compute_delay_us: int | None = None
    logger_stall_ms: int | None = None
    sim_faults: list[Any] | None = None
    """Per channel ``None``, ``{"source": "config"}`` or the last ``sim-fault`` table."""
    calibration: list[CalibrationState] | None = None
    raw: dict[str, Any] = field(default_factory=dict, repr=False, compare=False)
    """The whole answer as the daemon sent it."""

    @property
    def fault(self) -> str | None:
        """Why the loop is in fault, ``None`` when it is not."""
        return self.loop_state.reason if self.loop_state.state == "fault" else None


@dataclass(frozen=True, slots=True)
class Limits:
    """A channel's limits, from its model file (read only)."""

    u_max_v: float
    slew_v_per_s: float
    y_ref_min_m: float
    y_ref_max_m: float
    ramp_down_v_per_s: float
    f_ref_max_n: float | None = None
    """Largest |F_ref| of the force mode, N; ``None`` without force control."""


@dataclass(frozen=True, slots=True)
class CalibrationParameter:
    """One adapted parameter: ``play[i]``, ``lag 2 s`` or ``leakage``; relative values."""

    name: str
    value: float
    sd: float


@dataclass(frozen=True, slots=True)
class ChannelCalibration(CalibrationState):
    """One channel's self-calibration with its parameters (``calibration show``)."""

    channel: int
    parameters: list[CalibrationParameter]
    excited_s: float = 0.0
    """Seconds of free motion with the voltage moving learnt from (the excitation check)."""
    apply_after_s: float = 0.0
    """How many of those seconds the corrections wait for."""
    applied: float = 0.0
    """The weight the corrections apply with: 0 before the check passes, 1 once faded in."""


@dataclass(frozen=True, slots=True)
class LatencyHistograms:
    """The loop's latency histograms: non-empty buckets ``(lowest ns, highest ns, count)``.

    The counts only grow: two answers differenced give the ticks between them.
    """

    period_ns: int
    ticks: int
    overruns: int
    wake_lateness: list[tuple[int, int, int]]
    compute: list[tuple[int, int, int]]


@dataclass(frozen=True, slots=True)
class WatchCalibration:
    """A channel's self-calibration in a watch :class:`Frame` (at most 0.1 s old): the
    parameters in the order of ``calibration()``'s, without their names."""

    enabled: bool
    updates: int
    """1 ms blocks learnt from since start or the last reset."""
    excited_s: float
    """Seconds of free motion with the voltage moving learnt from (the excitation check)."""
    applied: float
    """The weight the corrections apply with: 0 before the check passes, 1 once faded in."""
    values: list[float]
    """Each play's relative weight correction, each lag's coefficient, the leakage's."""
    sd: list[float]
    """Their standard deviations."""


@dataclass(frozen=True, slots=True)
class WatchChannel:
    """One channel of a watch :class:`Frame`."""

    channel: int
    y_ref_m: float | None
    """Displacement reference, m; ``None`` when not controlling."""
    y_hat_m: float
    f_hat_n: float
    u_v: float
    uo_v: float
    contact: str
    """``free`` or ``contact``."""
    f_ref_n: float | None = None
    """Force reference, N; ``None`` when not in force mode."""
    calibration: WatchCalibration | None = None
    """The channel's self-calibration; ``None`` when its model has none."""


@dataclass(frozen=True, slots=True)
class Frame:
    """A frame streamed by ``watch``, decimated from the loop's telemetry."""

    tick: int
    t_s: float
    """Loop time of the sample, s."""
    channels: list[WatchChannel]
    dropped: int
    """Telemetry frames dropped since the previous frame sent to this watcher."""


@dataclass(frozen=True, slots=True)
class MinMax:
    """One signal's minimum and maximum in each bucket of a :class:`ScopeBatch` (NaN where the
    signal has no value: y_ref outside control, the truth on a bench)."""

    min: list[float]
    max: list[float]


@dataclass(frozen=True, slots=True)
class ScopeChannel:
    """One channel's buckets in a :class:`ScopeBatch`; every list has ``buckets`` entries."""

    channel: int
    mode: list[str]
    """The mode at each bucket's last tick (``fault`` included)."""
    events: list[int]
    """The OR of each bucket's event bits."""
    y_ref_m: MinMax
    f_ref_n: MinMax
    """Force reference, N (NaN outside force control)."""
    y_hat_m: MinMax
    f_hat_n: MinMax
    u_v: MinMax
    y_true_m: MinMax
    f_true_n: MinMax


@dataclass(frozen=True, slots=True)
class ScopeBatch:
    """Consecutive buckets of every tick's extrema, streamed by ``scope`` (``docs/scope.md``)."""

    first_tick: int
    """The first tick of the first bucket; bucket i starts at ``first_tick + i * bucket_ticks``."""
    bucket_ticks: int
    t0_s: float
    buckets: int
    channels: list[ScopeChannel]
    frames_dropped: int
    """Telemetry frames the loop dropped within these buckets."""
    batches_dropped: int
    """Batches this subscriber's queue in the daemon dropped since its previous batch."""


T = TypeVar("T")


def build(cls: type[T], obj: Any) -> T:
    """``cls`` (a dataclass of this module) from its JSON object; :class:`ProtocolError` if
    a field without default is absent or has the wrong shape."""
    try:
        return typing.cast(T, _build(cls, obj))
    except (TypeError, ValueError, KeyError, AttributeError) as e:
        raise ProtocolError(f"not a {cls.__name__}: {e}: {obj!r:.300}") from e


@functools.cache
def _fields(cls: type) -> list[tuple[str, Any, bool]]:
    """A dataclass's fields: (name, type, required); resolving the types is slow, so once."""
    hints = typing.get_type_hints(cls)
    return [
        (f.name, hints[f.name], f.default is f.default_factory is dataclasses.MISSING)
        for f in dataclasses.fields(cls)
    ]


def _build(tp: Any, value: Any) -> Any:
    if tp is float:
        return math.nan if value is None else float(value)
    if tp in (int, str, bool):
        if not isinstance(value, tp):
            raise TypeError(f"{value!r} is not {tp.__name__}")
        return value
    if dataclasses.is_dataclass(tp):
        kwargs = {}
        for name, hint, required in _fields(tp):
            if name in value:
                kwargs[name] = _build(hint, value[name])
            elif required:
                raise KeyError(f"field '{name}' is missing")
        return tp(**kwargs)
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (types.UnionType, typing.Union):
        if value is None:
            return None
        (inner,) = (a for a in args if a is not type(None))
        return _build(inner, value)
    if origin is list:
        return [_build(args[0], v) for v in value]
    if origin is tuple:
        return tuple(_build(a, v) for a, v in zip(args, value, strict=True))
    return value
