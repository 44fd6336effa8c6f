"""The client against the real daemon on the simulated plant. Waits count loop ticks or poll
the status with generous timeouts; nothing asserts timing beyond loose sanity."""

from __future__ import annotations

import math
import statistics
import time

import numpy as np
import pytest

import selfsense
from selfsense import DaemonError, Ramp, Sine, Step, Table, load_recording, metres, volts

from .conftest import IDLE_TIMEOUT_S

TICKS_PER_S = 20_000


def near(target_m: float, tol_m: float = 0.3e-6):
    """A status predicate: channel 0's y_hat within ``tol_m`` of ``target_m``."""
    return lambda s: abs(s.channels[0].y_hat_m - target_m) < tol_m


def test_status_round_trip(client: selfsense.Client, capsys: pytest.CaptureFixture[str]) -> None:
    st = client.status()
    assert st.backend == "sim"
    assert st.loop_state.state == "active" and st.fault is None
    assert st.sample_rate_hz == 20_000.0
    assert [c.channel for c in st.channels] == [0]
    ch = st.channels[0]
    assert ch.mode == "observe" and ch.contact == "free" and ch.y_ref_m is None
    assert np.isfinite([ch.y_hat_m, ch.f_hat_n, ch.u_v, ch.uo_v]).all()
    assert st.timing is not None and st.timing.period_ns == 50_000
    assert st.timing.ticks > 0 and st.ticks is not None and st.ticks > 0
    assert st.raw["kind"] == "status"

    # The round trip of a typed status (the target is below 1 ms at the median).
    times = []
    for _ in range(300):
        t0 = time.perf_counter()
        client.status()
        times.append(time.perf_counter() - t0)
    times.sort()
    median, p99 = statistics.median(times), times[int(0.99 * len(times))]
    with capsys.disabled():
        print(f"\nstatus round trip: median {median * 1e3:.3f} ms, p99 {p99 * 1e3:.3f} ms")
    assert median < 1.0  # sanity only: a second per status would be broken


def test_version(client: selfsense.Client) -> None:
    v = client.version()
    assert v["protocol"] == 1 and v["backend"] == "sim" and v["daemon"].count(".") == 2


def test_step_in_control_moves_y_hat_to_the_reference(client: selfsense.Client) -> None:
    client.mode("control")
    client.contact_mode("free")
    client.ref(Step("5um"))
    st = client.wait_status(near(5e-6))
    assert st.channels[0].mode == "control"
    assert st.channels[0].y_ref_m == pytest.approx(5e-6)
    # SI through the helper, a delayed step (a number is seconds).
    client.ref(Step(metres(2e-6), at=0.05))
    st = client.wait_status(near(2e-6))
    assert st.channels[0].y_ref_m == pytest.approx(2e-6)


def test_ramp_and_sine_references(client: selfsense.Client) -> None:
    client.mode("control")
    client.contact_mode("free")
    client.ref(Ramp("4um", rate=1e-4))  # 100 um/s: a number is SI of to's dimension
    client.wait_status(near(4e-6))
    client.ref(Ramp(metres(1e-6), duration="50ms"))
    client.wait_status(near(1e-6))
    client.ref(Sine("1um", frequency=5, offset=metres(3e-6), cycles=1))
    client.wait_status(near(3e-6, 0.2e-6), timeout=60)  # back at the offset after a period
    # Observe: a voltage level as an SI Quantity.
    client.mode("observe")
    client.ref(volts(10))
    st = client.wait_status(lambda s: abs(s.channels[0].u_v - 10) < 0.5)
    assert st.channels[0].mode == "observe"


def test_bad_requests_raise_the_daemons_error(client: selfsense.Client) -> None:
    with pytest.raises(DaemonError) as e:
        client.ref("5")
    assert e.value.code == "bad-value"
    assert e.value.message == "reference '5' has no unit: write e.g. 5um"
    assert e.value.command == "ref"
    with pytest.raises(DaemonError) as e:
        client.ref(Step("80um"))
    assert e.value.code == "not-permitted" and "outside the model's range" in e.value.message
    with pytest.raises(DaemonError) as e:
        client.mode("control", channel=3)
    assert e.value.code == "bad-value" and "channel 3" in e.value.message
    with pytest.raises(DaemonError) as e:
        client.watch(200)
    assert e.value.code == "bad-value" and "rate_hz" in e.value.message
    with pytest.raises(DaemonError) as e:
        client.sim_fault({"no_such_fault": {}})
    assert e.value.code == "bad-value"
    with pytest.raises(DaemonError) as e:
        client.request("no-such-command")
    assert e.value.code == "unknown-command" and "sim-contact" in e.value.message
    # A bare number for a level never reaches the daemon: it could be m or V.
    with pytest.raises(TypeError, match="metres"):
        client.ref(5e-6)
    # The connection is still usable.
    assert client.status().loop_state.state == "active"


