//! The summary of a recording as the tables `selfsense metrics` and `summary` print.

use crate::metrics::Summary;

fn num(v: f64, scale: f64, prec: usize) -> String {
    if v.is_finite() {
        format!("{:.*}", prec, v * scale)
    } else {
        "-".into()
    }
}

fn opt(v: Option<f64>, scale: f64, prec: usize) -> String {
    v.map_or("-".into(), |v| num(v, scale, prec))
}

/// The summary as tables.
pub fn summary_text(s: &Summary) -> String {
    let mut out = format!(
        "recording: {} ticks ({:.3} s), {} frames, {} dropped\n",
        s.ticks, s.duration_s, s.frames, s.dropped_frames
    );
    if s.anomalies.total() > 0 {
        out.push_str(&format!("ANOMALIES: {}\n", s.anomalies.describe()));
    }
    for c in &s.channels {
        out.push_str(&format!(
            "\nchannel {}: {} frames, peak |U| {:.2} V\n",
            c.channel, c.frames, c.peak_abs_u_v
        ));
        if !c.steps.is_empty() {
            out.push_str(&format!(
                "  {:<22} {:>8} {:>12} {:>13} {:>13}  signal\n",
                "step [um]", "at [s]", "overshoot %", "settling [ms]", "static err %"
            ));
            for st in &c.steps {
                out.push_str(&format!(
                    "  {:<22} {:>8.3} {:>12} {:>13} {:>13}  {}\n",
                    format!("{:.3} -> {:.3}", st.step.from_m * 1e6, st.step.to_m * 1e6),
                    st.step.t_start_s,
                    opt(st.overshoot_pct, 1.0, 2),
                    opt(st.settling_time_s, 1e3, 1),
                    opt(st.steady_state_error_pct, 1.0, 3),
                    st.signal
                ));
            }
        }
        if !c.error_windows.is_empty() {
            out.push_str(&format!(
                "  {:<30} {:>14} {:>14} {:>14} {:>14}\n",
                "window", "max|y err| um", "rms y err um", "max|F err| mN", "rms F err mN"
            ));
            for w in &c.error_windows {
                out.push_str(&format!(
                    "  {:<30} {:>14} {:>14} {:>14} {:>14}\n",
                    w.window.name,
                    opt(w.y_error_m.max_abs, 1e6, 4),
                    opt(w.y_error_m.rms, 1e6, 4),
                    opt(w.f_error_n.max_abs, 1e3, 4),
                    opt(w.f_error_n.rms, 1e3, 4)
                ));
            }
        }
    }
    out
}
