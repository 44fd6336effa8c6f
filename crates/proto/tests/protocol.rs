//! The protocol end to end: exact wire forms, round trips, precise errors, and property tests
//! that arbitrary input never panics the decoder.

use proptest::prelude::*;
use selfsense_proto::error::ErrorCode;
use selfsense_proto::reader::{Incoming, ReadError, RequestReader};
use selfsense_proto::request::{
    CalibrationAction, Command, CommandSpec, ContactMode, FaultOrigin, Grasp, Mode, RampPace,
    RecordFormat, Reference, Request, Signal, Waveform,
};
use selfsense_proto::response::{Payload, ServerMessage};
use selfsense_proto::status::{
    CalibrationBrief, ChannelSignals, ChannelStatus, ContactState, LatencyHistograms,
    LatencySummary, Limits, LoopState, LoopTiming, RealtimeGrant, RecordingInfo, StatusReport,
    WatchCalibration, WatchChannel, WatchFrame,
};
use selfsense_proto::table::WaveformTable;

fn decode(s: &str) -> Result<Request, (ErrorCode, String)> {
    Request::decode(s.as_bytes()).map_err(|e| (e.error.code, e.error.message))
}

fn err(s: &str) -> (ErrorCode, String) {
    decode(s).unwrap_err()
}

