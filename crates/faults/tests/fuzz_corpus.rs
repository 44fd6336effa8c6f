//! The fuzz targets in the normal test suite: every committed seed of `fuzz/corpus/<target>/`
//! and every crash input of `fuzz/regressions/<target>/` (each named after the crash it
//! reproduced) goes through the same body as the cargo-fuzz target, then proptest feeds
//! each body random inputs shaped like its format.

use std::path::Path;

use proptest::prelude::*;
use selfsense_faults::fuzz;

fn replay(target: &str, body: fn(&[u8])) -> usize {
    let root = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../fuzz"));
    let mut n = 0;
    for dir in ["corpus", "regressions"] {
        let Ok(entries) = std::fs::read_dir(root.join(dir).join(target)) else {
            continue;
        };
        let mut files: Vec<_> = entries.filter_map(Result::ok).map(|e| e.path()).collect();
        files.sort();
        for f in files {
            let name = f
                .file_name()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default();
            if dir == "corpus" && !name.starts_with("seed-") {
                continue; // a local fuzzing run's corpus, not committed
            }
            if name == "README.md" {
                continue;
            }
            let data = std::fs::read(&f).unwrap();
            body(&data);
            n += 1;
        }
    }
    n
}

#[test]
fn proto_request_corpus_and_regressions() {
    assert!(replay("proto_request", fuzz::proto_request) >= 40);
}

#[test]
fn config_actuator_corpus_and_regressions() {
    assert!(replay("config_actuator", fuzz::config_actuator) >= 4);
}

#[test]
fn record_reader_corpus_and_regressions() {
    assert!(replay("record_reader", fuzz::record_reader) >= 3);
}

/// The shipped model is accepted by the body (so the body really exercises the loader).
#[test]
fn config_body_accepts_the_paper_model() {
    let text = include_str!("../../../config/paper-actuator.toml");
    let plan = selfsense_config::parse_actuator(Path::new("x"), text, &[]);
    assert!(plan.is_ok());
    fuzz::config_actuator(text.as_bytes());
}

fn json_request() -> impl Strategy<Value = String> {
    let cmd = prop_oneof![
        prop::sample::select(vec![
            "status",
            "mode",
            "ref",
            "limits",
            "watch",
            "record-start",
            "reset-charge-amp",
        ])
        .prop_map(String::from),
        "[a-z-]{0,12}",
    ];
    let val = prop_oneof![
        Just("\"control\"".to_string()),
        Just("\"10 um\"".to_string()),
        "-?[0-9]{1,4}(\\.[0-9]{1,3})?(e-?[0-9]{1,3})?".prop_map(|s| s),
        "\"[0-9. a-zA-Z/]{0,12}\"".prop_map(|s| s),
        Just("{\"waveform\":\"step\",\"to\":\"2 um\"}".to_string()),
        Just("null".to_string()),
    ];
    (cmd, prop::collection::vec(("[a-z_]{1,8}", val), 0..4)).prop_map(|(c, fields)| {
        let mut s = format!("{{\"v\":1,\"cmd\":\"{c}\"");
        for (k, v) in fields {
            s.push_str(&format!(",\"{k}\":{v}"));
        }
        s.push('}');
        s
    })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    #[test]
    fn proto_request_random_bytes(data in prop::collection::vec(any::<u8>(), 0..600)) {
        fuzz::proto_request(&data);
    }

    #[test]
    fn proto_request_random_requests(line in json_request()) {
        fuzz::proto_request(line.as_bytes());
    }

    #[test]
    fn record_reader_random_rows(
        rows in prop::collection::vec(prop::collection::vec(
            prop_oneof!["-?[0-9]{1,5}", "NaN", "inf", "observe", "", "1e400", "[ -~]{0,4}"], 0..16), 0..12),
    ) {
        let mut text = selfsense_telemetry::COLUMNS.join(",");
        text.push('\n');
        for r in rows {
            text.push_str(&r.join(","));
            text.push('\n');
        }
        fuzz::record_reader(text.as_bytes());
    }
}

proptest! {
    // Each accepted model builds an observer and a controller (~1 ms): fewer cases.
    #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

    #[test]
    fn config_actuator_random_overrides(
        key in prop_oneof![
            Just("limits.u_max_v"), Just("limits.slew_v_per_s"), Just("sample_rate_hz"),
            Just("piezo.d_p_um_per_v"), Just("controller.gain_v_per_um"),
            Just("charge_amp.rail_v"), Just("piezo.dynamics.prewarp_rad_s"),
            Just("observer.contact.mode"), Just("hysteresis.thresholds_v"),
        ],
        value in prop_oneof![
            "-?[0-9]{1,6}(\\.[0-9]{1,3})?(e-?[0-9]{1,3})?", Just("nan".to_string()),
            Just("inf".to_string()), Just("\"auto\"".to_string()), Just("[1.0, 0.5]".to_string()),
        ],
    ) {
        let text = format!("#set {key}={value}\n{}", include_str!("../../../config/paper-actuator.toml"));
        fuzz::config_actuator(text.as_bytes());
    }
}
