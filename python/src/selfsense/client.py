"""The client of ``selfsensed``'s control socket (protocol v1, ``docs/daemon.md``).

One JSON object per line each way over a Unix stream socket. :class:`Client` keeps one
connection for its requests (each carries an ``id``, checked in the answer) and opens a
second one for each :meth:`Client.watch` stream. The daemon closes a connection that stays
idle for ``client_idle_timeout_s`` (30 s) and says so; the client then reconnects and sends
the request again (the daemon never read it), so a long-lived :class:`Client` is fine.

Values with units: see :mod:`selfsense.units` (strings such as ``"5um"`` go as written; SI
floats through :func:`~selfsense.units.metres`, :func:`~selfsense.units.volts`, ... or, where
a field has a single dimension, as plain numbers).

Reference tables (``ref {"waveform": "file"}``) are not offered: the protocol has no way to
send a table inline, only a path the daemon reads, and the daemon is to stop reading paths.
"""

from __future__ import annotations

import contextlib
import json
import os
import select
import socket
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from types import TracebackType
from typing import Any, Literal, TypeVar

_C = TypeVar("_C", bound="Closing")

from . import units
from .payloads import (
    ChannelCalibration,
    Frame,
    LatencyHistograms,
    Limits,
    ProtocolError,
    RecordingInfo,
    ScopeBatch,
    Status,
    build,
)
from .units import Dimension, Value


class Closing:
    """A context manager whose exit calls ``close()`` (the client, a watch stream, the
    simulated daemon)."""

    def close(self) -> None:
        """Release what the object holds."""

    def __enter__(self: _C) -> _C:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

__all__ = [
    "DEFAULT_SOCKET",
    "PROTOCOL_VERSION",
    "Client",
    "DaemonError",
    "Step",
    "Ramp",
    "Sine",
    "Watch",
    "Scope",
]

DEFAULT_SOCKET = "/run/selfsense/selfsensed.sock"
"""The daemon's socket when neither ``socket`` nor ``$SELFSENSE_SOCKET`` says otherwise."""
PROTOCOL_VERSION = 1
"""The protocol version this client speaks (``"v"`` of every message)."""


class DaemonError(Exception):
    """An error answer of the daemon.

    ``code`` is the daemon's (``bad-value``, ``bad-field``, ``missing-field``,
    ``unknown-field``, ``unknown-command``, ``not-permitted``, ``bad-state``, ``fault``,
    ``bad-json``, ``bad-version``, ``line-too-long``, ``internal``); ``message`` says which
    field, which value and what is allowed; ``command`` is the request's ``cmd``.
    """

    def __init__(self, code: str, message: str, command: str | None = None) -> None:
        super().__init__(f"{code}: {message}")
        self.code = code
        self.message = message
        self.command = command


@dataclass(frozen=True, slots=True)
class Step:
    """A step reference: jump to ``to`` (a level: ``"5um"``, ``metres(5e-6)``, ``"20V"``)
    after ``at`` (a time; a number is s; now when ``None``)."""

    to: Value
    at: Value | None = None

    def wire(self) -> dict[str, Any]:
        """The ``ref`` object of the request."""
        return _drop_none(
            waveform="step",
            to=units.to_wire(self.to, "ref.to"),
            at=_opt(self.at, "ref.at", Dimension.TIME),
        )


@dataclass(frozen=True, slots=True)
class Ramp:
    """A ramp from the present reference to ``to`` at ``rate`` (a level per second; a number
    is SI of ``to``'s dimension, m/s or V/s) or over ``duration`` (a time; a number is s)."""

    to: Value
    rate: Value | None = None
    duration: Value | None = None

    def wire(self) -> dict[str, Any]:
        """The ``ref`` object of the request."""
        rate_dim = None
        if isinstance(self.rate, (int, float)):
            level = units.dimension_of(self.to)
            rate_dim = level.rate if level is not None else None
        return _drop_none(
            waveform="ramp",
            to=units.to_wire(self.to, "ref.to"),
            rate=_opt(self.rate, "ref.rate", rate_dim),
            duration=_opt(self.duration, "ref.duration", Dimension.TIME),
        )


