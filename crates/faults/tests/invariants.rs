//! Property tests of the engine's output invariants (issue 7, "whatever the controller or
//! the observer compute"): for any configured hard limit and slew limit, any sequence of
//! commands (modes, voltage and reference waveforms including absurd and non-finite values,
//! resets, faults and clears) and any injected plant faults (read and write errors, stuck
//! U_o, rails, noise bursts, a NaN U_o), every voltage the engine hands to the backend
//!
//! - is finite (NaN and infinity never reach the DAC),
//! - satisfies |U| <= u_max of the config file,
//! - differs from the previous one by at most slew * Ts,
//!
//! and a non-finite estimate or command puts the channel in the fault state at once. The
//! limits come from the config file only: no command can raise them (the engine's
//! `Command` has no limit variant, and the absurd voltages below are clamped).

use proptest::prelude::*;
use selfsense_engine::{Command, EngineOptions, Table, Waveform};
use selfsense_faults::{paper_plan, sim_engine, UoOverride};
use selfsense_plant::{FaultInjection, FaultWindow, NoiseBurst, PlantParams, Rail, RailFault};
use selfsense_telemetry::{events, Mode};

fn value() -> impl Strategy<Value = f64> {
    prop_oneof![
        6 => -300.0..300.0_f64,
        1 => -1e12..1e12_f64,
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(f64::NEG_INFINITY),
    ]
}

fn wave(scale: f64) -> impl Strategy<Value = Waveform> {
    prop_oneof![
        value().prop_map(move |v| Waveform::Constant(v * scale)),
        (-200.0..200.0_f64, 0.1..5000.0_f64, -100.0..100.0_f64).prop_map(move |(a, f, o)| {
            Waveform::sine(a * scale, f, o * scale, None).unwrap_or(Waveform::Constant(0.0))
        }),
        prop::collection::vec((0.0..0.1_f64, -300.0..300.0_f64), 1..6).prop_map(move |mut p| {
            p.sort_by(|a, b| a.0.total_cmp(&b.0));
            let p = p.into_iter().map(|(t, v)| (t, v * scale)).collect();
            Waveform::Linear(
                Table::new(p).unwrap_or_else(|_| Table::new(vec![(0.0, 0.0)]).unwrap()),
            )
        }),
    ]
}

fn mode() -> impl Strategy<Value = Mode> {
    prop_oneof![Just(Mode::Off), Just(Mode::Observe), Just(Mode::Control)]
}

/// A [`Command`] that proptest can clone and print.
#[derive(Debug, Clone)]
enum Cmd {
    Mode(Mode),
    Volt(Waveform),
    Ref(Waveform),
    Reset,
    Fault,
    Clear,
}

impl Cmd {
    fn command(self) -> Command {
        match self {
            Cmd::Mode(mode) => Command::SetMode {
                channel: None,
                mode,
            },
            Cmd::Volt(w) => Command::SetVoltage {
                channel: 0,
                wave: Box::new(w),
            },
            Cmd::Ref(w) => Command::SetReference {
                channel: 0,
                wave: Box::new(w),
            },
            Cmd::Reset => Command::ResetChargeAmp { channel: None },
            Cmd::Fault => Command::Fault,
            Cmd::Clear => Command::ClearFault,
        }
    }
}

fn command() -> impl Strategy<Value = Cmd> {
    prop_oneof![
        3 => mode().prop_map(Cmd::Mode),
        3 => wave(1.0).prop_map(Cmd::Volt),
        // References in metres: 1e-7 scales the values to +/-30 um (and beyond).
        3 => wave(1e-7).prop_map(Cmd::Ref),
        1 => Just(Cmd::Reset),
        1 => Just(Cmd::Fault),
        1 => Just(Cmd::Clear),
    ]
}

fn window() -> impl Strategy<Value = Option<FaultWindow>> {
    prop_oneof![
        3 => Just(None),
        1 => (0..1500_u64, 1..40_u64).prop_map(|(s, n)| Some(FaultWindow::ticks(s, n))),
        1 => (0..1500_u64).prop_map(|s| Some(FaultWindow::persistent(s))),
    ]
}

fn faults() -> impl Strategy<Value = FaultInjection> {
    (
        window(),
        window(),
        window(),
        (window(), any::<bool>()),
        (window(), 0.0..2.0_f64),
    )
        .prop_map(|(r, w, s, (rail, pos), (nb, rms))| FaultInjection {
            adc_read_error: r,
            dac_write_error: w,
            uo_stuck: s,
            uo_at_rail: rail.map(|window| RailFault {
                window,
                rail: if pos { Rail::Positive } else { Rail::Negative },
            }),
            noise_burst: nb.map(|window| NoiseBurst { window, rms_v: rms }),
        })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    #[test]
    fn written_voltage_is_finite_clamped_and_slew_limited(
        u_max in 5.0..250.0_f64,
        slew in 1e3..1e6_f64,
        ramp in 100.0..1e5_f64,
        plant_faults in faults(),
        nan_uo in window(),
        script in prop::collection::vec((command(), 1..250_usize), 1..10),
    ) {
        let limits = [
            format!("limits.u_max_v={u_max}"),
            format!("limits.slew_v_per_s={slew}"),
            format!("limits.ramp_down_v_per_s={ramp}"),
        ];
        let limits: Vec<&str> = limits.iter().map(String::as_str).collect();
        let params = PlantParams { faults: plant_faults, ..PlantParams::default() };
        let mut e = sim_engine(&[(paper_plan(&limits), params)], EngineOptions::default());
        e.daq_mut().set_uo_override(nan_uo.map(|window| UoOverride {
            channel: 0,
            window,
            value_v: f64::NAN,
        }));
        let slew_step = slew * e.ts_s();
        for (cmd, ticks) in script {
            drop(e.apply(cmd.command()));
            for _ in 0..ticks {
                let f = e.tick()[0];
                if f.events & events::NON_FINITE != 0 {
                    // The safe state at once: the channel leaves this tick in fault (its
                    // frame still shows the mode it ran in), and this tick's output was
                    // already the stage's ramp or the fault ramp.
                    prop_assert_eq!(e.mode(0), Mode::Fault);
                }
            }
        }
        let w = e.daq().written_v(0);
        let mut last = 0.0_f64;
        for (k, v) in w.iter().enumerate() {
            prop_assert!(v.is_finite(), "tick {}: {}", k, v);
            prop_assert!(v.abs() <= u_max, "tick {}: |{}| > {}", k, v, u_max);
            prop_assert!((v - last).abs() <= slew_step * (1.0 + 1e-12) + 1e-12,
                "tick {}: step {} > {}", k, (v - last).abs(), slew_step);
            last = *v;
        }
    }
}
