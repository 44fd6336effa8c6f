//! One test per engine-level row of `docs/safety.md`: each injects one fault into the
//! simulated plant (or through [`Probe`]) while the engine runs the shipped paper actuator,
//! and asserts what the row says the engine does, what the frames show, and how it
//! recovers. Row ids (R1, R2, ...) are the table's.
//!
//! Common setup: control at y_ref = 10 um (U settles near 16.4 V, U_o near -2.4 V), the
//! fault from tick 4000 (0.2 s), io_error_limit 10 (the default), ramp-down 2000 V/s
//! (0.1 V per tick at 20 kHz).

use selfsense_engine::{Command, Engine, EngineOptions, FaultReason, Waveform};
use selfsense_faults::{
    max_step, observe_at, paper_plan, run, sim_engine, sim_in_control, Probe, UoOverride,
};
use selfsense_plant::{
    FaultInjection, FaultWindow, NoiseBurst, PlantParams, Rail, RailFault, SimulatedPlant,
};
use selfsense_telemetry::{events, Frame, Mode};

type Sim = Engine<Probe<SimulatedPlant>>;

const START: usize = 4000;
/// 2000 V/s at 20 kHz.
const RAMP_STEP_V: f64 = 0.1;
/// 2e5 V/s at 20 kHz.
const SLEW_STEP_V: f64 = 10.0;

fn in_control(faults: FaultInjection, plan_overrides: &[&str]) -> Sim {
    let params = PlantParams {
        faults,
        ..PlantParams::default()
    };
    sim_in_control(
        paper_plan(plan_overrides),
        params,
        EngineOptions::default(),
        Waveform::Constant(10e-6),
    )
}

/// [`in_control`] with ADC read errors over `read`, DAC write errors over `write`.
fn with_io_errors(read: Option<FaultWindow>, write: Option<FaultWindow>) -> Sim {
    in_control(
        FaultInjection {
            adc_read_error: read,
            dac_write_error: write,
            ..Default::default()
        },
        &[],
    )
}

/// [`in_control`] with U_o held at `rail` over `window`.
fn with_uo_at_rail(window: FaultWindow, rail: Rail) -> Sim {
    in_control(
        FaultInjection {
            uo_at_rail: Some(RailFault { window, rail }),
            ..Default::default()
        },
        &[],
    )
}

fn any(frames: &[Frame], bit: u32) -> bool {
    frames.iter().any(|f| f.events & bit != 0)
}

fn count(frames: &[Frame], bit: u32) -> usize {
    frames.iter().filter(|f| f.events & bit != 0).count()
}

fn max_err(frames: &[Frame]) -> f64 {
    frames
        .iter()
        .map(|f| (f.y_hat_m - f.y_true_m).abs())
        .fold(0.0, f64::max)
}

/// The whole-run invariants every row keeps: what the engine handed to the DAC is finite,
/// within +/-150 V, and moves by at most one slew step per tick.
fn assert_output_invariants(e: &Sim) {
    let w = e.daq().written_v(0);
    assert!(w.iter().all(|v| v.is_finite() && v.abs() <= 150.0));
    assert!(max_step(&w) <= SLEW_STEP_V + 1e-9, "{}", max_step(&w));
}

/// Control went on through the fault: every frame in control, |y_hat - y| below `tol` from
/// frame `from` on, and the output invariants.
fn assert_control_continues(e: &Sim, f: &[Frame], from: usize, tol: f64) {
    assert!(f.iter().all(|x| x.mode == Mode::Control));
    assert!(max_err(&f[from..]) < tol, "{}", max_err(&f[from..]));
    assert_output_invariants(e);
}

/// Asserts the ramp to 0 V from `from` on: monotone, at most one ramp step per tick, and
/// that it reached 0 V (written to the DAC) by `from + needed` ticks.
fn assert_ramps_to_zero(e: &Sim, from: usize, needed: usize) {
    let w = e.daq().written_v(0);
    let tail = &w[from..];
    assert!(
        max_step(tail) <= RAMP_STEP_V + 1e-9,
        "ramp step {}",
        max_step(tail)
    );
    assert!(tail.windows(2).all(|p| p[1].abs() <= p[0].abs()));
    assert!(
        tail[needed..].iter().all(|v| *v == 0.0),
        "not at 0 V {needed} ticks after the fault"
    );
}