def test_watch_delivers_frames_at_the_rate(client: selfsense.Client) -> None:
    rate, seconds = 20, 2.0
    with client.watch(rate, duration=seconds) as frames:
        got = list(frames)
    expected = rate * seconds
    # Loose: a loaded machine runs the loop late (fewer frames), never early.
    assert 0.25 * expected <= len(got) <= expected + 5, len(got)
    every = TICKS_PER_S // rate  # the frames are decimated in loop ticks
    steps = np.diff([f.tick for f in got])
    assert (steps % every == 0).all() and (steps > 0).all(), steps
    assert np.mean(steps == every) > 0.5, steps
    f = got[-1]
    assert [c.channel for c in f.channels] == [0] and f.channels[0].contact == "free"
    # The shipped model has a self-calibration: each frame carries it (15 plays, 6 lags,
    # the leakage), each parameter with a deviation within its prior.
    cal = f.channels[0].calibration
    assert cal is not None and cal.enabled
    assert len(cal.values) == len(cal.sd) == 22
    assert all(0.0 < s <= 0.75 for s in cal.sd), cal.sd
    assert len(list(client.watch(50, count=7))) == 7


def test_scope_streams_every_ticks_extrema_in_consecutive_buckets(
    client: selfsense.Client,
) -> None:
    with client.scope(20, count=10) as batches:
        got = list(batches)
    assert len(got) == 10
    for a, b in zip(got, got[1:]):
        # Consecutive batches follow each other unless a batch was dropped (counted).
        if b.batches_dropped == 0:
            assert b.first_tick == a.first_tick + a.buckets * a.bucket_ticks
    for b in got:
        assert b.bucket_ticks == 20 and b.first_tick % 20 == 0 and b.frames_dropped == 0
        (ch,) = b.channels
        assert len(ch.mode) == len(ch.events) == len(ch.y_hat_m.min) == b.buckets
        assert all(lo <= hi for lo, hi in zip(ch.y_hat_m.min, ch.y_hat_m.max))
        assert all(math.isnan(v) for v in ch.y_ref_m.min)  # no reference in observe
    with pytest.raises(selfsense.DaemonError) as e:
        client.scope(5)
    assert e.value.code == "bad-value" and "10 to 20000" in e.value.message


def test_recording_then_load(client: selfsense.Client, daemon: selfsense.SimDaemon) -> None:
    path = daemon.dir / "steps.csv"
    with client.recording("steps") as info:
        assert client.status().recording == info
        client.mode("control")
        client.contact_mode("free")
        client.ref(Step("3um"))
        client.wait_ticks(6_000)
    assert info.path == str(path) and info.format == "csv"
    # A table travels inline and the loop follows it.
    client.ref(Table("displacement", [0.0, 0.05, 0.1], [3e-6, 4e-6, 4e-6]))
    client.wait_ticks(4_000)
    assert client.status().channels[0].y_ref_m == pytest.approx(4e-6)
    assert client.status().recording is None
    rec = load_recording(info.path)
    df = rec.data
    assert rec.complete and rec.dropped_frames == 0 and rec.warnings == []
    assert len(df) >= 6_000 and len(df) == rec.meta["frames"]
    assert rec.channels == [0] and rec.sample_rate_hz == 20_000.0
    assert (np.diff(df["tick"].to_numpy().astype(np.int64)) == 1).all()
    assert set(df["mode"].unique()) == {"observe", "control"}
    assert df["ev_mode_change"].sum() >= 1
    # The event table comes from the daemon's sidecar, every bit of it.
    assert rec.events["contact"] == 8 and rec.events["runaway_guard"] == 1 << 16
    control = df[df["mode"] == "control"]
    assert control["y_ref_m"].iloc[-1] == pytest.approx(3e-6)
    assert abs(control["y_hat_m"].iloc[-1] - 3e-6) < 0.3e-6
    assert np.isfinite(df["y_true_m"]).all()  # the simulated plant records the truth
    assert (df["contact"] == "free").all()


