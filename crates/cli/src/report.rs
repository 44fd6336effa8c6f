//! Human-readable tables of a summary.json.

use serde_json::Value;

fn num(v: &Value, key: &str) -> Option<f64> {
    v.get(key).and_then(Value::as_f64)
}

/// A plain-text table of the headline numbers of a summary (as written by `simulate`).
pub fn summary_table(summary: &Value) -> String {
    let mut out = String::new();
    let name = summary
        .get("experiment")
        .and_then(Value::as_str)
        .unwrap_or("?");
    out.push_str(&format!("== {name}\n"));
    if let (Some(t), Some(w)) = (num(summary, "ticks"), num(summary, "wall_time_s")) {
        out.push_str(&format!("ticks {t:.0}, wall time {w:.2} s"));
        if let Some(r) = num(summary, "realtime_factor") {
            out.push_str(&format!(" ({r:.1} x real time)"));
        }
        out.push('\n');
    }
    let pretty = serde_json::to_string_pretty(summary).unwrap_or_default();
    out.push_str(&pretty);
    out
}