@dataclass(frozen=True, slots=True)
class Sine:
    """``offset + amplitude sin(2 pi frequency t)`` (levels; a frequency number is Hz), for
    ``cycles`` periods (forever when ``None``), then ``offset``."""

    amplitude: Value
    frequency: Value
    offset: Value | None = None
    cycles: float | None = None

    def wire(self) -> dict[str, Any]:
        """The ``ref`` object of the request."""
        return _drop_none(
            waveform="sine",
            amplitude=units.to_wire(self.amplitude, "ref.amplitude"),
            frequency=units.to_wire(self.frequency, "ref.frequency", Dimension.FREQUENCY),
            offset=_opt(self.offset, "ref.offset", units.dimension_of(self.amplitude)),
            cycles=self.cycles,
        )


@dataclass(frozen=True)
class Table:
    """A reference table, interpolated linearly: ``times_s`` (from 0, increasing) and
    ``values`` in SI units of ``signal`` (``"displacement"``, m, for control; ``"voltage"``, V,
    for observe mode). Sent inline (at most 20 000 points): the daemon opens no file."""

    signal: Literal["displacement", "voltage"]
    times_s: list[float]
    values: list[float]

    def wire(self) -> dict[str, Any]:
        """The ``ref`` object of the request."""
        return {
            "waveform": "table",
            "signal": self.signal,
            "t_s": [float(t) for t in self.times_s],
            "values": [float(v) for v in self.values],
        }


def _opt(value: Value | None, field: str, dim: Dimension | None) -> str | None:
    return None if value is None else units.to_wire(value, field, dim)


def _drop_none(**fields: Any) -> dict[str, Any]:
    return {k: v for k, v in fields.items() if v is not None}


class GraspError(RuntimeError):
    """A grasp that did not end held: ``outcome`` is ``no-object`` or ``slipped``;
    ``status`` the daemon's status then."""

    def __init__(self, outcome: str, status: Status) -> None:
        super().__init__(f"grasp: {outcome}")
        self.outcome = outcome
        self.status = status


class _Connection:
    """One socket to the daemon: lines out, JSON objects in, with a read timeout."""

    def __init__(self, path: str, timeout: float) -> None:
        self.path = path
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.sock.settimeout(timeout)
        try:
            self.sock.connect(path)
        except OSError as e:
            self.sock.close()
            raise ConnectionError(
                f"cannot connect to selfsensed at {path}: {e.strerror or e} (is the daemon "
                "running? the socket is Client(socket=...), else $SELFSENSE_SOCKET)"
            ) from e
        self.reader = self.sock.makefile("rb")

    def send(self, message: Mapping[str, Any]) -> None:
        line = json.dumps(message, separators=(",", ":"), allow_nan=False) + "\n"
        self.sock.sendall(line.encode())

    def read(self) -> dict[str, Any]:
        """The next message; :class:`ConnectionError` at EOF, :class:`TimeoutError` if none
        came within the timeout."""
        line = self.reader.readline()
        if not line:
            raise ConnectionError(f"selfsensed closed the connection ({self.path})")
        try:
            msg = json.loads(line)
        except json.JSONDecodeError as e:
            raise ProtocolError(f"not JSON from the daemon: {line[:200]!r}") from e
        if not isinstance(msg, dict) or msg.get("v") != PROTOCOL_VERSION:
            raise ProtocolError(f"not a protocol v{PROTOCOL_VERSION} message: {line[:200]!r}")
        return msg

    def closed_by_peer(self) -> bool:
        """The daemon has written (an idle notice) or closed since the last answer."""
        readable, _, _ = select.select([self.sock], [], [], 0)
        return bool(readable)

    def close(self) -> None:
        self.reader.close()
        self.sock.close()


def _error(msg: Mapping[str, Any], command: str | None) -> DaemonError:
    body = msg.get("error") or {}
    return DaemonError(str(body.get("code", "unknown")), str(body.get("message", "")), command)


