//! `record start --format hdf5` (feature `hdf5`): the daemon writes the CSV as always and,
//! on the logger thread, `<name>.h5` with the same frames; read back with hdf5-metno.
#![cfg(feature = "hdf5")]

mod common;

use common::{assert_ticks_accounted, read_recording, serial, Daemon, Opts};
use hdf5_metno as h5;
use selfsense_record::hdf5::read_text_attr;

/// A controlled step recorded in both formats: the HDF5 datasets hold exactly the CSV's rows
/// (count, ticks and estimates bit for bit), with the run's metadata as attributes. An
/// existing `.h5` is refused at the start without creating a CSV.
#[test]
fn hdf5_recording_holds_the_rows_of_the_csv() {
    let _machine = serial();
    let mut d = Daemon::start(Opts::default());
    let dir = d.dir.path().to_owned();

    std::fs::write(dir.join("taken.h5"), b"not mine").unwrap();
    let err = d.fails(&["record", "start", "taken", "--format", "hdf5"]);
    assert!(
        err.contains("taken.h5 exists already") && err.contains("never overwrites"),
        "{err}"
    );
    assert!(!dir.join("taken.csv").exists());
    assert_eq!(std::fs::read(dir.join("taken.h5")).unwrap(), b"not mine");

    let out = d.ok(&["record", "start", "run.csv", "--format", "hdf5"]);
    assert!(out.contains("run.h5"), "{out}");
    let st = d.status();
    assert_eq!(st["recording"]["format"], "hdf5", "{st}");
    assert_eq!(
        st["recording_hdf5"].as_str(),
        Some(dir.join("run.h5").to_str().unwrap()),
        "{st}"
    );
    d.ok(&["mode", "control"]);
    d.ok(&["ref", "step", "5um"]);
    // More than two HDF5 chunks (8192 rows each).
    d.run_ticks(20_000);
    let out = d.ok(&["record", "stop"]);
    assert!(out.contains("run.csv"), "{out}");
    let st = d.status();
    assert!(st["recording_error"].is_null(), "{st}");
    d.shutdown();

    let (frames, warnings) = read_recording(&dir.join("run.csv"));
    assert!(warnings.is_empty(), "{warnings:?}");
    assert!(frames.len() > 20_000);
    assert_ticks_accounted(&frames, 1);

    let f = h5::File::open(dir.join("run.h5")).unwrap();
    assert_eq!(
        read_text_attr(&f, "format").unwrap(),
        selfsense_record::FORMAT_HDF5
    );
    assert_eq!(read_text_attr(&f, "error").unwrap(), "");
    assert!(read_text_attr(&f, "config").unwrap().contains("[backend]"));
    assert_eq!(f.attr("complete").unwrap().read_scalar::<u8>().unwrap(), 1);
    assert_eq!(
        f.attr("frames").unwrap().read_scalar::<u64>().unwrap(),
        frames.len() as u64
    );
    assert_eq!(
        f.dataset("y_hat_m").unwrap().chunk(),
        Some(vec![selfsense_record::hdf5::CHUNK_ROWS])
    );
    let tick = f.dataset("tick").unwrap().read_raw::<u64>().unwrap();
    let mode = f.dataset("mode").unwrap().read_raw::<u8>().unwrap();
    let y_hat = f.dataset("y_hat_m").unwrap().read_raw::<f64>().unwrap();
    let u = f.dataset("u_v").unwrap().read_raw::<f64>().unwrap();
    assert_eq!(tick.len(), frames.len());
    assert_eq!(y_hat.len(), frames.len());
    for (k, fr) in frames.iter().enumerate() {
        assert_eq!(tick[k], fr.tick, "row {k}");
        assert_eq!(mode[k], fr.mode as u8, "row {k}");
        assert_eq!(y_hat[k].to_bits(), fr.y_hat_m.to_bits(), "row {k}");
        assert_eq!(u[k].to_bits(), fr.u_v.to_bits(), "row {k}");
    }
}
