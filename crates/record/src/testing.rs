//! Fixtures for the tests of the crates that read recordings (feature `test-support`, turned
//! on by their `[dev-dependencies]` only: nothing here is in a shipped binary).

use selfsense_telemetry::COLUMNS;

/// The text of a recording in the project's format (the header is [`COLUMNS`]), 200 rows of
/// channel 0 at 20 kHz in `observe`: U ramps from 0 to 19.9 V, U_o follows at -0.04 times U,
/// the estimates are 0 and every other value is `nan`. `bad` = `(tick, column, text)`
/// replaces one cell, to make a damaged row.
///
/// # Panics
/// If `bad` names a column that is not in [`COLUMNS`].
pub fn ramp_recording(bad: Option<(u64, &str, &str)>) -> String {
    let mut text = COLUMNS.join(",") + "\n";
    for t in 0..200u64 {
        let mut row: Vec<String> = COLUMNS
            .iter()
            .map(|c| match *c {
                "tick" => t.to_string(),
                "t_s" => format!("{}", t as f64 * 5e-5),
                "channel" | "dropped" | "events" => "0".into(),
                "mode" => "observe".into(),
                "u_v" => format!("{}", 0.1 * t as f64),
                "uo_v" => format!("{}", -0.004 * t as f64),
                "y_hat_m" | "f_hat_n" | "y_hat_qs_m" => "0".into(),
                _ => "nan".into(),
            })
            .collect();
        if let Some((tick, col, cell)) = bad {
            if tick == t {
                let i = COLUMNS
                    .iter()
                    .position(|c| *c == col)
                    .expect("a column of the recording format");
                row[i] = cell.into();
            }
        }
        text.push_str(&(row.join(",") + "\n"));
    }
    text
}
