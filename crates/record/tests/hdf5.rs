//! HDF5 recordings (feature `hdf5`): bit-exact datasets and the metadata attributes.
#![cfg(feature = "hdf5")]

use hdf5_metno as h5;
use selfsense_record::hdf5::read_text_attr;
use selfsense_record::{Hdf5Recorder, RecorderOptions, RecordingInfo, FORMAT_HDF5};
use selfsense_telemetry::{Frame, Mode, COLUMNS};

fn frames(n: u64) -> Vec<Frame> {
    let modes = [Mode::Off, Mode::Observe, Mode::Control, Mode::Fault];
    (0..n)
        .map(|k| Frame {
            tick: k,
            t_s: k as f64 * 5e-5,
            channel: (k % 3) as u8,
            mode: modes[(k % 4) as usize],
            y_ref_m: if k % 5 == 0 {
                f64::NAN
            } else {
                1e-6 / (k as f64 + 1.0)
            },
            f_ref_n: if k % 4 == 0 { f64::NAN } else { 2e-3 },
            u_v: (k as f64).sin() * 100.0,
            uo_v: f64::MIN_POSITIVE * k as f64,
            y_hat_m: -0.0,
            f_hat_n: f64::MAX / (k as f64 + 1.0),
            y_hat_qs_m: 1.0 / 3.0,
            y_true_m: f64::INFINITY,
            f_true_n: 5e-324,
            dropped: k as u32 % 7,
            events: u32::MAX - k as u32,
        })
        .collect()
}

fn info() -> RecordingInfo {
    RecordingInfo {
        experiment: "hdf5 round trip".into(),
        software_version: "test".into(),
        sample_rate_hz: 20_000.0,
        channels: vec![0, 1, 2],
        config: "[plant]\nd_p_um_per_v = 0.69\n".into(),
    }
}

#[test]
fn hdf5_round_trip_is_bit_exact_with_metadata() {
    let dir = tempfile::tempdir().unwrap();
    // More than one chunk plus a partial one.
    let fs_ = frames(20_000);
    let mut rec =
        Hdf5Recorder::create(dir.path(), "recording", &info(), RecorderOptions::ATOMIC).unwrap();
    for f in &fs_ {
        rec.write_frame(f).unwrap();
    }
    let path = rec.finish().unwrap();
    assert_eq!(path, dir.path().join("recording.h5"));
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);

    let f = h5::File::open(&path).unwrap();
    assert_eq!(read_text_attr(&f, "format").unwrap(), FORMAT_HDF5);
    assert_eq!(read_text_attr(&f, "columns").unwrap(), COLUMNS.join(","));
    assert_eq!(read_text_attr(&f, "experiment").unwrap(), "hdf5 round trip");
    assert_eq!(read_text_attr(&f, "config").unwrap(), info().config);
    assert_eq!(read_text_attr(&f, "error").unwrap(), "");
    assert_eq!(
        f.attr("sample_rate_hz")
            .unwrap()
            .read_scalar::<f64>()
            .unwrap(),
        20_000.0
    );
    assert_eq!(
        f.attr("channels").unwrap().read_raw::<u8>().unwrap(),
        [0, 1, 2]
    );
    assert_eq!(f.attr("complete").unwrap().read_scalar::<u8>().unwrap(), 1);
    assert_eq!(
        f.attr("frames").unwrap().read_scalar::<u64>().unwrap(),
        20_000
    );
    assert_eq!(
        f.attr("ticks").unwrap().read_scalar::<u64>().unwrap(),
        20_000
    );
    let ring: u64 = fs_.iter().map(|x| u64::from(x.dropped)).sum();
    assert_eq!(
        f.attr("dropped_frames")
            .unwrap()
            .read_scalar::<u64>()
            .unwrap(),
        ring
    );

    let ds = f.dataset("y_ref_m").unwrap();
    assert_eq!(ds.chunk(), Some(vec![selfsense_record::hdf5::CHUNK_ROWS]));
    let tick = f.dataset("tick").unwrap().read_raw::<u64>().unwrap();
    let mode = f.dataset("mode").unwrap().read_raw::<u8>().unwrap();
    let events = f.dataset("events").unwrap().read_raw::<u32>().unwrap();
    let float = |n: &str| f.dataset(n).unwrap().read_raw::<f64>().unwrap();
    let cols: Vec<Vec<f64>> = COLUMNS[4..13].iter().map(|n| float(n)).collect();
    let t_s = float("t_s");
    for (k, fr) in fs_.iter().enumerate() {
        assert_eq!(tick[k], fr.tick);
        assert_eq!(mode[k], fr.mode as u8);
        assert_eq!(events[k], fr.events);
        assert_eq!(t_s[k].to_bits(), fr.t_s.to_bits());
        let want = [
            fr.y_ref_m,
            fr.f_ref_n,
            fr.u_v,
            fr.uo_v,
            fr.y_hat_m,
            fr.f_hat_n,
            fr.y_hat_qs_m,
            fr.y_true_m,
            fr.f_true_n,
        ];
        for (c, w) in cols.iter().zip(want) {
            assert!(
                (c[k].is_nan() && w.is_nan()) || c[k].to_bits() == w.to_bits(),
                "row {k}"
            );
        }
    }
}

#[test]
fn hdf5_atomic_mode_leaves_nothing_when_dropped() {
    let dir = tempfile::tempdir().unwrap();
    let mut rec = Hdf5Recorder::create(dir.path(), "r", &info(), RecorderOptions::ATOMIC).unwrap();
    for f in &frames(10_000) {
        rec.write_frame(f).unwrap();
    }
    drop(rec);
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
    // Append mode refuses to overwrite.
    let rec = Hdf5Recorder::create(dir.path(), "r", &info(), RecorderOptions::APPEND).unwrap();
    rec.finish().unwrap();
    assert!(Hdf5Recorder::create(dir.path(), "r", &info(), RecorderOptions::APPEND).is_err());
}