#[test]
fn every_command_decodes_from_its_documented_form() {
    let cases: Vec<(&str, Command)> = vec![
        (r#"{"v":1,"cmd":"status"}"#, Command::Status),
        (
            r#"{"v":1,"cmd":"mode","mode":"control","channel":1}"#,
            Command::Mode {
                mode: Mode::Control,
                channel: Some(1),
            },
        ),
        (
            r#"{"v":1,"cmd":"mode","mode":"off"}"#,
            Command::Mode {
                mode: Mode::Off,
                channel: None,
            },
        ),
        (
            r#"{"v":1,"cmd":"ref","ref":"10 V"}"#,
            Command::Ref(Reference {
                channel: None,
                waveform: Waveform::Hold {
                    signal: Signal::Voltage,
                    value: 10.0,
                },
            }),
        ),
        (
            r#"{"v":1,"cmd":"ref","ref":{"waveform":"step","to":"-2.5 um","at":"100 ms"}}"#,
            Command::Ref(Reference {
                channel: None,
                waveform: Waveform::Step {
                    signal: Signal::Displacement,
                    to: -2.5e-6,
                    at_s: 0.1,
                },
            }),
        ),
        (
            r#"{"v":1,"cmd":"ref","ref":{"waveform":"step","to":"200 uN"}}"#,
            Command::Ref(Reference {
                channel: None,
                waveform: Waveform::Step {
                    signal: Signal::Force,
                    to: 200e-6,
                    at_s: 0.0,
                },
            }),
        ),
        (
            r#"{"v":1,"cmd":"ref","ref":{"waveform":"ramp","to":"5um","rate":"10 um/s"}}"#,
            Command::Ref(Reference {
                channel: None,
                waveform: Waveform::Ramp {
                    signal: Signal::Displacement,
                    to: 5e-6,
                    pace: RampPace::RatePerS(1e-5),
                },
            }),
        ),
        (
            r#"{"v":1,"cmd":"ref","ref":{"waveform":"ramp","to":"1.5 mN","duration":"2 s"}}"#,
            Command::Ref(Reference {
                channel: None,
                waveform: Waveform::Ramp {
                    signal: Signal::Force,
                    to: 1.5e-3,
                    pace: RampPace::DurationS(2.0),
                },
            }),
        ),
        (
            r#"{"v":1,"cmd":"ref","channel":0,"ref":{"waveform":"sine","amplitude":"5um","frequency":"2 Hz","offset":"1um","cycles":3}}"#,
            Command::Ref(Reference {
                channel: Some(0),
                waveform: Waveform::Sine {
                    signal: Signal::Displacement,
                    amplitude: 5e-6,
                    frequency_hz: 2.0,
                    offset: 1e-6,
                    cycles: Some(3.0),
                },
            }),
        ),
        (
            r#"{"v":1,"cmd":"ref","ref":{"waveform":"table","signal":"displacement","t_s":[0,0.1,0.2],"values":[0,5e-6,5e-6]}}"#,
            Command::Ref(Reference {
                channel: None,
                waveform: Waveform::Table(WaveformTable {
                    signal: Signal::Displacement,
                    times_s: vec![0.0, 0.1, 0.2],
                    values: vec![0.0, 5e-6, 5e-6],
                }),
            }),
        ),
        (
            r#"{"v":1,"cmd":"record-start","format":"hdf5","path":"/tmp/run.h5"}"#,
            Command::RecordStart {
                path: Some("/tmp/run.h5".into()),
                format: RecordFormat::Hdf5,
            },
        ),
        (
            r#"{"v":1,"cmd":"record-start","format":"csv"}"#,
            Command::RecordStart {
                path: None,
                format: RecordFormat::Csv,
            },
        ),
        (r#"{"v":1,"cmd":"record-stop"}"#, Command::RecordStop),
        (
            r#"{"v":1,"cmd":"reset-charge-amp","channel":3}"#,
            Command::ResetChargeAmp { channel: Some(3) },
        ),
        (
            r#"{"v":1,"cmd":"limits"}"#,
            Command::Limits { channel: None },
        ),
        (
            r#"{"v":1,"cmd":"limits","channel":1}"#,
            Command::Limits { channel: Some(1) },
        ),
        (
            r#"{"v":1,"cmd":"watch","rate_hz":25}"#,
            Command::Watch { rate_hz: 25.0 },
        ),
        (
            r#"{"v":1,"cmd":"watch","rate_hz":0}"#,
            Command::Watch { rate_hz: 0.0 },
        ),
        (
            r#"{"v":1,"cmd":"scope","bucket_ticks":20}"#,
            Command::Scope { bucket_ticks: 20 },
        ),
        (
            r#"{"v":1,"cmd":"scope","bucket_ticks":0}"#,
            Command::Scope { bucket_ticks: 0 },
        ),
        (r#"{"v":1,"cmd":"shutdown"}"#, Command::Shutdown),
    ];
    for (line, want) in cases {
        let got = decode(line).unwrap_or_else(|e| panic!("{line}: {e:?}"));
        assert_eq!(got.command, want, "{line}");
        // And back: encode, decode, same request.
        let again = Request::decode(got.encode_line().trim_end().as_bytes()).unwrap();
        assert_eq!(again, got, "{line}");
    }
}

/// The daemon's extensions, in the wire forms the CLI has always sent.
#[test]
fn every_extension_decodes_from_its_documented_form() {
    let table = |s: &str| match serde_json::from_str::<serde_json::Value>(s).unwrap() {
        serde_json::Value::Object(m) => m,
        _ => unreachable!(),
    };
    let cases: Vec<(&str, Command)> = vec![
        (
            r#"{"v":1,"cmd":"sim-contact","position":"8um","k_env_n_per_m":2000,"channel":1}"#,
            Command::SimContact {
                position_m: Some(8e-6),
                k_env_n_per_m: Some(2000.0),
                channel: Some(1),
            },
        ),
        (
            r#"{"v":1,"cmd":"sim-contact","position":null,"k_env_n_per_m":2000}"#,
            Command::SimContact {
                position_m: None,
                k_env_n_per_m: Some(2000.0),
                channel: None,
            },
        ),
        (
            r#"{"v":1,"cmd":"sim-fault","faults":{"adc_read_error":{"start_tick":0,"ticks":20}}}"#,
            Command::SimFault {
                faults: Some(table(r#"{"adc_read_error":{"start_tick":0,"ticks":20}}"#)),
                origin: FaultOrigin::Now,
                channel: None,
            },
        ),
        (
            r#"{"v":1,"cmd":"sim-fault","clear":true,"origin":"start","channel":0}"#,
            Command::SimFault {
                faults: None,
                origin: FaultOrigin::Start,
                channel: Some(0),
            },
        ),
        (
            r#"{"v":1,"cmd":"contact-mode","mode":"free"}"#,
            Command::ContactMode {
                mode: ContactMode::Free,
                channel: None,
            },
        ),
        (
            r#"{"v":1,"cmd":"calibration","action":"show","channel":1}"#,
            Command::Calibration {
                action: CalibrationAction::Show,
                channel: Some(1),
            },
        ),
        (
            r#"{"v":1,"cmd":"calibration","action":"reset"}"#,
            Command::Calibration {
                action: CalibrationAction::Reset,
                channel: None,
            },
        ),
        (r#"{"v":1,"cmd":"clear-fault"}"#, Command::ClearFault),
        (
            r#"{"v":1,"cmd":"latency-histograms"}"#,
            Command::LatencyHistograms,
        ),
        (r#"{"v":1,"cmd":"debug-panic"}"#, Command::DebugPanic),
        (
            r#"{"v":1,"cmd":"debug-delay","compute_delay_us":80}"#,
            Command::DebugDelay {
                compute_delay_us: 80,
            },
        ),
        (
            r#"{"v":1,"cmd":"debug-logger-stall","stall_ms":200}"#,
            Command::DebugLoggerStall { stall_ms: 200 },
        ),
    ];
    for (line, want) in &cases {
        let got = decode(line).unwrap_or_else(|e| panic!("{line}: {e:?}"));
        assert_eq!(&got.command, want, "{line}");
        assert!(CommandSpec::names(true).contains(&got.command.name()));
        let again = Request::decode(got.encode_line().trim_end().as_bytes()).unwrap();
        assert_eq!(again, got, "{line}");
    }
    let bad: &[(&str, ErrorCode, &str)] = &[
        (
            r#"{"v":1,"cmd":"sim-contact","position":"8"}"#,
            ErrorCode::BadValue,
            "position '8' has no unit",
        ),
        (
            r#"{"v":1,"cmd":"sim-contact","position":"8um","k_env_n_per_m":-1}"#,
            ErrorCode::BadValue,
            "k_env_n_per_m must be a number >= 0 (N/m)",
        ),
        (
            r#"{"v":1,"cmd":"contact-mode","mode":"maybe"}"#,
            ErrorCode::BadValue,
            "contact mode 'maybe' is not one: use auto, free or contact",
        ),
        (
            r#"{"v":1,"cmd":"sim-fault","faults":{},"clear":true}"#,
            ErrorCode::BadValue,
            "not both",
        ),
        (
            r#"{"v":1,"cmd":"sim-fault"}"#,
            ErrorCode::MissingField,
            "command 'sim-fault' needs field 'faults'",
        ),
        (
            r#"{"v":1,"cmd":"sim-fault","faults":3}"#,
            ErrorCode::BadField,
            "field 'faults' of 'sim-fault' must be an object",
        ),
        (
            r#"{"v":1,"cmd":"sim-fault","clear":true,"origin":"later"}"#,
            ErrorCode::BadValue,
            "origin \"later\" is not one",
        ),
        (
            r#"{"v":1,"cmd":"debug-delay","compute_delay_us":10001}"#,
            ErrorCode::BadValue,
            "compute_delay_us of 'debug-delay' must be an integer from 0 to 10000 (0 ends it), got 10001",
        ),
        (
            r#"{"v":1,"cmd":"debug-logger-stall"}"#,
            ErrorCode::MissingField,
            "command 'debug-logger-stall' needs field 'stall_ms'",
        ),
        (
            r#"{"v":1,"cmd":"clear-fault","channel":0}"#,
            ErrorCode::UnknownField,
            "unknown field 'channel' for command 'clear-fault': it takes no fields besides v, id, cmd",
        ),
    ];
    for (line, code, text) in bad {
        let (c, m) = err(line);
        assert_eq!(c, *code, "{line}: {m}");
        assert!(m.contains(text), "{line}: {m}");
    }
}

#[test]
fn the_errors_a_user_meets_say_exactly_what_is_wrong() {
    let cases: &[(&str, ErrorCode, &str)] = &[
        (
            r#"{"v":1,"id":9,"cmd":"ref","ref":"5"}"#,
            ErrorCode::BadValue,
            "reference '5' has no unit: write e.g. 5um",
        ),
        (
            r#"{"v":1,"cmd":"ref","ref":5}"#,
            ErrorCode::BadValue,
            "reference '5' has no unit: write e.g. 5um",
        ),
        (
            r#"{"v":1,"cmd":"ref","ref":"3 s"}"#,
            ErrorCode::BadValue,
            "reference '3 s' is a time, expected a displacement (e.g. 5um), a voltage (e.g. 10V) or a force (e.g. 1.5mN)",
        ),
        (
            r#"{"v":1,"cmd":"ref","ref":{"waveform":"sine","amplitude":"5um","frequency":"2 Hz","offset":"1 V"}}"#,
            ErrorCode::BadValue,
            "ref.offset '1 V' is a voltage, expected a displacement (e.g. 5um)",
        ),
        (
            r#"{"v":1,"cmd":"ref","ref":{"waveform":"ramp","to":"5um","rate":"10 V/s"}}"#,
            ErrorCode::BadValue,
            "ref.rate '10 V/s' is a voltage rate, expected a displacement rate (e.g. 10um/s)",
        ),
        (
            r#"{"v":1,"cmd":"ref","ref":{"waveform":"ramp","to":"5um"}}"#,
            ErrorCode::MissingField,
            "a ramp needs ref.rate (e.g. \"10um/s\") or ref.duration (e.g. \"2s\")",
        ),
        (
            r#"{"v":1,"cmd":"ref","ref":{"waveform":"square","to":"5um"}}"#,
            ErrorCode::BadValue,
            "ref.waveform 'square' is not a waveform: use step, ramp, sine or table",
        ),
        (
            r#"{"v":1,"cmd":"ref","ref":{"waveform":"step","to":"5um","at":"-1 s"}}"#,
            ErrorCode::BadValue,
            "ref.at is -1 s: a step cannot be in the past (use 0 or more)",
        ),
        (
            r#"{"v":1,"cmd":"mode","mode":"drive"}"#,
            ErrorCode::BadValue,
            "mode 'drive' is not a mode: use observe, control or off",
        ),
        (
            r#"{"v":1,"cmd":"mode"}"#,
            ErrorCode::MissingField,
            "command 'mode' needs field 'mode'",
        ),
        (
            r#"{"v":1,"cmd":"mode","mode":"off","chanel":1}"#,
            ErrorCode::UnknownField,
            "unknown field 'chanel' for command 'mode': allowed fields are v, id, cmd, mode, channel",
        ),
        (
            r#"{"v":1,"cmd":"limits","u_max_v":300}"#,
            ErrorCode::UnknownField,
            "unknown field 'u_max_v' for command 'limits': allowed fields are v, id, cmd, channel (limits are read only: the hard limit is set in the config file alone)",
        ),
        (
            r#"{"v":1,"cmd":"stat"}"#,
            ErrorCode::UnknownCommand,
            "unknown command 'stat': commands are status, version, mode, ref, record-start, record-stop, reset-charge-amp, limits, watch, scope, grasp, release, shutdown",
        ),
        (
            r#"{"v":2,"cmd":"status"}"#,
            ErrorCode::BadVersion,
            "protocol version 2 is not supported: this daemon speaks v 1",
        ),
        (
            r#"{"cmd":"status"}"#,
            ErrorCode::BadVersion,
            "field 'v' (protocol version) is missing: write \"v\":1",
        ),
        (
            r#"{"v":1,"cmd":"watch","rate_hz":100}"#,
            ErrorCode::BadValue,
            "rate_hz 100 is out of range: use 1 to 50 Hz, or 0 to stop watching",
        ),
        (
            r#"{"v":1,"cmd":"watch","rate_hz":"20 Hz"}"#,
            ErrorCode::BadField,
            "field 'rate_hz' of 'watch' must be a number, got a string ('20 Hz')",
        ),
        (
            r#"{"v":1,"cmd":"mode","mode":"off","channel":-1}"#,
            ErrorCode::BadField,
            "field 'channel' of 'mode' must be a non-negative integer, got a number (-1)",
        ),
        (
            r#"{"v":1,"cmd":"record-start","format":"xlsx"}"#,
            ErrorCode::BadValue,
            "format 'xlsx' is not a record format: use csv or hdf5",
        ),
        (
            r#"[1,2]"#,
            ErrorCode::BadJson,
            "a request must be a JSON object like {\"v\":1,\"cmd\":\"status\"}, got an array",
        ),
    ];
    for (line, code, message) in cases {
        assert_eq!(err(line), (*code, message.to_string()), "{line}");
    }
    // Malformed JSON names the position.
    let (code, msg) = err(r#"{"v":1,"cmd":"status""#);
    assert_eq!(code, ErrorCode::BadJson);
    assert!(
        msg.starts_with("malformed JSON: ") && msg.contains("column"),
        "{msg}"
    );
    // The id survives into the error when it was readable.
    let e = Request::decode(br#"{"v":1,"id":9,"cmd":"ref","ref":"5"}"#).unwrap_err();
    assert_eq!(e.id, Some(9));
    let reply = ServerMessage::from_decode_error(e).encode_line();
    assert_eq!(
        reply,
        "{\"v\":1,\"id\":9,\"error\":{\"code\":\"bad-value\",\"message\":\"reference '5' has no unit: write e.g. 5um\"}}\n"
    );
}

fn sample_status() -> StatusReport {
    StatusReport {
        loop_state: LoopState::Fault {
            reason: "5 consecutive overruns (limit 3)".into(),
        },
        sample_rate_hz: 20_000.0,
        channels: vec![ChannelStatus {
            channel: 0,
            mode: Mode::Control,
            contact: ContactState::Contact,
            contact_weight: 0.25,
            signals: ChannelSignals {
                y_ref_m: Some(5e-6),
                f_ref_n: None,
                y_hat_m: 4.9e-6,
                f_hat_n: f64::NAN,
                u_v: 7.25,
                uo_v: -1.375,
            },
            fault: Some("U_o at the rail for 10 ms".into()),
            grasp: Some("held".into()),
        }],
        timing: Some(LoopTiming {
            period_ns: 50_000,
            ticks: 1_000_000,
            overruns: 3,
            skipped_periods: 4,
            consecutive_overruns: 0,
            max_consecutive_overruns: 2,
            stall_threshold_ns: 10_000_000,
            stalls: 1,
            longest_stall_ns: 2_000_000_000,
            last_stall_ns: 2_000_000_000,
            last_stall_tick: 99_000,
            wake_lateness: LatencySummary {
                count: 1_000_000,
                min_ns: 900,
                p50_ns: 2_100,
                p99_ns: 6_000,
                p999_ns: 12_000,
                p9999_ns: 30_000,
                max_ns: 61_000,
                mean_ns: 2_300.5,
            },
            compute: LatencySummary::default(),
        }),
        realtime: Some(RealtimeGrant {
            preempt_rt: false,
            sched_fifo_priority: None,
            memory_locked: true,
            cpus: Some(vec![1]),
            stack_prefaulted_kib: 256,
            refusals: vec!["SCHED_FIFO not permitted".into()],
        }),
        recording: Some(RecordingInfo {
            path: "/tmp/run.csv".into(),
            format: RecordFormat::Csv,
        }),
        telemetry_dropped: 12,
        backend: "sim".into(),
        ticks: 1_000_000,
        modes: vec!["fault".into()],
        frames_tick: Some(999_000),
        recording_error: None,
        last_recording: Some("/tmp/run0.csv".into()),
        recording_hdf5: None,
        calibration: vec![CalibrationBrief {
            configured: true,
            enabled: true,
            learns: "declared-free".into(),
            updates: 40,
            applies: "applied".into(),
        }],
        compute_delay_us: 0,
        logger_stall_ms: 0,
        sim_faults: vec![serde_json::Value::Null],
    }
}

#[test]
fn server_messages_round_trip_and_nan_travels_as_null() {
    let status = sample_status();
    let msgs = vec![
        ServerMessage::ok(Some(1), Payload::Status(Box::new(status.clone()))),
        ServerMessage::ok(None, Payload::Ack),
        ServerMessage::ok(
            Some(2),
            Payload::Limits(Limits {
                u_max_v: 150.0,
                slew_v_per_s: 2e5,
                y_ref_min_m: -60e-6,
                y_ref_max_m: 60e-6,
                ramp_down_v_per_s: 2000.0,
                f_ref_max_n: Some(4e-3),
            }),
        ),
        ServerMessage::ok(Some(3), Payload::Watching { rate_hz: 20.0 }),
        ServerMessage::ok(
            Some(5),
            Payload::LatencyHistograms(LatencyHistograms {
                period_ns: 50_000,
                ticks: 3,
                overruns: 1,
                wake_lateness: vec![[4_992, 5_023, 2], [1 << 27, u64::MAX, 1]],
                compute: vec![[700, 701, 3]],
            }),
        ),
        ServerMessage::error(Some(4), ErrorCode::NotPermitted, "y_ref 70 um above 60 um"),
        ServerMessage::Frame(WatchFrame {
            tick: 20_000,
            t_s: 1.0,
            channels: vec![WatchChannel {
                channel: 0,
                signals: ChannelSignals {
                    y_ref_m: None,
                    f_ref_n: Some(2e-3),
                    y_hat_m: 1e-6,
                    f_hat_n: 2e-4,
                    u_v: 1.0,
                    uo_v: -0.2,
                },
                contact: ContactState::Free,
                calibration: Some(WatchCalibration {
                    enabled: true,
                    updates: 12_000,
                    excited_s: 12.5,
                    applied: 0.0,
                    values: vec![0.02, -0.1, 0.003],
                    sd: vec![0.01, 0.05, 0.001],
                }),
            }],
            dropped: 0,
        }),
        ServerMessage::ok(
            None,
            Payload::Scoping {
                bucket_ticks: 20,
                sample_rate_hz: 20_000.0,
                channels: 2,
            },
        ),
        ServerMessage::Scope(Box::new({
            let mut c = selfsense_proto::scope::ScopeChannel::new(0);
            c.push_bucket(selfsense_telemetry::Mode::Fault, 0x90);
            c.y_hat_m.push(1e-6, 2e-6);
            c.y_ref_m.push(f64::NAN, f64::NAN);
            selfsense_proto::scope::ScopeBatch {
                first_tick: 400,
                bucket_ticks: 20,
                t0_s: 0.02,
                buckets: 1,
                channels: vec![c],
                frames_dropped: 1,
                batches_dropped: 2,
            }
        })),
    ];
    for m in msgs {
        let line = m.encode_line();
        assert!(line.ends_with('\n') && !line[..line.len() - 1].contains('\n'));
        assert!(line.starts_with("{\"v\":1"), "{line}");
        let back = ServerMessage::decode(line.trim_end().as_bytes()).unwrap();
        // NaN != NaN: compare the re-encoded lines instead.
        assert_eq!(back.encode_line(), line);
    }
    let line = ServerMessage::ok(Some(1), Payload::Status(Box::new(status))).encode_line();
    assert!(line.contains("\"f_hat_n\":null"), "{line}");
    assert!(line.contains("\"loop_state\":{\"state\":\"fault\",\"reason\":"));
    let ServerMessage::Response {
        outcome: Ok(Payload::Status(s)),
        ..
    } = ServerMessage::decode(line.trim_end().as_bytes()).unwrap()
    else {
        panic!("not a status")
    };
    assert!(s.channels[0].signals.f_hat_n.is_nan());
}

#[test]
fn client_rejects_messages_of_another_version_or_shape() {
    let e = ServerMessage::decode(br#"{"v":2,"result":{"kind":"ack"}}"#).unwrap_err();
    assert!(e.error.message.contains("protocol version 2"), "{e}");
    assert!(ServerMessage::decode(br#"{"v":1}"#).is_err());
    assert!(ServerMessage::decode(
        br#"{"v":1,"result":{"kind":"ack"},"error":{"code":"internal","message":"x"}}"#
    )
    .is_err());
    // An error code from a newer daemon is kept as Unknown, not refused.
    let m =
        ServerMessage::decode(br#"{"v":1,"error":{"code":"brand-new","message":"m"}}"#).unwrap();
    let ServerMessage::Response {
        outcome: Err(b), ..
    } = m
    else {
        panic!()
    };
    assert_eq!(b.code, ErrorCode::Unknown);
}

#[test]
fn reader_cuts_an_oversize_line_and_keeps_going_after_a_bad_one() {
    let mut input = Vec::new();
    input.extend_from_slice(b"{\"v\":1,\"cmd\":\"nope\"}\n");
    input.extend_from_slice(b"{\"v\":1,\"cmd\":\"status\"}\r\n");
    input.extend(std::iter::repeat_n(
        b'x',
        selfsense_proto::MAX_LINE_BYTES + 6 * 1024,
    ));
    input.extend_from_slice(b"\n{\"v\":1,\"cmd\":\"status\"}\n");
    let mut r = RequestReader::new(&input[..]);
    match r.next_request().unwrap() {
        Incoming::Invalid(e) => assert_eq!(e.error.code, ErrorCode::UnknownCommand),
        other => panic!("{other:?}"),
    }
    assert!(matches!(r.next_request().unwrap(), Incoming::Request(_)));
    assert!(matches!(
        r.next_request(),
        Err(ReadError::LineTooLong { .. })
    ));
    assert!(matches!(r.next_request().unwrap(), Incoming::Closed));
}

// --- properties ---

fn arb_signal() -> impl Strategy<Value = Signal> {
    prop_oneof![
        Just(Signal::Displacement),
        Just(Signal::Voltage),
        Just(Signal::Force)
    ]
}

fn finite() -> impl Strategy<Value = f64> {
    prop_oneof![-1e3..1e3f64, -1e-3..1e-3f64, Just(0.0)]
}

fn positive() -> impl Strategy<Value = f64> {
    prop_oneof![1e-9..1e3f64, Just(1.0)]
}

fn arb_waveform() -> impl Strategy<Value = Waveform> {
    prop_oneof![
        (arb_signal(), finite()).prop_map(|(signal, value)| Waveform::Hold { signal, value }),
        (arb_signal(), finite(), positive()).prop_map(|(signal, to, at_s)| Waveform::Step {
            signal,
            to,
            at_s
        }),
        (arb_signal(), finite(), positive(), any::<bool>()).prop_map(|(signal, to, p, rate)| {
            Waveform::Ramp {
                signal,
                to,
                pace: if rate {
                    RampPace::RatePerS(p)
                } else {
                    RampPace::DurationS(p)
                },
            }
        }),
        (
            arb_signal(),
            positive(),
            positive(),
            finite(),
            proptest::option::of(positive())
        )
            .prop_map(
                |(signal, amplitude, frequency_hz, offset, cycles)| Waveform::Sine {
                    signal,
                    amplitude,
                    frequency_hz,
                    offset,
                    cycles,
                }
            ),
        (
            arb_signal(),
            proptest::collection::vec((positive(), finite()), 1..20)
        )
            .prop_map(|(signal, steps)| {
                let mut t = 0.0;
                let (mut times_s, mut values) = (Vec::new(), Vec::new());
                for (dt, v) in steps {
                    times_s.push(t);
                    values.push(v);
                    t += dt;
                }
                Waveform::Table(WaveformTable {
                    signal,
                    times_s,
                    values,
                })
            }),
    ]
}

fn arb_command() -> impl Strategy<Value = Command> {
    let channel = proptest::option::of(any::<u8>());
    prop_oneof![
        Just(Command::Status),
        Just(Command::Version),
        (
            prop_oneof![
                Just(Mode::Observe),
                Just(Mode::Control),
                Just(Mode::Off),
                Just(Mode::Force)
            ],
            channel.clone()
        )
            .prop_map(|(mode, channel)| Command::Mode { mode, channel }),
        (channel.clone(), arb_waveform())
            .prop_map(|(channel, waveform)| Command::Ref(Reference { channel, waveform })),
        (
            proptest::option::of("[a-z/]{1,20}"),
            prop_oneof![Just(RecordFormat::Csv), Just(RecordFormat::Hdf5)]
        )
            .prop_map(|(path, format)| Command::RecordStart { path, format }),
        Just(Command::RecordStop),
        channel
            .clone()
            .prop_map(|channel| Command::ResetChargeAmp { channel }),
        proptest::option::of(0u8..8).prop_map(|channel| Command::Limits { channel }),
        prop_oneof![Just(0.0), 1.0..=50.0f64].prop_map(|rate_hz| Command::Watch { rate_hz }),
        prop_oneof![Just(0u32), 10u32..=20_000]
            .prop_map(|bucket_ticks| Command::Scope { bucket_ticks }),
        Just(Command::Shutdown),
        (
            1e-6..1e-2f64,
            1e-7..1e-3f64,
            proptest::option::of(proptest::collection::btree_set(0u8..32, 1..4)),
            proptest::option::of(1e-7..1e-4f64),
            proptest::option::of(1e-6..1e-3f64),
        )
            .prop_map(|(force_n, speed_m_per_s, fingers, max_travel_m, touch_n)| {
                Command::Grasp(Grasp {
                    force_n,
                    speed_m_per_s,
                    fingers: fingers.map(|f| f.into_iter().collect()),
                    max_travel_m,
                    touch_n,
                })
            }),
        proptest::option::of(proptest::collection::btree_set(0u8..32, 1..4)).prop_map(|f| {
            Command::Release {
                fingers: f.map(|f| f.into_iter().collect()),
            }
        }),
        (
            proptest::option::of(-1e-4..1e-4f64),
            proptest::option::of(0.0..1e6f64),
            channel.clone()
        )
            .prop_map(|(position_m, k_env_n_per_m, channel)| Command::SimContact {
                position_m,
                k_env_n_per_m,
                channel,
            }),
        (
            proptest::option::of((0u64..1_000_000, proptest::option::of(1u64..100))),
            any::<bool>(),
            channel.clone()
        )
            .prop_map(|(w, start, channel)| Command::SimFault {
                faults: w.map(|(s, n)| {
                    let mut win = serde_json::Map::new();
                    win.insert("start_tick".into(), s.into());
                    if let Some(n) = n {
                        win.insert("ticks".into(), n.into());
                    }
                    let mut t = serde_json::Map::new();
                    t.insert("uo_stuck".into(), serde_json::Value::Object(win));
                    t
                }),
                origin: if start {
                    FaultOrigin::Start
                } else {
                    FaultOrigin::Now
                },
                channel,
            }),
        (
            prop_oneof![
                Just(ContactMode::Auto),
                Just(ContactMode::Free),
                Just(ContactMode::Contact)
            ],
            channel.clone()
        )
            .prop_map(|(mode, channel)| Command::ContactMode { mode, channel }),
        (
            prop_oneof![
                Just(CalibrationAction::Show),
                Just(CalibrationAction::Enable),
                Just(CalibrationAction::Disable),
                Just(CalibrationAction::Reset)
            ],
            channel.clone()
        )
            .prop_map(|(action, channel)| Command::Calibration { action, channel }),
        Just(Command::ClearFault),
        Just(Command::DebugPanic),
        (0u32..=10_000).prop_map(|compute_delay_us| Command::DebugDelay { compute_delay_us }),
        (0u64..=10_000).prop_map(|stall_ms| Command::DebugLoggerStall { stall_ms }),
    ]
}

/// Strings near the grammar: valid JSON fragments and unit values, mutated.
fn near_request() -> impl Strategy<Value = String> {
    let key = prop_oneof![
        Just("v"),
        Just("cmd"),
        Just("id"),
        Just("ref"),
        Just("mode"),
        Just("channel"),
        Just("waveform"),
        Just("to"),
        Just("rate_hz"),
    ];
    let val = prop_oneof![
        Just("1".to_string()),
        Just("\"status\"".to_string()),
        Just("\"ref\"".to_string()),
        Just("{\"waveform\":\"sine\",\"amplitude\":\"5um\"}".to_string()),
        "-?[0-9]{0,3}(\\.[0-9]{0,3})?(e-?[0-9]{1,4})? ?(um|µm|m|V|mN|Hz|s|um/s|xx)?"
            .prop_map(|s| format!("\"{s}\"")),
        "-?[0-9]{1,25}".prop_map(|s| s),
        Just("null".to_string()),
        Just("[]".to_string()),
    ];
    proptest::collection::vec((key, val), 0..6).prop_map(|kv| {
        let body: Vec<String> = kv.iter().map(|(k, v)| format!("\"{k}\":{v}")).collect();
        format!("{{{}}}", body.join(","))
    })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    #[test]
    fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..512)) {
        let _ = Request::decode(&bytes);
        let _ = ServerMessage::decode(&bytes);
        let mut r = RequestReader::with_limit(&bytes[..], 128);
        for _ in 0..600 {
            match r.next_request() {
                Ok(Incoming::Closed) | Err(_) => break,
                Ok(_) => {}
            }
        }
    }

    #[test]
    fn arbitrary_strings_never_panic(s in "\\PC{0,200}") {
        let _ = Request::decode(s.as_bytes());
        let _ = selfsense_proto::units::parse_quantity("x", &s);
        let _ = selfsense_proto::table::WaveformTable::parse(&s, 100);
    }

    #[test]
    fn near_misses_give_a_request_or_an_error_with_a_message(s in near_request()) {
        match Request::decode(s.as_bytes()) {
            Ok(r) => {
                // Whatever decodes, encodes back to itself.
                let again = Request::decode(r.encode_line().trim_end().as_bytes()).unwrap();
                prop_assert_eq!(again, r);
            }
            Err(e) => prop_assert!(!e.error.message.is_empty()),
        }
    }

    #[test]
    fn every_request_round_trips(cmd in arb_command(), id in proptest::option::of(any::<u64>())) {
        let r = Request { id, command: cmd };
        let line = r.encode_line();
        prop_assert!(line.len() < selfsense_proto::MAX_LINE_BYTES);
        let back = Request::decode(line.trim_end().as_bytes());
        prop_assert_eq!(back, Ok(r));
    }

    #[test]
    fn quantities_round_trip_through_the_canonical_form(v in -1e6..1e6f64, k in 0usize..8) {
        use selfsense_proto::units::{parse_quantity, Dimension, Quantity};
        let d = [Dimension::Length, Dimension::Force, Dimension::Voltage, Dimension::Time,
                 Dimension::Frequency, Dimension::LengthRate, Dimension::ForceRate,
                 Dimension::VoltageRate][k];
        let q = Quantity::new(v, d);
        prop_assert_eq!(parse_quantity("x", &q.to_string()), Ok(q));
    }
}

/// Issue 13, defects 1 and 2: the daemon read `{"waveform":"file","path":...}` itself
/// (`/dev/zero` grew it to 14 GB, `/etc/shadow` came back in an error). A file reference is
/// refused by the decoder; the table travels inline and is checked point by point.
#[test]
fn a_file_reference_is_refused_and_the_table_travels_inline_checked() {
    let e =
        Request::decode(br#"{"v":1,"cmd":"ref","ref":{"waveform":"file","path":"/etc/shadow"}}"#)
            .unwrap_err();
    assert_eq!(e.error.code, ErrorCode::BadValue);
    assert!(
        e.error.message.contains("opens no file"),
        "{}",
        e.error.message
    );
    let bad = |table: &str| {
        let line = format!(r#"{{"v":1,"cmd":"ref","ref":{{"waveform":"table",{table}}}}}"#);
        Request::decode(line.as_bytes()).unwrap_err().error.message
    };
    let m = bad(r#""signal":"voltage","t_s":[0,0.1,0.1],"values":[0,1,2]"#);
    assert_eq!(
        m,
        "ref.t_s[2] = 0.1 s is not after ref.t_s[1] = 0.1 s: times must increase"
    );
    let m = bad(r#""signal":"voltage","t_s":[0,1],"values":[0]"#);
    assert!(m.contains("one value per time"), "{m}");
    let m = bad(r#""signal":"voltage","t_s":[-1],"values":[0]"#);
    assert!(m.contains("times start at 0"), "{m}");
    let m = bad(r#""signal":"voltage","t_s":[0,"x"],"values":[0,1]"#);
    assert!(m.contains("ref.t_s[1]"), "{m}");
    let m = bad(r#""signal":"heat","t_s":[0],"values":[0]"#);
    assert!(m.contains("ref.signal"), "{m}");
    let m = bad(r#""signal":"voltage","t_s":[],"values":[]"#);
    assert!(m.contains("give 1 to 20000"), "{m}");
    let many = format!(
        r#""signal":"voltage","t_s":[{}],"values":[{}]"#,
        (0..=selfsense_proto::table::MAX_INLINE_TABLE_POINTS)
            .map(|i| i.to_string())
            .collect::<Vec<_>>()
            .join(","),
        vec!["0"; selfsense_proto::table::MAX_INLINE_TABLE_POINTS + 1].join(",")
    );
    assert!(bad(&many).contains("give 1 to 20000"));
}

/// Issue 13, defect 6: with serde_json's `Value` the last of two equal keys won:
/// `{"v":1,"cmd":"status","cmd":"shutdown"}` shut the daemon down and
/// `{"ref":"10V","ref":"149V"}` drove 149 V. A repeated key, at any depth, is `bad-json`.
#[test]
fn duplicate_keys_are_refused_not_the_last_one_wins() {
    for line in [
        r#"{"v":1,"cmd":"status","cmd":"shutdown"}"#,
        r#"{"v":1,"cmd":"ref","ref":"10V","ref":"149V"}"#,
        r#"{"v":1,"v":1,"cmd":"status"}"#,
        r#"{"v":1,"id":1,"id":2,"cmd":"status"}"#,
        r#"{"v":1,"cmd":"ref","ref":{"waveform":"step","to":"1um","to":"50um"}}"#,
        r#"{"v":1,"cmd":"sim-fault","faults":{"adc_read_error":{"start_tick":0,"start_tick":5}}}"#,
    ] {
        let e = Request::decode(line.as_bytes()).unwrap_err();
        assert_eq!(e.error.code, ErrorCode::BadJson, "{line}");
        assert!(
            e.error.message.contains("duplicate key"),
            "{line}: {}",
            e.error.message
        );
    }
    // The same keys once each decode as before.
    assert_eq!(
        Request::decode(br#"{"v":1,"cmd":"status"}"#)
            .unwrap()
            .command,
        Command::Status
    );
}
