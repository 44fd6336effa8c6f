//! Human-readable tables of a summary.json (as `selfsense simulate` writes it).

use std::path::Path;

use anyhow::{Context, Result};
use selfsense_analysis::{summarize_recording, MetricsSpec, Window};
use selfsense_record::RecordingMeta;
use serde_json::Value;

/// `selfsense metrics`: the steps and segments found in a daemon recording, their metrics as
/// tables, and the summary as JSON at `json` if given.
pub fn metrics(recording: &Path, json: Option<&Path>) -> Result<()> {
    let spec = selfsense_analysis::spec_from_recording(recording)
        .with_context(|| format!("reading {}", recording.display()))?;
    let summary = summarize_recording(recording, spec, 0.0)
        .with_context(|| format!("summarising {}", recording.display()))?;
    print!("{}", selfsense_analysis::summary_text(&summary));
    if let Some(p) = json {
        std::fs::write(p, serde_json::to_string_pretty(&summary)? + "\n")
            .with_context(|| format!("writing {}", p.display()))?;
    }
    Ok(())
}

/// The table of `path`: a run directory with a summary.json, or a recording (a directory
/// with recording.csv, or a .csv file), summarised over its whole duration.
pub fn summary_of(path: &Path) -> Result<String> {
    if path.is_dir() && path.join("summary.json").is_file() {
        let p = path.join("summary.json");
        let text =
            std::fs::read_to_string(&p).with_context(|| format!("reading {}", p.display()))?;
        let v: Value = serde_json::from_str(&text)
            .with_context(|| format!("{}: not a summary", p.display()))?;
        return Ok(summary_table(&v));
    }
    let csv = if path.is_dir() {
        path.join("recording.csv")
    } else {
        path.to_owned()
    };
    let spec = MetricsSpec {
        steps: Vec::new(),
        error_windows: vec![Window {
            name: "whole recording".into(),
            t_start_s: 0.0,
            t_end_s: f64::MAX,
        }],
    };
    let summary = summarize_recording(&csv, spec, 0.0)
        .with_context(|| format!("summarising {}", csv.display()))?;
    let mut v = serde_json::to_value(summary)?;
    if let (Some(obj), Ok(meta)) = (
        v.as_object_mut(),
        RecordingMeta::read(&selfsense_record::meta_path_for(&csv)),
    ) {
        obj.insert("experiment".into(), meta.experiment.clone().into());
        // A daemon recording ran in real time: its wall time is from its start to its end,
        // as the sidecar has them (none for a recording cut off before its end was written).
        let wall = meta
            .end_time_utc
            .as_deref()
            .and_then(|end| Some(utc_seconds(end)? - utc_seconds(&meta.start_time_utc)?))
            .filter(|w| w.is_finite() && *w >= 0.0);
        obj.insert(
            "wall_time_s".into(),
            wall.map_or(Value::Null, |w| serde_json::json!(w)),
        );
    }
    Ok(summary_table(&v))
}

/// Seconds since 1970 of an RFC 3339 UTC time as the recorder writes it
/// (`2026-12-17T04:40:00.123Z`; fractional seconds optional).
pub fn utc_seconds(s: &str) -> Option<f64> {
    let s = s.strip_suffix('Z')?;
    let (date, time) = s.split_once('T')?;
    let mut d = date.splitn(3, '-').map(|x| x.parse::<i64>().ok());
    let (y, m, day) = (d.next()??, d.next()??, d.next()??);
    let mut t = time.splitn(3, ':');
    let (hh, mm) = (
        t.next()?.parse::<i64>().ok()?,
        t.next()?.parse::<i64>().ok()?,
    );
    let ss: f64 = t.next()?.parse().ok()?;
    if !(1..=12).contains(&m) || !(1..=31).contains(&day) {
        return None;
    }
    // Days from 1970-01-01 of a proleptic Gregorian date (H. Hinnant's days_from_civil).
    let y = if m <= 2 { y - 1 } else { y };
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let doy = (153 * (m + if m > 2 { -3 } else { 9 }) + 2) / 5 + day - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    let days = era * 146_097 + doe - 719_468;
    Some((days * 86_400 + hh * 3600 + mm * 60) as f64 + ss)
}

/// The array at `key` of `v` (empty where there is none).
fn list(v: &Value, key: &str) -> Vec<Value> {
    v.get(key)
        .and_then(Value::as_array)
        .cloned()
        .unwrap_or_default()
}

fn num(v: &Value, key: &str) -> Option<f64> {
    v.get(key).and_then(Value::as_f64)
}

fn fmt_opt(v: Option<f64>, scale: f64, digits: usize) -> String {
    match v {
        Some(x) if x.is_finite() => format!("{:.*}", digits, x * scale),
        _ => "-".to_owned(),
    }
}

