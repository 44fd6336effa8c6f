//! What the daemon's answers look like on a terminal: the status, the loop's timing, the
//! limits.

use selfsense_proto::status::{ContactState, Limits, LoopState, StatusReport};

fn num(v: f64, scale: f64, prec: usize) -> String {
    if v.is_finite() {
        format!("{:.*}", prec, v * scale)
    } else {
        "-".into()
    }
}

/// `v` rounded to 9 significant digits and printed without trailing zeros: the limits are
/// written in the model file in engineering units and come back in SI, so `-60 um` is
/// `-5.9999999999999995e-5 m`; it prints as -60.
pub fn tidy(v: f64) -> String {
    if !v.is_finite() || v == 0.0 {
        return if v == 0.0 { "0".into() } else { format!("{v}") };
    }
    let digits = 9 - 1 - v.abs().log10().floor() as i32;
    let p = 10f64.powi(digits);
    let r = (v * p).round() / p;
    // The division may leave ...0000001 again: print the shortest of a 9-digit form.
    let s = format!("{:.*}", digits.max(0) as usize, r);
    let s = if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    };
    if s == "-0" {
        "0".into()
    } else {
        s
    }
}

/// The answer to `limits`.
pub fn limits_text(l: &Limits) -> String {
    format!(
        "|U| at most        {} V\nslew at most       {} V/s\nreference range    {} to {} um\n\
         ramp down          {} V/s\n(read only: the hard limits are set in the model file alone)\n",
        tidy(l.u_max_v),
        tidy(l.slew_v_per_s),
        tidy(l.y_ref_min_m * 1e6),
        tidy(l.y_ref_max_m * 1e6),
        tidy(l.ramp_down_v_per_s)
    ) + &match l.f_ref_max_n {
        Some(f) => format!("force range        +/-{} mN (force mode)\n", tidy(f * 1e3)),
        None => "force mode         none (the model has no [force_control])\n".into(),
    }
}

/// The answer to `status`.
/// How many ticks the channel rows lag the loop, when it is more than 0.1 s of ticks (a
/// loaded machine; `None` otherwise).
fn rows_behind(r: &StatusReport) -> Option<u64> {
    let behind = r.ticks.saturating_sub(r.frames_tick?);
    (behind as f64 > 0.1 * r.sample_rate_hz).then_some(behind)
}

