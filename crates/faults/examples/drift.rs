//! Charge-amplifier drift over a long run (issue 7), in simulated time: the paper actuator
//! observed at a constant voltage for HOURS (default 1) on the default simulated truth
//! (leakage, dielectric absorption, creep, 1 mV ADC noise). Leakage walks U_o towards the
//! rail; the engine's automatic reset (|U_o| > 0.9 rail) discharges the feedback capacitor
//! before it gets there, and the observer re-baselines across it.
//!
//! Prints one line a minute and a summary: resets, the largest |U_o|, the largest jump of
//! y_hat across a reset, and the drift of y_hat - y_true.
//!
//!     cargo run --release -p selfsense-faults --example drift -- [HOURS] [VOLTS] [MAX_DRIFT_NM]
//!
//! With MAX_DRIFT_NM (CI passes 20 for the 1-hour run) it is a check: exit status 1 unless at
//! least one automatic reset happened, U_o never reached the rail, no bridged tick moved
//! y_hat by more than MAX_DRIFT_NM / 2 and the drift stayed within MAX_DRIFT_NM.

use selfsense_engine::EngineOptions;
use selfsense_faults::{observe_at, paper_plan, sim_engine};
use selfsense_plant::PlantParams;
use selfsense_telemetry::events;

fn main() {
    let mut args = std::env::args().skip(1);
    let hours: f64 = args.next().and_then(|a| a.parse().ok()).unwrap_or(1.0);
    let volts: f64 = args.next().and_then(|a| a.parse().ok()).unwrap_or(40.0);
    let bound_nm: Option<f64> = match args.next() {
        None => None,
        Some(a) => match a.parse::<f64>() {
            Ok(v) if v > 0.0 => Some(v),
            _ => {
                eprintln!("drift: MAX_DRIFT_NM must be a positive number of nanometres, got {a:?}");
                std::process::exit(2);
            }
        },
    };
    let mut e = sim_engine(
        &[(paper_plan(&[]), PlantParams::default())],
        EngineOptions::default(),
    );
    observe_at(&mut e, volts);
    let rate = 1.0 / e.ts_s();
    let ticks = (hours * 3600.0 * rate) as u64;
    let minute = (60.0 * rate) as u64;
    let (mut resets, mut in_reset, mut max_uo, mut max_jump) = (0u32, false, 0.0_f64, 0.0_f64);
    let (mut err_min, mut err_max) = (f64::INFINITY, f64::NEG_INFINITY);
    let mut last_err = f64::NAN;
    let mut prev_y = f64::NAN;
    // Average the error over a second so the 1 mV noise does not dominate the drift.
    let (mut acc, mut n) = (0.0, 0u32);
    let started = std::time::Instant::now();
    println!("t_min  y_true_um  y_hat_um  err_nm(1 s mean)  uo_v  resets");
    for k in 0..ticks {
        // The engine's Probe records every output: drop them as we go on a long run.
        if k % 100_000 == 0 {
            e.daq_mut().clear_written();
        }
        let f = e.tick()[0];
        let relay = f.events & events::RESET_RELAY != 0;
        if relay && !in_reset {
            resets += 1;
        }
        in_reset = relay;
        max_uo = max_uo.max(f.uo_v.abs());
        if prev_y.is_finite() && (relay || f.events & events::BRIDGING != 0) {
            max_jump = max_jump.max((f.y_hat_m - prev_y).abs());
        }
        prev_y = f.y_hat_m;
        acc += f.y_hat_m - f.y_true_m;
        n += 1;
        if n as f64 >= rate {
            let err = acc / n as f64;
            last_err = err;
            if k >= minute {
                err_min = err_min.min(err);
                err_max = err_max.max(err);
            }
            acc = 0.0;
            n = 0;
        }
        if k % minute == minute - 1 {
            println!(
                "{:5.0}  {:9.4}  {:8.4}  {:8.1}  {:6.3}  {}",
                (k + 1) as f64 / rate / 60.0,
                f.y_true_m * 1e6,
                f.y_hat_m * 1e6,
                last_err * 1e9,
                f.uo_v,
                resets
            );
        }
    }
    println!(
        "{hours} h at {volts} V in {:.0} s of wall time: {resets} automatic resets, max |U_o| \
         {max_uo:.3} V (rail 10 V), largest y_hat step on a bridged tick {:.1} nm; y_hat - y_true \
         (1 s means, after the first minute): {:.1} .. {:.1} nm, drift from minute 1: {:.1} nm; \
         mode at the end: {} (fault reason: {})",
        started.elapsed().as_secs_f64(),
        max_jump * 1e9,
        err_min * 1e9,
        err_max * 1e9,
        (err_max - err_min).max(0.0) * 1e9,
        e.mode(0).as_str(),
        e.fault_reason().map_or("none".into(), |r| r.to_string()),
    );
    if let Some(bound) = bound_nm {
        let drift_nm = (err_max - err_min).max(0.0) * 1e9;
        let mut failed = Vec::new();
        if resets == 0 {
            failed.push("no automatic reset happened".to_owned());
        }
        if max_uo >= 9.99 {
            failed.push(format!("U_o reached the rail ({max_uo:.3} V)"));
        }
        if max_jump * 1e9 > bound / 2.0 {
            failed.push(format!(
                "a bridged tick moved y_hat by {:.1} nm (> {:.1} nm)",
                max_jump * 1e9,
                bound / 2.0
            ));
        }
        if drift_nm.is_nan() || drift_nm > bound {
            failed.push(format!("drift {drift_nm:.1} nm > {bound} nm"));
        }
        if failed.is_empty() {
            println!("DRIFT OK: within {bound} nm");
        } else {
            println!("DRIFT FAIL: {}", failed.join("; "));
            std::process::exit(1);
        }
    }
}