class Client(Closing):
    """A connection to ``selfsensed``; a context manager (``with Client() as c:``).

    ``socket``: the daemon's socket path; default ``$SELFSENSE_SOCKET``, else
    :data:`DEFAULT_SOCKET`. ``timeout``: seconds to wait for each answer or frame. It
    connects at once: :class:`ConnectionError` when no daemon listens there.

    Every command of the protocol is a method; an error answer raises :class:`DaemonError`
    with the daemon's code and message. ``channel=None`` means every channel (``limits``:
    channel 0). Values with units are strings (``"5um"``), :class:`~selfsense.units.Quantity`
    values (``metres(5e-6)``), or plain SI numbers where the field has one dimension (see
    :mod:`selfsense.units`).

    >>> with Client() as c:                              # doctest: +SKIP
    ...     c.mode("control")
    ...     c.ref(Step("5um"))
    ...     print(c.status().channels[0].y_hat_m)
    """

    def __init__(self, socket: str | os.PathLike[str] | None = None, timeout: float = 30.0):
        self.socket = os.fspath(socket or os.environ.get("SELFSENSE_SOCKET") or DEFAULT_SOCKET)
        """The socket path in use."""
        self.timeout = timeout
        """Seconds to wait for an answer."""
        self._next_id = 1
        self._conn: _Connection | None = _Connection(self.socket, timeout)

    def close(self) -> None:
        """Close the connection (a later request opens a new one)."""
        if self._conn is not None:
            self._conn.close()
            self._conn = None

    # -- the raw exchange ---------------------------------------------------------------

    def request(self, cmd: str, **fields: Any) -> dict[str, Any]:
        """Send ``{"v": 1, "id": ..., "cmd": cmd, **fields}`` (``None`` fields left out) and
        return the answer's ``result`` object; :class:`DaemonError` for an error answer.

        Every method below goes through here; use it for commands without a method (the
        debug switches of ``daemon.debug_commands``).
        """
        msg = {"v": PROTOCOL_VERSION, "id": self._next_id, "cmd": cmd, **_drop_none(**fields)}
        self._next_id += 1
        for attempt in (1, 2):
            conn = self._connection()
            try:
                conn.send(msg)
            except BrokenPipeError:
                self.close()  # closed by the daemon (idle) before it read anything
                if attempt == 1:
                    continue
                raise
            try:
                reply = conn.read()
            except (OSError, ProtocolError):
                self.close()
                raise
            if "id" not in reply and "error" in reply:
                # Unsolicited: the daemon closed the connection (idle, too many clients).
                self.close()
                if attempt == 1 and reply["error"].get("code") == "bad-state":
                    continue  # the idle notice: the request was not read; send it again
                raise _error(reply, cmd)
            if reply.get("id") != msg["id"]:
                self.close()
                raise ProtocolError(f"answer to id {reply.get('id')}, expected {msg['id']}")
            if "error" in reply:
                raise _error(reply, cmd)
            result = reply.get("result")
            if not isinstance(result, dict):
                raise ProtocolError(f"an answer without result: {reply!r:.200}")
            return result
        raise AssertionError("unreachable")

    def _connection(self) -> _Connection:
        if self._conn is not None and self._conn.closed_by_peer():
            self.close()  # an idle notice or EOF is waiting: start afresh
        if self._conn is None:
            self._conn = _Connection(self.socket, self.timeout)
        return self._conn

    # -- the protocol's commands ----------------------------------------------------------

    def status(self) -> Status:
        """The loop's state, every channel's mode, contact and estimates, timing, recorder."""
        result = self.request("status")
        status = build(Status, result)
        status.raw.update(result)
        return status

    def mode(
        self, mode: Literal["observe", "control", "force", "off"], channel: int | None = None
    ) -> None:
        """Switch to ``observe`` (open-loop voltage), ``control`` (closed loop on y_hat),
        ``force`` (closed loop on F_hat; the model needs ``[force_control]``) or ``off``
        (0 V); bumpless: a closed loop holds the present estimate until :meth:`ref`.
        ``fault`` :class:`DaemonError` while faulted."""
        self.request("mode", mode=mode, channel=channel)

    def ref(
        self, reference: Value | Step | Ramp | Sine | Table, channel: int | None = None
    ) -> None:
        """Set the present mode's reference: a level held from now on (``"5um"`` in control,
        ``"2mN"`` in force mode, ``"20V"`` in observe, or a
        :class:`~selfsense.units.Quantity`), or a :class:`Step`, :class:`Ramp`,
        :class:`Sine` or :class:`Table`. Range-checked against the channel's limits
        (``not-permitted``); a reference for another mode than the channel's is refused
        (``bad-state``), never kept for later."""
        if isinstance(reference, (Step, Ramp, Sine, Table)):
            wire: str | dict[str, Any] = reference.wire()
        else:
            wire = units.to_wire(reference, "reference")
        self.request("ref", ref=wire, channel=channel)

    def record_start(
        self, name: str | os.PathLike[str] | None = None, format: Literal["csv", "hdf5"] = "csv"
    ) -> RecordingInfo:
        """Start recording as ``name`` under the daemon's ``recording_dir`` (``run1`` or
        ``session/run1``: relative, the daemon refuses absolute paths and ``..``; ``x`` and
        ``x.csv`` both write ``x.csv``; ``None``: a time-stamped name). The answer's
        ``path`` is where it goes. ``hdf5`` writes ``x.h5`` beside the CSV (a daemon built
        with feature hdf5)."""
        n = None if name is None else os.fspath(name)
        return build(RecordingInfo, self.request("record-start", path=n, format=format))

    def record_stop(self) -> RecordingInfo:
        """Stop recording; the closed CSV (its sidecar is complete once this returns)."""
        return build(RecordingInfo, self.request("record-stop"))

    @contextlib.contextmanager
    def recording(
        self, name: str | os.PathLike[str] | None = None, format: Literal["csv", "hdf5"] = "csv"
    ) -> Iterator[RecordingInfo]:
        """``with c.recording("run1") as rec:`` records the block (see :meth:`record_start`);
        stopped on the way out, also after an exception. Yields the started recording's
        :class:`RecordingInfo`."""
        info = self.record_start(name, format)
        try:
            yield info
        finally:
            self.record_stop()

    def reset_charge_amp(self, channel: int | None = None) -> None:
        """Discharge the charge amplifier's feedback capacitor (the observer bridges it)."""
        self.request("reset-charge-amp", channel=channel)

    def version(self) -> dict[str, Any]:
        """The daemon's version, the protocol version it speaks and its backend:
        ``{"daemon": "0.1.0", "protocol": 1, "backend": "sim"}``."""
        reply = self.request("version")
        return {k: reply[k] for k in ("daemon", "protocol", "backend")}

    def limits(self, channel: int | None = None) -> Limits:
        """The channel's limits (channel 0 when ``None``), from its model file."""
        return build(Limits, self.request("limits", channel=channel))

    def watch(
        self, rate_hz: float = 20.0, *, count: int | None = None, duration: float | None = None
    ) -> Watch:
        """Stream frames at ``rate_hz`` (1 to 50 Hz) on a connection of their own.

        Returns a :class:`Watch`, an iterator of :class:`Frame` and a context manager; it
        ends after ``count`` frames or ``duration`` seconds (wall clock) if given, else when
        closed (``close()``, the ``with`` block's end, or breaking out and dropping it).
        """
        return Watch(self.socket, self.timeout, rate_hz, count, duration)

    def scope(self, bucket_ticks: int = 20, *, count: int | None = None) -> Scope:
        """Stream every tick's extrema in buckets of ``bucket_ticks`` ticks (10 to 20000) on a
        connection of its own: a :class:`Scope`, an iterator of :class:`ScopeBatch` (about
        one per 20 ms of loop time) and a context manager; it ends after ``count`` batches if
        given, else when closed. The live scope's stream (``selfsense scope``)."""
        return Scope(self.socket, self.timeout, bucket_ticks, count)

    def shutdown(self) -> None:
        """Stop the daemon: outputs ramped to 0 V, recording closed, socket removed."""
        self.request("shutdown")

    # -- the daemon's extensions ----------------------------------------------------------

    def grasp(
        self,
        force: Value,
        speed: Value = "20um/s",
        fingers: Sequence[int] | None = None,
        max_travel: Value | None = None,
        touch: Value | None = None,
        timeout: float = 30.0,
    ) -> Status:
        """Grasp with the fingers (default: every channel) and hold ``force`` (``"2mN"``):
        each closes at ``speed`` in displacement control, switches to force control at its
        touch, and together they hold the force. Returns the status once every finger is
        ``held``; :class:`GraspError` if a finger found no object or slipped."""
        self.request(
            "grasp",
            force=units.to_wire(force, "force", Dimension.FORCE),
            speed=units.to_wire(speed, "speed", Dimension.LENGTH_RATE),
            fingers=None if fingers is None else list(fingers),
            max_travel=_opt(max_travel, "max_travel", Dimension.LENGTH),
            touch=_opt(touch, "touch", Dimension.FORCE),
        )
        chosen = list(range(len(self.status().channels))) if fingers is None else list(fingers)

        def phases(s: Status) -> list[str | None]:
            return [s.channels[f].grasp for f in chosen]

        def done(s: Status) -> bool:
            p = phases(s)
            if any(x == "no-object (returning)" for x in p):
                return False  # wait until every finger is back
            return all(x == "held" for x in p) or any(x in ("slipped", "no-object") for x in p)

        st = self.wait_status(done, timeout=timeout)
        bad = [x for x in phases(st) if x != "held"]
        if bad:
            raise GraspError(bad[0], st)
        return st

    def release(self, fingers: Sequence[int] | None = None, timeout: float = 30.0) -> Status:
        """Open a grasp: the fingers go back to where it started. Returns the status once
        no finger is in a grasp."""
        self.request("release", fingers=None if fingers is None else list(fingers))
        chosen = list(range(len(self.status().channels))) if fingers is None else list(fingers)
        return self.wait_status(
            lambda s: all(s.channels[f].grasp is None for f in chosen), timeout=timeout
        )

    def sim_contact(
        self,
        position: Value | None,
        stiffness_n_per_m: float | None = None,
        channel: int | None = None,
    ) -> None:
        """Put an object at the simulated tip at ``position`` (a number is m), of stiffness
        ``stiffness_n_per_m`` (the daemon's 2000 N/m when ``None``); ``None`` removes it.
        Simulated backend only (``not-permitted``)."""
        self.request(
            "sim-contact",
            position=_opt(position, "position", Dimension.LENGTH),
            k_env_n_per_m=stiffness_n_per_m,
            channel=channel,
        )

    def sim_fault(
        self,
        faults: Mapping[str, Any] | None,
        origin: Literal["now", "start"] = "now",
        channel: int | None = None,
    ) -> None:
        """Replace the simulated plant's fault table (``[backend.sim.plant] faults`` as a
        dict, e.g. ``{"adc_read_error": {"start_tick": 0, "ticks": 20}}``; windows count from
        now, or with ``origin="start"`` from tick 0); ``None`` clears every fault."""
        if faults is None:
            self.request("sim-fault", clear=True, channel=channel)
        else:
            self.request("sim-fault", faults=dict(faults), origin=origin, channel=channel)

    def contact_mode(
        self, mode: Literal["auto", "free", "contact"], channel: int | None = None
    ) -> None:
        """Declare the contact state to the observer: ``auto`` (detect), ``free`` (the
        self-calibration learns) or ``contact``."""
        self.request("contact-mode", mode=mode, channel=channel)

    def calibration(
        self,
        action: Literal["show", "enable", "disable", "reset"] = "show",
        channel: int | None = None,
    ) -> list[ChannelCalibration]:
        """The free-motion self-calibration: ``show`` returns each channel's parameters,
        ``enable``, ``disable`` and ``reset`` act and return ``[]``."""
        result = self.request("calibration", action=action, channel=channel)
        return [build(ChannelCalibration, c) for c in result.get("channels", [])]

    def clear_fault(self) -> None:
        """Leave the fault state: faulted channels go to ``off``."""
        self.request("clear-fault")

    def latency_histograms(self) -> LatencyHistograms:
        """The loop's latency histograms (bucket counts; difference two to get an interval)."""
        return build(LatencyHistograms, self.request("latency-histograms"))

    # -- waiting on the loop ----------------------------------------------------------------

    def wait_status(
        self, predicate: Callable[[Status], bool], timeout: float = 60.0, interval: float = 0.02
    ) -> Status:
        """Poll :meth:`status` until ``predicate`` holds; that status. :class:`TimeoutError`
        after ``timeout`` seconds."""
        deadline = time.monotonic() + timeout
        while True:
            st = self.status()
            if predicate(st):
                return st
            if time.monotonic() > deadline:
                raise TimeoutError(f"waited {timeout} s; last status {st}")
            time.sleep(interval)

    def wait_ticks(self, n: int, timeout: float = 120.0) -> Status:
        """Wait until the loop has run ``n`` more ticks (loop time, not wall time: a loaded
        machine waits longer); the status then."""
        target = (self.status().ticks or 0) + n
        return self.wait_status(lambda s: (s.ticks or 0) >= target, timeout)