pub fn status_text(r: &StatusReport) -> String {
    let mut out = String::new();
    let state = match &r.loop_state {
        LoopState::Configured => "configured".to_string(),
        LoopState::Inactive => "inactive (outputs at 0 V)".to_string(),
        LoopState::Active => "active".to_string(),
        LoopState::Fault { reason } => format!("FAULT: {reason}"),
    };
    out.push_str(&format!(
        "selfsensed: {state}; {} Hz, backend {}, {} ticks\n",
        r.sample_rate_hz,
        if r.backend.is_empty() {
            "?"
        } else {
            &r.backend
        },
        r.ticks
    ));
    if let Some(g) = &r.realtime {
        out.push_str(&format!(
            "real-time: SCHED_FIFO {}, memory {}, PREEMPT_RT {}{}\n",
            g.sched_fifo_priority
                .map_or("refused".into(), |p| format!("priority {p}")),
            if g.memory_locked {
                "locked"
            } else {
                "NOT locked"
            },
            if g.preempt_rt { "yes" } else { "no" },
            g.cpus
                .as_ref()
                .map_or(String::new(), |c| format!(", CPUs {c:?}"))
        ));
        for reason in &g.refusals {
            out.push_str(&format!("  not real-time: {reason}\n"));
        }
    }
    out.push_str(&format!(
        "{:<3} {:<8} {:<8} {:>10} {:>10} {:>10} {:>9} {:>8}  fault\n",
        "ch", "mode", "contact", "y_ref[um]", "y_hat[um]", "F_hat[mN]", "U[V]", "Uo[V]"
    ));
    for c in &r.channels {
        let mode = r
            .modes
            .get(c.channel as usize)
            .map_or(c.mode.as_str(), String::as_str);
        out.push_str(&format!(
            "{:<3} {:<8} {:<8} {:>10} {:>10} {:>10} {:>9} {:>8}  {}\n",
            c.channel,
            mode,
            match c.contact {
                ContactState::Contact => "contact",
                ContactState::Free => "free",
            },
            c.signals.y_ref_m.map_or("-".into(), |v| num(v, 1e6, 3)),
            num(c.signals.y_hat_m, 1e6, 3),
            num(c.signals.f_hat_n, 1e3, 3),
            num(c.signals.u_v, 1.0, 2),
            num(c.signals.uo_v, 1.0, 3),
            c.fault.as_deref().unwrap_or("-")
        ));
    }
    if let Some(behind) = rows_behind(r) {
        out.push_str(&format!(
            "  (these rows are from tick {}, {behind} ticks behind the loop: the logger is \
             catching up, nothing is lost)\n",
            r.frames_tick.unwrap_or(0)
        ));
    }
    if let Some(t) = &r.timing {
        out.push_str(&t.to_string());
        out.push('\n');
    }
    out.push_str(&format!(
        "telemetry: {} frames dropped (ring full)\n",
        r.telemetry_dropped
    ));
    match &r.recording {
        Some(rec) => out.push_str(&format!(
            "recording: {} ({})\n",
            rec.path,
            rec.format.as_str()
        )),
        None => out.push_str("recording: no\n"),
    }
    if let Some(h5) = &r.recording_hdf5 {
        out.push_str(&format!("recording HDF5: {h5}\n"));
    }
    if let Some(e) = &r.recording_error {
        out.push_str(&format!("recording ERROR: {e}\n"));
    }
    for (ch, c) in r.calibration.iter().enumerate() {
        if !c.configured {
            continue;
        }
        out.push_str(&format!(
            "calibration channel {ch}: {} ({}), {} updates, {} (`selfsense calibration show`)\n",
            if c.enabled {
                "learning"
            } else {
                "not learning"
            },
            c.learns,
            c.updates,
            c.applies
        ));
    }
    if r.compute_delay_us > 0 {
        out.push_str(&format!(
            "DEBUG: compute delay of {} us in every tick\n",
            r.compute_delay_us
        ));
    }
    for (ch, t) in r.sim_faults.iter().enumerate() {
        match t.get("source").and_then(|s| s.as_str()) {
            Some("config") => out.push_str(&format!(
                "SIM FAULT channel {ch}: the config's [backend.sim.plant] faults\n"
            )),
            Some(_) => out.push_str(&format!(
                "SIM FAULT channel {ch}: {} (windows from {}, asked at tick {})\n",
                t.get("faults").unwrap_or(&serde_json::Value::Null),
                if t.get("origin").and_then(|o| o.as_str()) == Some("start") {
                    "tick 0"
                } else {
                    "that tick"
                },
                t.get("at_tick").and_then(|v| v.as_u64()).unwrap_or(0)
            )),
            None => {}
        }
    }
    if r.logger_stall_ms > 0 {
        out.push_str(&format!(
            "DEBUG: the logger sleeps {} ms after every batch\n",
            r.logger_stall_ms
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn report(ticks: u64, frames_tick: Option<u64>) -> StatusReport {
        serde_json::from_value(serde_json::json!({
            "loop_state": {"state": "active"},
            "sample_rate_hz": 20_000.0,
            "channels": [],
            "timing": null,
            "realtime": null,
            "recording": null,
            "telemetry_dropped": 0,
            "ticks": ticks,
            "frames_tick": frames_tick,
        }))
        .expect("a status report")
    }

    /// CI: 8,000 ticks after `mode observe` the rows still said control (the logger a
    /// second of frames behind on a loaded machine). The text says so past 0.1 s of ticks.
    #[test]
    fn rows_that_lag_the_loop_say_how_far() {
        let lagging = status_text(&report(1_000_000, Some(990_000)));
        assert!(
            lagging.contains("these rows are from tick 990000, 10000 ticks behind the loop"),
            "{lagging}"
        );
        for r in [
            report(1_000_000, Some(999_000)),
            report(1_000_000, None),
            report(5, Some(10)),
        ] {
            assert!(!status_text(&r).contains("behind the loop"));
        }
    }
}
