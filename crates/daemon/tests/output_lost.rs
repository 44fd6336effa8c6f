//! Row R6 of `docs/safety.md` on the real daemon: persistent DAC write errors (the simulated
//! plant's `faults.dac_write_error`) fault the engine, which reports its outputs lost; the
//! daemon tries the safe state once, logs an error naming the hardware interlock, closes the
//! recording, removes the socket and exits 5.

mod common;

use common::{assert_ticks_accounted, read_recording, selfsense, serial, Daemon, Opts};
use selfsense_telemetry::{events, Mode};

/// The first failed write: 4 s into the run, time enough to start the recording.
const FAULT_TICK: u64 = 80_000;

fn start_with_plant_faults() -> Daemon {
    Daemon::start(Opts {
        sim: format!(
            "[backend.sim.plant.faults]\ndac_write_error = {{ start_tick = {FAULT_TICK} }}"
        ),
        ..Opts::default()
    })
}

#[test]
fn persistent_dac_write_errors_exit_5_naming_the_interlock() {
    let _machine = serial();
    // Build the CLI first: the fault's clock starts with the daemon.
    let _ = selfsense();
    let mut d = start_with_plant_faults();
    // The status says a fault table came with the config.
    assert_eq!(d.status()["sim_faults"][0]["source"], "config");
    let rec = d.record_start("lost.csv");
    d.ok(&["ref", "20V"]);
    let now = d.ticks();
    assert!(
        now < FAULT_TICK - 2_000,
        "the daemon took {now} ticks to start: the fault came before the recording"
    );
    let st = d.wait_exit();
    let log = d.log();
    assert_eq!(st.code(), Some(5), "{log}");
    assert!(
        log.contains(
            "ERROR selfsensed: output lost: more than 10 failed exchanges in a row did not write"
        ) && log.contains("the DAC keeps the last code it took (channel 0 20.000 V)")
            && log.contains("safe state (0 V) was tried once and failed too")
            && log.contains("disable the HV amplifier (its enable line)"),
        "{log}"
    );
    assert!(!d.socket.exists(), "the socket was not removed");
    let meta = selfsense_record::RecordingMeta::read(&d.dir.path().join("lost.meta.json"))
        .expect("sidecar");
    assert!(meta.complete, "the recording was not closed: {meta:?}");
    let (frames, _) = read_recording(&rec);
    assert_ticks_accounted(&frames, 1);
    // Every exchange from the fault tick on failed; the 11th faulted the engine and the
    // loop ended on that very tick.
    let last = frames.last().unwrap();
    assert_eq!(last.tick, FAULT_TICK + 10, "{last:?}");
    assert_eq!(last.mode, Mode::Fault);
    let failing: Vec<_> = frames.iter().filter(|f| f.tick >= FAULT_TICK).collect();
    assert_eq!(failing.len(), 11);
    assert!(failing
        .iter()
        .all(|f| f.events & events::IO_WRITE_ERROR != 0));
    assert!(frames
        .iter()
        .filter(|f| f.tick < FAULT_TICK)
        .all(|f| f.events & events::IO_WRITE_ERROR == 0 && f.mode == Mode::Observe));
}