def test_hdf5_recording_loads_like_the_csv(
    client: selfsense.Client, daemon: selfsense.SimDaemon
) -> None:
    pytest.importorskip("h5py")
    path = daemon.dir / "both.csv"
    try:
        client.record_start("both", format="hdf5")
    except DaemonError as e:
        assert e.code == "not-permitted"
        pytest.skip(f"this selfsensed has no HDF5: {e.message[:60]}...")
    client.wait_ticks(2_000)
    client.record_stop()
    csv, h5 = load_recording(path), load_recording(path.with_suffix(".h5"))
    assert h5.complete and h5.dropped_frames == 0 and len(h5.data) == len(csv.data)
    assert h5.meta["sample_rate_hz"] == 20_000.0 and h5.channels == [0]
    for column in ("tick", "mode", "y_hat_m", "events", "contact"):
        assert (h5.data[column].to_numpy() == csv.data[column].to_numpy()).all(), column


def test_sim_contact_is_detected(client: selfsense.Client) -> None:
    client.mode("control")
    client.contact_mode("free")
    client.ref(Step("10um"))
    client.wait_status(near(10e-6))
    client.contact_mode("auto")
    client.sim_contact("8um", stiffness_n_per_m=2000)  # the tip at 10 um presses it
    st = client.wait_status(lambda s: s.channels[0].contact == "contact")
    st = client.wait_ticks(4_000)
    assert st.channels[0].contact == "contact"
    assert st.channels[0].f_hat_n > 0.5e-3  # about 4 mN pressed
    client.sim_contact(None)
    client.wait_status(lambda s: s.channels[0].contact == "free")


def test_force_mode_holds_a_force_and_refuses_a_reference_of_another_mode(
    client: selfsense.Client,
) -> None:
    client.mode("observe")
    client.sim_contact("3um", stiffness_n_per_m=1000)
    client.ref("5V")
    client.wait_ticks(2_000)
    with pytest.raises(DaemonError) as e:
        client.ref("8um")  # a displacement needs control mode: refused, not kept
    assert e.value.code == "bad-state" and "selfsense mode control" in e.value.message
    assert client.limits().f_ref_max_n == pytest.approx(4e-3)
    client.mode("force")
    client.ref(Ramp("2mN", rate="10mN/s"))
    st = client.wait_status(
        lambda s: s.channels[0].f_ref_n == 2e-3 and abs(s.channels[0].f_hat_n - 2e-3) < 0.1e-3,
        timeout=30,
    )
    assert st.channels[0].mode == "force"
    assert st.channels[0].f_ref_n == pytest.approx(2e-3)
    assert st.channels[0].y_ref_m is None
    client.mode("control")  # bumpless: holds the position the force left
    st = client.wait_ticks(2_000)
    assert st.channels[0].mode == "control" and st.channels[0].f_ref_n is None
    assert abs(st.channels[0].f_hat_n - 2e-3) < 0.3e-3
    client.sim_contact(None)


def test_extensions(client: selfsense.Client) -> None:
    limits = client.limits()
    assert limits.u_max_v > 0 and limits.y_ref_min_m < 0 < limits.y_ref_max_m
    (cal,) = client.calibration()
    assert cal.channel == 0 and cal.configured
    assert any(p.name == "leakage" for p in cal.parameters)
    assert client.calibration("disable") == []
    # The RT thread publishes the calibration's state every 0.1 s.
    client.wait_status(lambda s: not s.calibration[0].enabled)
    client.calibration("enable")
    client.wait_status(lambda s: s.calibration[0].enabled)
    h = client.latency_histograms()
    assert h.period_ns == 50_000 and h.ticks > 0 and sum(c for _, _, c in h.compute) > 0
    client.sim_fault({"adc_read_error": {"start_tick": 0, "ticks": 2}})
    assert client.status().sim_faults[0]["source"] == "socket"
    client.sim_fault(None)
    assert client.status().sim_faults == [None]
    client.reset_charge_amp()


def test_idle_connection_is_reopened(client: selfsense.Client) -> None:
    client.status()
    time.sleep(IDLE_TIMEOUT_S + 0.5)  # the daemon closes the idle connection
    assert client.status().loop_state.state == "active"


def test_shutdown_stops_the_daemon(tmp_path) -> None:
    from .conftest import MODEL, _binary

    d = selfsense.SimDaemon(MODEL, binary=_binary(), directory=tmp_path)
    with d.client() as c:
        c.shutdown()
    assert d.process.wait(60) == 0
    assert not d.socket.exists()
    with pytest.raises(ConnectionError, match="cannot connect"):
        selfsense.Client(d.socket)
