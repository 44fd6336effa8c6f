//! The self-calibration's parameters over an experiment: every `EVERY_S` seconds, time, mode,
//! y_true - y_hat, F_true, F_hat, the number of updates and each parameter with its
//! standard deviation. `cargo run --release -p selfsense-experiment --example
//! calibration_trace -- EXPERIMENT.toml [EVERY_S]`.

use std::path::PathBuf;

use selfsense_experiment::Experiment;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let path = PathBuf::from(args.next().ok_or("give an experiment file")?);
    let every: f64 = args.next().map_or(Ok(1.0), |s| s.parse())?;
    let exp = Experiment::load(&path)?;
    let mut next = 0.0;
    exp.run_inspect(&mut |f, e| {
        if f.t_s + 1e-9 >= next {
            next += every;
            if let Some(c) = e.observer(0).and_then(|o| o.calibration()) {
                let s = c.state();
                let th: Vec<String> = (0..s.n)
                    .map(|i| format!("{:+.3}({:.3})", s.theta[i], s.sd[i]))
                    .collect();
                println!(
                    "{:7.2} {:8} u={:6.2} uo={:6.2} ev={:x} e_y={:+7.3}um F={:6.3}mN F_hat={:6.3}mN corr={:+.3}nC upd={} exc={:.1}s app={:.2} rrms={:.3}nC {}",
                    f.t_s,
                    f.mode.as_str(),
                    f.u_v,
                    f.uo_v,
                    f.events,
                    (f.y_hat_m - f.y_true_m) * 1e6,
                    f.f_true_n * 1e3,
                    f.f_hat_n * 1e3,
                    s.correction_c * 1e9,
                    s.updates,
                    s.excited_s,
                    s.applied,
                    s.residual_rms_c * 1e9,
                    th.join(" ")
                );
            }
        }
        Ok(())
    })?;
    Ok(())
}
