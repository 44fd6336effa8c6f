//! The hold of a pick (experiments/pick-1mn.toml, pick-3mn.toml) measured on the plant's
//! truth, as docs/gripper.md reports it: per finger the 1 s means of the true force over the
//! experiment's first metrics window (lowest and highest, and their error against the grasp
//! force), the move of the true force at each of the charge amplifier's resets inside it
//! (its mean over the 100 ms before the relay closes against the 100 ms from 100 ms after),
//! and whether the object was ever dropped. `cargo run --release -p selfsense-experiment
//! --example pick_hold -- EXPERIMENT.toml`. With `PICK_HOLD_CAL=1` it also prints each
//! channel's self-calibration parameters and standard deviations every 10 s (on stderr).

use std::path::PathBuf;

use selfsense_experiment::Experiment;
use selfsense_telemetry::events;

/// One finger's record: (t, true force N, reset relay closed) per tick.
type Trace = Vec<(f64, f64, bool)>;

fn mean(trace: &Trace, a: f64, b: f64) -> f64 {
    let (sum, n) = trace
        .iter()
        .filter(|x| x.0 >= a && x.0 < b)
        .fold((0.0, 0_u64), |(s, n), x| (s + x.1, n + 1));
    sum / n as f64
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let path = PathBuf::from(std::env::args().nth(1).ok_or("give an experiment file")?);
    let exp = Experiment::load(&path)?;
    let window = exp
        .raw
        .metrics
        .window
        .first()
        .ok_or("the experiment has no [[metrics.window]]")?;
    // The grasp force (NaN without a [[grasp]]: errors in % are then NaN).
    let (t0, t1) = (window.t_start_s, window.t_end_s);
    let force = exp
        .raw
        .grasp
        .first()
        .map_or(f64::NAN, |g| g.force_mn * 1e-3);
    let release = exp.raw.release.first().map_or(f64::INFINITY, |r| r.at_s);
    let mut traces: [Trace; 2] = [Vec::new(), Vec::new()];
    let mut dropped = false;
    exp.run_inspect(&mut |f, e| {
        if let Some(t) = traces.get_mut(f.channel as usize) {
            t.push((f.t_s, f.f_true_n, f.events & events::RESET_RELAY != 0));
        }
        if std::env::var_os("PICK_HOLD_CAL").is_some() && f.tick % 200_000 == 0 {
            if let Some(c) = e.observer(f.channel as usize).and_then(|o| o.calibration()) {
                let s = c.state();
                eprintln!(
                    "t {:.0} ch {} theta {:?} sd {:?}",
                    f.t_s,
                    f.channel,
                    s.theta[..s.n]
                        .iter()
                        .map(|x| (x * 1e3).round() / 1e3)
                        .collect::<Vec<_>>(),
                    s.sd[..s.n]
                        .iter()
                        .map(|x| (x * 1e3).round() / 1e3)
                        .collect::<Vec<_>>()
                );
            }
        }
        dropped |= f.t_s < release && e.daq().object_truth().is_some_and(|o| o.dropped);
        Ok(())
    })?;
    println!(
        "{}: grasp at {} mN, window {t0}-{t1} s, dropped before the release: {dropped}",
        exp.raw.name,
        force * 1e3
    );
    for (ch, trace) in traces.iter().enumerate() {
        let means: Vec<f64> = (t0 as u64..t1 as u64)
            .map(|s| mean(trace, s as f64, s as f64 + 1.0))
            .collect();
        let lo = means.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = means.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let at = |v: f64| t0 + means.iter().position(|&m| m == v).unwrap_or(0) as f64;
        let pct = |x: f64| (x - force) / force * 100.0;
        println!(
            "finger {ch}: 1 s means {:.4} mN (from {} s) to {:.4} mN (from {} s), {:+.2} to {:+.2} %; window mean {:.4} mN ({:+.2} %)",
            lo * 1e3,
            at(lo),
            hi * 1e3,
            at(hi),
            pct(lo),
            pct(hi),
            mean(trace, t0, t1) * 1e3,
            pct(mean(trace, t0, t1))
        );
        let resets: Vec<f64> = trace
            .windows(2)
            .filter(|w| w[1].2 && !w[0].2 && w[1].0 > t0 && w[1].0 < t1)
            .map(|w| w[1].0)
            .collect();
        let jumps: Vec<f64> = resets
            .iter()
            .map(|&t| mean(trace, t + 0.1, t + 0.2) - mean(trace, t - 0.105, t - 0.005))
            .collect();
        let worst = jumps.iter().fold(0.0_f64, |m, j| m.max(j.abs()));
        println!(
            "finger {ch}: {} resets in the window, the true force moved at most {:.4} mN ({})",
            resets.len(),
            worst * 1e3,
            jumps
                .iter()
                .map(|j| format!("{:+.4}", j * 1e3))
                .collect::<Vec<_>>()
                .join(" ")
        );
    }
    Ok(())
}