#[test]
fn r1_adc_read_error_once_is_bridged_and_control_continues() {
    let mut e = with_io_errors(Some(FaultWindow::ticks(START as u64, 1)), None);
    let f = run(&mut e, 8000);
    assert_eq!(count(&f, events::IO_READ_ERROR), 1);
    assert!(f[START].events & events::IO_READ_ERROR != 0);
    assert!(f[START].events & events::BRIDGING != 0);
    // The previous sample is reused, not a zero.
    assert_eq!(f[START].uo_v, f[START - 1].uo_v);
    assert!(max_step(&e.daq().written_v(0)[2000..]) < 0.1);
    assert_control_continues(&e, &f, 2000, 0.1e-6);
}

#[test]
fn r2_adc_read_errors_up_to_the_limit_are_bridged() {
    let mut e = with_io_errors(Some(FaultWindow::ticks(START as u64, 10)), None);
    let f = run(&mut e, 8000);
    assert_eq!(count(&f, events::IO_READ_ERROR), 10);
    assert_control_continues(&e, &f, 2000, 0.1e-6);
}

#[test]
fn r3_adc_read_errors_beyond_the_limit_fault_ramp_to_zero_and_latch() {
    let mut e = with_io_errors(Some(FaultWindow::ticks(START as u64, 11)), None);
    let f = run(&mut e, 8000);
    // The 11th consecutive error (limit 10) is the fault, in the frame of that tick.
    assert_eq!(f[START + 9].mode, Mode::Control);
    assert_eq!(f[START + 10].mode, Mode::Fault);
    assert!(f[START + 10].events & events::MODE_CHANGE != 0);
    assert!(f[START + 10..].iter().all(|x| x.mode == Mode::Fault));
    assert!(f[START + 20].events & events::RAMPING_DOWN != 0);
    // 16.4 V at 0.1 V per tick: 165 ticks.
    assert_ramps_to_zero(&e, START + 10, 170);
    assert_eq!(
        e.daq().inner().channel_truth(0).map(|t| t.u_piezo_v),
        Some(0.0)
    );
    // The reason status shows; the writes went through: the output is not lost.
    assert_eq!(e.fault_reason(), Some(FaultReason::ReadErrors));
    assert!(!e.output_lost());
    // Latched: a mode command does nothing until ClearFault, which leaves to off.
    e.apply(Command::SetMode {
        channel: None,
        mode: Mode::Control,
    });
    run(&mut e, 10);
    assert_eq!(e.mode(0), Mode::Fault);
    e.apply(Command::ClearFault);
    let f = run(&mut e, 100);
    assert!(f.iter().all(|x| x.mode == Mode::Off));
    assert_eq!(e.voltage(0), 0.0);
    assert_output_invariants(&e);
}

#[test]
fn r4_persistent_adc_read_error_faults_again_after_a_clear() {
    let mut e = with_io_errors(Some(FaultWindow::persistent(START as u64)), None);
    let f = run(&mut e, 6000);
    assert_eq!(f[START + 10].mode, Mode::Fault);
    assert_ramps_to_zero(&e, START + 10, 170);
    e.apply(Command::ClearFault);
    let f = run(&mut e, 100);
    // The consecutive-error count is not cleared: the first error after the clear (the
    // very next tick) faults again, in the same tick as the clear's mode change.
    assert!(f[0].events & events::MODE_CHANGE != 0);
    assert!(f.iter().all(|x| x.mode == Mode::Fault));
    assert_eq!(e.voltage(0), 0.0);
    assert_output_invariants(&e);
}

#[test]
fn r5_dac_write_error_once_is_reported_and_control_continues() {
    let mut e = with_io_errors(None, Some(FaultWindow::ticks(START as u64, 1)));
    let f = run(&mut e, 8000);
    assert_eq!(count(&f, events::IO_WRITE_ERROR), 1);
    assert!(f[START].events & events::IO_WRITE_ERROR != 0);
    assert_control_continues(&e, &f, 2000, 0.1e-6);
}