class _Stream(Closing):
    """A subscription on its own connection: the request ``cmd`` with ``fields``, then one
    message a read; items are the messages' ``key`` (others are skipped), at most ``count``
    of them, until ``duration`` seconds have passed."""

    def __init__(
        self,
        socket_path: str,
        timeout: float,
        cmd: str,
        fields: dict[str, Any],
        key: str,
        count: int | None,
        duration: float | None = None,
    ) -> None:
        self._cmd, self._key, self._count = cmd, key, count
        self._deadline = None if duration is None else time.monotonic() + duration
        self._conn: _Connection | None = None
        self._conn = _Connection(socket_path, timeout)
        try:
            self._conn.send({"v": PROTOCOL_VERSION, "id": 1, "cmd": cmd, **fields})
            reply = self._conn.read()
        except BaseException:
            self.close()
            raise
        if "error" in reply:
            self.close()
            raise _error(reply, cmd)

    def _next_item(self) -> Any:
        """The next message's item; StopIteration at the count or the deadline."""
        while True:
            if self._conn is None or self._count == 0:
                self.close()
                raise StopIteration
            if self._deadline is not None and time.monotonic() >= self._deadline:
                self.close()
                raise StopIteration
            try:
                msg = self._conn.read()
            except BaseException:
                self.close()
                raise
            if "error" in msg:
                self.close()
                raise _error(msg, self._cmd)
            if self._key in msg:
                if self._count is not None:
                    self._count -= 1
                return msg[self._key]

    def close(self) -> None:
        """End the stream (closing its connection stops the daemon's side)."""
        if self._conn is not None:
            self._conn.close()
            self._conn = None

    def __del__(self) -> None:
        self.close()


class Watch(_Stream, Iterator[Frame]):
    """A stream of watch frames on its own connection (see :meth:`Client.watch`)."""

    def __init__(
        self,
        socket_path: str,
        timeout: float,
        rate_hz: float,
        count: int | None,
        duration: float | None,
    ) -> None:
        self.rate_hz = rate_hz
        """The frame rate asked for, Hz."""
        super().__init__(
            socket_path, timeout, "watch", {"rate_hz": rate_hz}, "frame", count, duration
        )

    def __iter__(self) -> Watch:
        return self

    def __next__(self) -> Frame:
        return build(Frame, self._next_item())


class Scope(_Stream, Iterator[ScopeBatch]):
    """A stream of scope batches on its own connection (see :meth:`Client.scope`)."""

    def __init__(
        self, socket_path: str, timeout: float, bucket_ticks: int, count: int | None
    ) -> None:
        self.bucket_ticks = bucket_ticks
        """Ticks per bucket."""
        super().__init__(
            socket_path, timeout, "scope", {"bucket_ticks": bucket_ticks}, "scope", count
        )

    def __iter__(self) -> Scope:
        return self

    def __next__(self) -> ScopeBatch:
        return build(ScopeBatch, self._next_item())
