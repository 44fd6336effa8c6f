//! The signals an identification reads: from a selfsense recording, any CSV with named
//! columns, or frames in memory.

use std::path::Path;

use selfsense_record::{ColumnReader, ColumnSpec};
use selfsense_telemetry::{events, Frame};

use crate::IdentifyError;

/// Event bits that make a row's `U_o` meaningless for identification (charge-amplifier
/// reset or its settling, rail, I/O error).
pub const INVALID_EVENTS: u32 = events::RESET_RELAY
    | events::BRIDGING
    | events::UO_AT_RAIL
    | events::IO_READ_ERROR
    | events::IO_WRITE_ERROR;

/// One recording, in SI, one row per tick.
#[derive(Debug, Clone, Default)]
pub struct Signals {
    /// Where it came from (for messages).
    pub source: String,
    /// Sample period, s (from the time column).
    pub ts_s: f64,
    /// Voltage held on the piezo over the interval that ended at each sample, V.
    pub u_v: Vec<f64>,
    /// Charge-amplifier output, V.
    pub uo_v: Vec<f64>,
    /// External displacement sensor, m (NaN where absent).
    pub y_m: Vec<f64>,
    /// External force sensor, N (NaN where absent).
    pub f_n: Vec<f64>,
    /// Rows whose `U_o` carries no information (reset, settling, rail, I/O error).
    pub invalid: Vec<bool>,
}

/// Accepted names of the displacement column and their factor to metres.
const Y_NAMES: [(&str, f64); 5] = [
    ("y_true_m", 1.0),
    ("y_ext_m", 1.0),
    ("y_m", 1.0),
    ("y_um", 1e-6),
    ("y_nm", 1e-9),
];
/// Accepted names of the force column and their factor to newtons.
const F_NAMES: [(&str, f64); 5] = [
    ("f_true_n", 1.0),
    ("f_ext_n", 1.0),
    ("f_n", 1.0),
    ("f_mn", 1e-3),
    ("f_un", 1e-6),
];

impl Signals {
    /// Whether the recording has a displacement column with finite values.
    pub fn has_displacement(&self) -> bool {
        self.y_m.iter().any(|v| v.is_finite())
    }

    /// Whether the recording has a force column with finite values.
    pub fn has_force(&self) -> bool {
        self.f_n.iter().any(|v| v.is_finite())
    }

    /// Number of rows.
    pub fn len(&self) -> usize {
        self.u_v.len()
    }

    /// True when there are no rows.
    pub fn is_empty(&self) -> bool {
        self.u_v.is_empty()
    }

    /// From frames of one channel (e.g. an experiment run in memory).
    pub fn from_frames(source: &str, frames: &[Frame]) -> Result<Self, IdentifyError> {
        let mut s = Signals {
            source: source.to_owned(),
            ..Default::default()
        };
        for f in frames {
            s.u_v.push(f.u_v);
            s.uo_v.push(f.uo_v);
            s.y_m.push(f.y_true_m);
            s.f_n.push(f.f_true_n);
            s.invalid.push(f.events & INVALID_EVENTS != 0);
        }
        let t: Vec<f64> = frames.iter().map(|f| f.t_s).collect();
        s.ts_s = sample_period(source, &t)?;
        Ok(s)
    }

    /// Reads a CSV: a selfsense recording (`t_s`, `u_v`, `uo_v`, `y_true_m`, `f_true_n`,
    /// `events`, `channel`) or any CSV with a header naming `t_s`, `u_v`, `uo_v` and
    /// optionally a displacement (`y_ext_m`, `y_m`, `y_um`, `y_nm`), a force (`f_ext_n`,
    /// `f_n`, `f_mn`, `f_un`) and `events` (the recording's bit set; a row with a reset,
    /// bridging, rail or I/O event is not used). Recordings with several channels: only
    /// `channel` 0 is read. Errors name the file, the line and the column.
    pub fn read_csv(path: &Path) -> Result<Self, IdentifyError> {
        let mut specs = vec![
            ColumnSpec::required("t_s"),
            ColumnSpec::required("u_v"),
            ColumnSpec::required("uo_v"),
            ColumnSpec::optional("events"),
            ColumnSpec::optional("channel"),
        ];
        for (n, _) in Y_NAMES.iter().chain(&F_NAMES) {
            specs.push(ColumnSpec::optional(n).allow_non_finite());
        }
        let mut r = ColumnReader::open(path, specs)?;
        let pick = |r: &ColumnReader<_>, base: usize, names: &[(&str, f64)]| {
            (0..names.len()).find(|k| r.has(base + k))
        };
        let yi = pick(&r, 5, &Y_NAMES);
        let fi = pick(&r, 5 + Y_NAMES.len(), &F_NAMES);
        let mut row = vec![0.0; 5 + Y_NAMES.len() + F_NAMES.len()];
        let mut s = Signals {
            source: path.display().to_string(),
            ..Default::default()
        };
        let mut t = Vec::new();
        while r.read_row(&mut row)? {
            if row[4].is_finite() && row[4] != 0.0 {
                continue;
            }
            if let Some(prev) = t.last() {
                if row[0] <= *prev {
                    return Err(r.non_monotonic(0, *prev, row[0], "").into());
                }
            }
            t.push(row[0]);
            s.u_v.push(row[1]);
            s.uo_v.push(row[2]);
            let ev = if row[3].is_finite() { row[3] as u32 } else { 0 };
            s.invalid.push(ev & INVALID_EVENTS != 0);
            s.y_m.push(match yi {
                Some(k) => row[5 + k] * Y_NAMES[k].1,
                None => f64::NAN,
            });
            s.f_n.push(match fi {
                Some(k) => row[5 + Y_NAMES.len() + k] * F_NAMES[k].1,
                None => f64::NAN,
            });
        }
        s.ts_s = sample_period(&s.source, &t)?;
        Ok(s)
    }
}