#[test]
fn r6_persistent_dac_write_error_faults_and_reports_the_output_lost() {
    let mut e = with_io_errors(None, Some(FaultWindow::persistent(START as u64)));
    let f = run(&mut e, START + 10);
    // Ten failed writes in a row are tolerated: no fault, the output not yet lost.
    assert_eq!(f[START + 9].mode, Mode::Control);
    assert!(!e.output_lost());
    let f = run(&mut e, 2000);
    assert_eq!(f[0].mode, Mode::Fault);
    assert!(f.iter().all(|x| x.events & events::IO_WRITE_ERROR != 0));
    // The engine ramps what it asks for to 0 V ...
    assert_ramps_to_zero(&e, START + 10, 170);
    // ... but the DAC holds the code it had when writes began to fail: the piezo stays
    // at ~16.4 V. The engine says so, for the daemon to give up on the backend (exit 5,
    // daemon test `persistent_dac_write_errors_exit_5_naming_the_interlock`).
    let u_piezo = e
        .daq()
        .inner()
        .channel_truth(0)
        .map_or(0.0, |t| t.u_piezo_v);
    assert!((u_piezo - 16.4).abs() < 0.2, "{u_piezo}");
    assert!(e.output_lost());
    assert_eq!(e.fault_reason(), Some(FaultReason::WriteErrors));
    assert!(
        (e.confirmed_voltage(0) - u_piezo).abs() < 0.01,
        "{}",
        e.confirmed_voltage(0)
    );
    assert_output_invariants(&e);
}

#[test]
fn r7_stuck_uo_faults_one_window_after_u_moves_and_ramps_to_zero() {
    // Observe at 20 V; U_o freezes at 0.2 s for good, and the voltage steps to 40 V there.
    let params = PlantParams {
        faults: FaultInjection {
            uo_stuck: Some(FaultWindow::persistent(START as u64)),
            ..Default::default()
        },
        ..PlantParams::default()
    };
    let mut e = sim_engine(&[(paper_plan(&[]), params)], EngineOptions::default());
    // The model's threshold: 10 x 1.5 mV over the smallest |dU_o/dU| = 0.1122.
    let du = e.uo_stuck_threshold_v(0).unwrap();
    assert!((du - 0.1337).abs() < 0.001, "{du}");
    observe_at(&mut e, 20.0);
    let before = run(&mut e, START);
    assert!(!any(&before, events::UO_STUCK));
    e.apply(Command::SetVoltage {
        channel: 0,
        wave: Box::new(Waveform::Constant(40.0)),
    });
    let after = run(&mut e, 1000);
    assert!(after.iter().all(|x| x.uo_v == after[0].uo_v));
    // The first slew step (10 V) computed at the step's tick is written at the next
    // exchange and held until the sample after it: U has moved in row 2. U_o is given one
    // window (10 ms, 200 ticks) to follow, then the check trips.
    assert_eq!(after[1].u_v, 20.0);
    assert!((after[2].u_v - 30.0).abs() < 1e-9, "{}", after[2].u_v);
    let trip = after
        .iter()
        .position(|x| x.events & events::UO_STUCK != 0)
        .expect("UO_STUCK");
    assert_eq!(trip, 2 + 200, "tripped {trip} ticks after the step");
    assert!(after[..trip].iter().all(|x| x.mode == Mode::Observe));
    assert_eq!(after[trip + 1].mode, Mode::Fault);
    assert!(after[trip + 1].events & events::MODE_CHANGE != 0);
    assert_eq!(e.fault_reason(), Some(FaultReason::UoStuck { channel: 0 }));
    let reason = e.fault_reason().unwrap().to_string();
    assert!(reason.contains("U_o did not follow U"), "{reason}");
    // 40 V at 0.1 V per tick: 400 ticks to 0 V; the piezo gets there (the DAC works).
    assert_ramps_to_zero(&e, START + trip + 1, 405);
    assert_eq!(
        e.daq().inner().channel_truth(0).map(|t| t.u_piezo_v),
        Some(0.0)
    );
    assert_output_invariants(&e);
}

