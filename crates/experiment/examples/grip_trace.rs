//! Where each finger's F_hat error comes from over an experiment (a grasp, a pick): the means
//! over every `EVERY_S` seconds, per channel, of the true force, F_hat and F_ref, the voltage, and F_hat -
//! F_true split into its charge terms (each over beta, mN): the measured charge's error (the
//! re-baselines at the charge-amplifier resets), the leakage's, the absorption's, and the
//! free-charge model's (hysteresis, creep, the amplifier's slow dynamics). `cargo run
//! --release -p selfsense-experiment --example grip_trace -- EXPERIMENT.toml [EVERY_S]`.

use std::path::PathBuf;

use selfsense_experiment::Experiment;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let path = PathBuf::from(args.next().ok_or("give an experiment file")?);
    let every: f64 = args.next().map_or(Ok(1.0), |s| s.parse())?;
    // Optionally every tick from T0 to T1, s.
    let t0: f64 = args.next().map_or(Ok(f64::INFINITY), |s| s.parse())?;
    let t1: f64 = args.next().map_or(Ok(f64::NEG_INFINITY), |s| s.parse())?;
    let exp = Experiment::load(&path)?;
    let beta = exp.plan.observer.beta_c_per_n;
    let mut next = [every; 2];
    let mut acc = [[0.0_f64; 10]; 2];
    let mut n = [0_u64; 2];
    println!(
        "t_s ch F_true F_hat F_ref U_v | F_hat-F_true = reset + leak + da + model (mN) | object_um"
    );
    exp.run_inspect(&mut |f, e| {
        let ch = f.channel as usize;
        if ch >= 2 {
            return Ok(());
        }
        let (Some(t), Some(o)) = (e.daq().channel_truth(ch), e.observer(ch)) else {
            return Ok(());
        };
        {
            let s = o.last_static();
            let mn = |q: f64| q / beta * 1e3;
            let e_meas = s.q_c - t.charge_c;
            let e_leak = t.leakage_c - s.leakage_c;
            let e_da = t.q_da_c - s.q_da_c;
            let q_disp = t.charge_c - beta * t.f_n - t.leakage_c - t.q_da_c;
            let e_model = q_disp - (s.q_cr_c - s.q_da_c + s.q_hys_c);
            let centre = e.daq().object_truth().map_or(f64::NAN, |o| o.center_m);
            if f.t_s >= t0 && f.t_s <= t1 {
                println!(
                    "tick {:.5} {} F {:.4} F_hat {:.4} U {:.4} ev {:#x} reset {:+.4} model {:+.4} x {:+.4}",
                    f.t_s,
                    ch,
                    f.f_true_n * 1e3,
                    f.f_hat_n * 1e3,
                    f.u_v,
                    f.events & 0xff,
                    mn(e_meas),
                    mn(e_model),
                    centre * 1e6
                );
            }
            let row = [
                f.f_true_n * 1e3,
                f.f_hat_n * 1e3,
                f.f_ref_n * 1e3,
                f.u_v,
                (f.f_hat_n - f.f_true_n) * 1e3,
                mn(e_meas),
                mn(e_leak),
                mn(e_da),
                mn(e_model),
                centre * 1e6,
            ];
            for (a, v) in acc[ch].iter_mut().zip(row) {
                *a += v;
            }
            n[ch] += 1;
        }
        if f.t_s + 1e-9 >= next[ch] {
            next[ch] += every;
            let m: Vec<f64> = acc[ch].iter().map(|a| a / n[ch].max(1) as f64).collect();
            println!(
                "{:7.2} {} {:6.4} {:6.4} {:6.4} {:7.3} | {:+7.4} = {:+7.4} {:+7.4} {:+7.4} {:+7.4} | {:+.3}",
                f.t_s, ch, m[0], m[1], m[2], m[3], m[4], m[5], m[6], m[7], m[8], m[9]
            );
            acc[ch] = [0.0; 10];
            n[ch] = 0;
        }
        Ok(())
    })?;
    Ok(())
}