/// The sample period from the time column: the median step, which every step must match to
/// 1 % (a uniformly sampled record).
fn sample_period(source: &str, t: &[f64]) -> Result<f64, IdentifyError> {
    if t.len() < 10 {
        return Err(IdentifyError::Data {
            file: source.to_owned(),
            message: format!("{} rows: too short to identify anything", t.len()),
        });
    }
    let mut steps: Vec<f64> = t.windows(2).map(|w| w[1] - w[0]).collect();
    steps.sort_by(f64::total_cmp);
    let ts = steps[steps.len() / 2];
    for k in 1..t.len() {
        let d = t[k] - t[k - 1];
        if (d - ts).abs() > 0.01 * ts {
            return Err(IdentifyError::Data {
                file: source.to_owned(),
                message: format!(
                    "row {} (line {}), column t_s: step {d:e} s, but the record's median step is {ts:e} s: identification needs uniform sampling without gaps",
                    k + 1,
                    k + 2
                ),
            });
        }
    }
    Ok(ts)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn csv(name: &str, text: &str) -> std::path::PathBuf {
        let p = std::env::temp_dir().join(format!(
            "selfsense-identify-{}-{name}.csv",
            std::process::id()
        ));
        std::fs::write(&p, text).unwrap();
        p
    }

    #[test]
    fn errors_name_the_file_the_line_and_the_column() {
        let p = csv("bad-cell", "t_s,u_v,uo_v,y_um\n0.0,0,0,0\n0.001,1,x,0\n");
        let e = Signals::read_csv(&p).unwrap_err().to_string();
        assert!(
            e.contains("bad-cell") && e.contains("line 3") && e.contains("uo_v"),
            "{e}"
        );
        let p = csv("no-uo", "t_s,u_v,y_um\n0.0,0,0\n");
        let e = Signals::read_csv(&p).unwrap_err().to_string();
        assert!(e.contains("no-uo") && e.contains("uo_v"), "{e}");
        let mut text = String::from("t_s,u_v,uo_v\n");
        for k in 0..20 {
            let t = if k < 12 {
                k as f64 * 1e-3
            } else {
                (k + 1) as f64 * 1e-3
            };
            text.push_str(&format!("{t},0,0\n"));
        }
        let p = csv("gap", &text);
        let e = Signals::read_csv(&p).unwrap_err().to_string();
        assert!(
            e.contains("gap") && e.contains("line 14") && e.contains("t_s"),
            "{e}"
        );
    }

    #[test]
    fn units_in_the_header_are_converted() {
        let mut text = String::from("t_s,u_v,uo_v,y_um,f_mn,events\n");
        for k in 0..20 {
            let ev = if k == 5 { INVALID_EVENTS & 64 } else { 0 };
            text.push_str(&format!(
                "{},{k},0.5,{},{},{ev}\n",
                k as f64 * 1e-3,
                2.0 * k as f64,
                0.5
            ));
        }
        let p = csv("units", &text);
        let s = Signals::read_csv(&p).unwrap();
        assert!((s.ts_s - 1e-3).abs() < 1e-15);
        assert!((s.y_m[3] - 6e-6).abs() < 1e-18 && (s.f_n[3] - 0.5e-3).abs() < 1e-18);
        assert!(s.invalid[5] && !s.invalid[4]);
    }
}