/// A plain-text table of the headline numbers of a summary: per step, overshoot, 2 %
/// settling time and steady-state error; per window, the estimation errors of y_hat and
/// F_hat against the truth; peak |U|, ticks, dropped frames and wall time.
pub fn summary_table(summary: &Value) -> String {
    let mut out = String::new();
    let name = summary
        .get("experiment")
        .and_then(Value::as_str)
        .unwrap_or("recording");
    out.push_str(&format!("== {name}\n"));
    if let Some(d) = summary.get("description").and_then(Value::as_str) {
        if !d.is_empty() {
            out.push_str(&format!("   {d}\n"));
        }
    }
    out.push_str(&format!(
        "   ticks {}  dropped frames {}  wall time {} s",
        fmt_opt(num(summary, "ticks"), 1.0, 0),
        fmt_opt(num(summary, "dropped_frames"), 1.0, 0),
        fmt_opt(num(summary, "wall_time_s"), 1.0, 2)
    ));
    if let Some(r) = num(summary, "realtime_factor") {
        out.push_str(&format!(" ({r:.1} x real time)"));
    }
    out.push('\n');
    if let Some(a) = summary
        .get("anomalies")
        .and_then(|a| serde_json::from_value::<selfsense_record::Anomalies>(a.clone()).ok())
    {
        if a.total() > 0 {
            out.push_str(&format!("   ANOMALIES: {}\n", a.describe()));
        }
    }
    if let Some(g) = summary.get("grasp").and_then(|g| {
        serde_json::from_value::<Vec<selfsense_analysis::grasp::FingerGrasp>>(g.clone()).ok()
    }) {
        let diff = num(summary, "grasp_force_difference_pct");
        out.push_str(&selfsense_analysis::grasp_text(&g, diff));
    }
    let channels = list(summary, "channels");
    for ch in &channels {
        out.push_str(&format!(
            "-- channel {}: peak |U| {} V\n",
            fmt_opt(num(ch, "channel"), 1.0, 0),
            fmt_opt(num(ch, "peak_abs_u_v"), 1.0, 1)
        ));
        let steps = list(ch, "steps");
        if !steps.is_empty() {
            out.push_str(&format!(
                "   {:<22} {:>10} {:>12} {:>14} {:>9}\n",
                "step (um)", "overshoot", "settling 2%", "static error", "signal"
            ));
            for s in &steps {
                let st = s.get("step").cloned().unwrap_or(Value::Null);
                let label = format!(
                    "{} -> {} at {} s",
                    fmt_opt(num(&st, "from_m"), 1e6, 1),
                    fmt_opt(num(&st, "to_m"), 1e6, 1),
                    fmt_opt(num(&st, "t_start_s"), 1.0, 2)
                );
                out.push_str(&format!(
                    "   {:<22} {:>9}% {:>10} ms {:>11} nm {:>9}\n",
                    label,
                    fmt_opt(num(s, "overshoot_pct"), 1.0, 2),
                    fmt_opt(num(s, "settling_time_s"), 1e3, 1),
                    fmt_opt(num(s, "steady_state_error_m"), 1e9, 2),
                    s.get("signal")
                        .and_then(Value::as_str)
                        .unwrap_or("-")
                        .trim_end_matches("_m")
                ));
            }
        }
        let windows = list(ch, "error_windows");
        if !windows.is_empty() {
            out.push_str(&format!(
                "   {:<26} {:>20} {:>22}\n",
                "window", "y_hat - y (nm)", "F_hat - F (uN)"
            ));
            out.push_str(&format!(
                "   {:<26} {:>6} {:>6} {:>6}  {:>6} {:>6} {:>6}\n",
                "", "max", "rms", "mean", "max", "rms", "mean"
            ));
            for w in &windows {
                let wname = w
                    .get("window")
                    .and_then(|x| x.get("name"))
                    .and_then(Value::as_str)
                    .unwrap_or("?");
                let y = w.get("y_error_m").cloned().unwrap_or(Value::Null);
                let f = w.get("f_error_n").cloned().unwrap_or(Value::Null);
                out.push_str(&format!(
                    "   {:<26} {:>6} {:>6} {:>6}  {:>6} {:>6} {:>6}\n",
                    wname,
                    fmt_opt(num(&y, "max_abs"), 1e9, 0),
                    fmt_opt(num(&y, "rms"), 1e9, 0),
                    fmt_opt(num(&y, "mean"), 1e9, 0),
                    fmt_opt(num(&f, "max_abs"), 1e6, 0),
                    fmt_opt(num(&f, "rms"), 1e6, 0),
                    fmt_opt(num(&f, "mean"), 1e6, 0)
                ));
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_shows_steps_and_windows_in_engineering_units() {
        let s: Value = serde_json::json!({
            "experiment": "x", "ticks": 10, "dropped_frames": 0, "wall_time_s": 0.5,
            "channels": [{
                "channel": 0, "peak_abs_u_v": 12.34,
                "steps": [{"step": {"from_m": 0.0, "to_m": 5e-6, "t_start_s": 0.1},
                           "overshoot_pct": 0.5, "settling_time_s": 0.0257,
                           "steady_state_error_m": 2.8e-10, "signal": "y_true_m"}],
                "error_windows": [{"window": {"name": "w"},
                                   "y_error_m": {"max_abs": 4.4e-8, "rms": 7.4e-9, "mean": 0.0},
                                   "f_error_n": {"max_abs": 1.27e-3, "rms": 6e-4, "mean": 3.8e-4}}]
            }]
        });
        let t = summary_table(&s);
        assert!(t.contains("0.0 -> 5.0 at 0.10"), "{t}");
        assert!(t.contains("25.7 ms"), "{t}");
        assert!(t.contains("0.28 nm"), "{t}");
        assert!(t.contains("1270"), "{t}");
        assert!(t.contains("12.3 V"), "{t}");
    }
}
