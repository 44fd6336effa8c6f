//! Row R6 of `docs/safety.md` on the real daemon: persistent DAC write errors (the simulated
//! plant's `faults.dac_write_error`) fault the engine, which reports its outputs lost; the
//! daemon tries the safe state once, logs an error naming the hardware interlock, closes the
//! recording, removes the socket and exits 5.

mod common;

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::{
    assert_ticks_accounted, model, read_recording, selfsense, selfsensed, serial, Daemon,
};
use selfsense_telemetry::{events, Mode};

/// The first failed write: 4 s into the run, time enough to start the recording.
const FAULT_TICK: u64 = 80_000;

fn start_with_plant_faults() -> Daemon {
    let dir = tempfile::tempdir().expect("tempdir");
    let socket = dir.path().join("selfsensed.sock");
    let text = format!(
        "[daemon]\nsocket = {socket:?}\nrecording_dir = {rec:?}\nring_frames = 262144\n\
         overrun_limit = 0\nlock_memory = false\nclient_idle_timeout_s = 2.0\n\
         [backend]\nkind = \"sim\"\n[backend.sim]\nseed = 3\n\
         [backend.sim.plant.faults]\ndac_write_error = {{ start_tick = {FAULT_TICK} }}\n\
         [[channel]]\nmodel = {model:?}\n",
        rec = dir.path(),
        model = model()
    );
    let cfg = dir.path().join("selfsensed.toml");
    std::fs::write(&cfg, text).expect("writing the config");
    let log = std::fs::File::create(dir.path().join("selfsensed.log")).expect("log");
    let child = Command::new(selfsensed())
        .arg("--config")
        .arg(&cfg)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(log)
        .spawn()
        .expect("starting selfsensed");
    let d = Daemon {
        dir,
        socket,
        child: Some(child),
        rate_hz: 20_000.0,
    };
    let t0 = Instant::now();
    while !(d.socket.exists() && d.try_request(r#"{"v":1,"cmd":"status"}"#).is_ok()) {
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "selfsensed did not answer within 60 s:\n{}",
            d.log()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    d
}

#[test]
fn persistent_dac_write_errors_exit_5_naming_the_interlock() {
    let _machine = serial();
    // Build the CLI first: the fault's clock starts with the daemon.
    let _ = selfsense();
    let mut d = start_with_plant_faults();
    let rec = d.dir.path().join("lost.csv");
    d.ok(&["record", "start", rec.to_str().unwrap()]);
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
        log.contains("ERROR: output lost: more than 10 DAC write errors in a row")
            && log.contains("the DAC keeps the last code it took (channel 0 20.000 V)")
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