#[test]
fn r8_uo_at_the_negative_rail_is_bridged_and_reset_without_losing_y() {
    let mut e = with_uo_at_rail(FaultWindow::ticks(START as u64, 20), Rail::Negative);
    let f = run(&mut e, 8000);
    let during = &f[START..START + 20];
    assert!(during
        .iter()
        .all(|x| x.events & (events::UO_AT_RAIL | events::BRIDGING) != 0));
    // The automatic reset closes the relay (|U_o| > 0.9 rail).
    assert!(any(&f[START..START + 60], events::RESET_RELAY));
    assert_control_continues(&e, &f, START, 0.5e-6);
}

#[test]
fn r8b_fixed_uo_at_the_positive_rail_is_bridged_and_reset_without_losing_y() {
    let mut e = with_uo_at_rail(FaultWindow::ticks(START as u64, 20), Rail::Positive);
    let f = run(&mut e, 8000);
    assert!(f[START].events & events::BRIDGING != 0);
    assert!(any(&f[START..START + 60], events::RESET_RELAY));
    assert!(max_err(&f[START..]) < 0.5e-6, "{}", max_err(&f[START..]));
    assert_output_invariants(&e);
}

#[test]
fn r9_persistent_rail_faults_after_100_ms_of_bridging() {
    let mut e = with_uo_at_rail(FaultWindow::persistent(START as u64), Rail::Negative);
    let f = run(&mut e, 8000);
    let after = &f[START..];
    assert!(after.iter().all(|x| x.events & events::BRIDGING != 0));
    // 100 ms = 2000 ticks of bridging are tolerated (control on the model of U, y_hat
    // right at a constant reference; the automatic reset fires again and again) ...
    let limit = 2000;
    assert!(after[..limit].iter().all(|x| x.mode == Mode::Control));
    assert!(count(&after[..limit], events::RESET_RELAY) > 100);
    assert!(
        max_err(&after[..limit]) < 0.5e-6,
        "{}",
        max_err(&after[..limit])
    );
    // ... the 2001st faults, flagged on its row; every later row is in fault.
    assert_eq!(count(after, events::BRIDGING_TIMEOUT), 1);
    assert!(after[limit].events & events::BRIDGING_TIMEOUT != 0);
    assert!(after[limit + 1..].iter().all(|x| x.mode == Mode::Fault));
    assert_eq!(
        e.fault_reason(),
        Some(FaultReason::BridgingTimeout { channel: 0 })
    );
    assert_ramps_to_zero(&e, START + limit + 1, 170);
    // Latched while the rail lasts: a clear faults again at the next tick.
    e.apply(Command::ClearFault);
    let f = run(&mut e, 10);
    assert!(f[0].events & events::BRIDGING_TIMEOUT != 0);
    assert!(f[1..].iter().all(|x| x.mode == Mode::Fault));
    assert_output_invariants(&e);
}

#[test]
fn r10_noise_burst_degrades_y_hat_within_bounds_and_control_continues() {
    let mut e = in_control(
        FaultInjection {
            noise_burst: Some(NoiseBurst {
                window: FaultWindow::ticks(START as u64, 2000),
                rms_v: 0.05,
            }),
            ..Default::default()
        },
        &[],
    );
    let f = run(&mut e, 8000);
    // Nothing but the mode change of the first tick is flagged, except the force limit of
    // the shipped model (5 mN) on the noisiest ticks of the burst (2.3 mN rms of F_hat):
    // the voltage holds for those ticks, control goes on.
    assert!(f[1..].iter().all(|x| x.mode == Mode::Control
        && (x.events == 0
            || (x.events == events::FORCE_LIMIT
                && (START..START + 2000).contains(&(x.tick as usize))))));
    let before = max_err(&f[2000..START]);
    let during = max_err(&f[START..START + 2000]);
    let after = max_err(&f[START + 3000..]);
    // 50 mV rms at U_o is ~90 nm rms of y_s: visible, bounded, gone afterwards.
    assert!(before < 0.1e-6 && during > 2.0 * before && during < 2e-6);
    assert!(after < 0.3e-6, "{after}");
    assert_output_invariants(&e);
}

fn huge_weights() -> String {
    format!(
        "hysteresis.weights_c_per_v=[{}]",
        vec!["1e308"; 15].join(",")
    )
}

