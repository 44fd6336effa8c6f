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
    out.push_str(&grasp_text(&s.grasp, s.grasp_force_difference_pct));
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

/// The grasp table of a summary (empty without a grasp): per finger the force, the touch,
/// the overshoot, the settling, the held force and its error, the outcome; then the
/// difference of the fingers' forces.
pub fn grasp_text(grasp: &[crate::grasp::FingerGrasp], difference_pct: Option<f64>) -> String {
    let mut out = String::new();
    let s_grasp = grasp;
    if !s_grasp.is_empty() {
        out.push_str(&format!(
            "\ngrasp: {:<8} {:>9} {:>9} {:>11} {:>13} {:>12} {:>10}  outcome\n",
            "finger", "force mN", "touch s", "overshoot %", "settled [ms]", "held mN", "error %"
        ));
        for g in s_grasp {
            let outcome = if g.no_object {
                "no object"
            } else if g.slipped {
                "SLIPPED"
            } else if g.held_s.is_finite() {
                "held"
            } else {
                "not held"
            };
            out.push_str(&format!(
                "       {:<8} {:>9} {:>9} {:>11} {:>13} {:>12} {:>10}  {outcome} ({:.1} s)\n",
                g.channel,
                num(g.force_n, 1e3, 3),
                num(g.touch_s, 1.0, 3),
                num(g.overshoot_pct, 1.0, 2),
                num(g.settle_ms, 1.0, 1),
                num(g.held_force_n, 1e3, 4),
                num(g.steady_error_pct, 1.0, 2),
                g.held_for_s
            ));
        }
        if let Some(d) = difference_pct {
            out.push_str(&format!(
                "       the fingers' held forces differ by {d:.2} % of the force\n"
            ));
        }
    }
    out
}