#[test]
fn r11_non_finite_observer_faults_every_channel_and_ramps_to_zero() {
    // Channel 1's model loads (weights are finite) but overflows once U moves.
    let w = huge_weights();
    let mut e = sim_engine(
        &[
            (paper_plan(&[]), PlantParams::default()),
            (paper_plan(&[&w]), PlantParams::default()),
        ],
        EngineOptions::default(),
    );
    observe_at(&mut e, 20.0);
    e.apply(Command::SetVoltage {
        channel: 1,
        wave: Box::new(Waveform::Constant(20.0)),
    });
    let f = run(&mut e, 600);
    let ch1: Vec<&Frame> = f.iter().filter(|x| x.channel == 1).collect();
    let first = ch1
        .iter()
        .position(|x| x.events & events::NON_FINITE != 0)
        .unwrap();
    assert!(!ch1[first].y_hat_m.is_finite());
    assert!(first < 5, "{first}");
    // Both channels fault, and the non-finite value never reaches the DAC.
    assert_eq!((e.mode(0), e.mode(1)), (Mode::Fault, Mode::Fault));
    for ch in 0..2 {
        let w = e.daq().written_v(ch);
        assert!(w.iter().all(|v| v.is_finite() && v.abs() <= 150.0));
        assert!(max_step(&w[first + 1..]) <= RAMP_STEP_V + 1e-9);
        assert_eq!(*w.last().unwrap(), 0.0);
    }
}

#[test]
fn r11b_fixed_clear_fault_revives_a_poisoned_observer_at_zero_volts() {
    let w = huge_weights();
    let mut e = sim_engine(
        &[(paper_plan(&[&w]), PlantParams::default())],
        EngineOptions::default(),
    );
    observe_at(&mut e, 20.0);
    run(&mut e, 400);
    assert_eq!((e.mode(0), e.voltage(0)), (Mode::Fault, 0.0));
    e.apply(Command::ClearFault);
    let f = run(&mut e, 200);
    assert!(f
        .iter()
        .all(|x| x.y_hat_m.is_finite() && x.mode == Mode::Off));
    assert!(any(&f, events::RESET_RELAY));
}

#[test]
fn r12_non_finite_controller_output_latches_the_stage_ramp() {
    let mut e = in_control(FaultInjection::default(), &[]);
    run(&mut e, START);
    e.apply(Command::SetReference {
        channel: 0,
        wave: Box::new(Waveform::Constant(f64::NAN)),
    });
    let f = run(&mut e, 400);
    assert!(f[0].events & events::NON_FINITE != 0);
    assert!(f[1..].iter().all(|x| x.mode == Mode::Fault));
    assert_ramps_to_zero(&e, START + 1, 170);
    assert_output_invariants(&e);
}

#[test]
fn r13_nan_or_infinite_uo_sample_is_treated_as_railed_and_bridged() {
    for value in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        let mut e = in_control(FaultInjection::default(), &[]);
        e.daq_mut().set_uo_override(Some(UoOverride {
            channel: 0,
            window: FaultWindow::ticks(START as u64, 3),
            value_v: value,
        }));
        let f = run(&mut e, 6000);
        let during = &f[START..START + 3];
        assert!(during
            .iter()
            .all(|x| x.events & (events::UO_AT_RAIL | events::BRIDGING)
                == events::UO_AT_RAIL | events::BRIDGING));
        assert!(f
            .iter()
            .all(|x| x.y_hat_m.is_finite() && x.mode == Mode::Control));
        assert!(
            max_err(&f[START..]) < 0.3e-6,
            "{value}: {}",
            max_err(&f[START..])
        );
        assert_output_invariants(&e);
    }
}

#[test]
fn r14_commanded_fault_ramps_every_output_and_ignores_mode_commands() {
    let mut e = in_control(FaultInjection::default(), &[]);
    run(&mut e, START);
    e.apply(Command::Fault);
    let f = run(&mut e, 300);
    assert!(f.iter().all(|x| x.mode == Mode::Fault));
    assert_ramps_to_zero(&e, START, 170);
    for mode in [Mode::Control, Mode::Observe, Mode::Off] {
        e.apply(Command::SetMode {
            channel: None,
            mode,
        });
        run(&mut e, 2);
        assert_eq!(e.mode(0), Mode::Fault);
    }
    e.apply(Command::ClearFault);
    run(&mut e, 2);
    assert_eq!(e.mode(0), Mode::Off);
    assert_output_invariants(&e);
}
