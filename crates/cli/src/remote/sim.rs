//! The simulated plant's scenario from the command line: `sim fault ...` as the fault table
//! of `[backend.sim.plant] faults`, and the debug switches' durations.

use std::path::Path;

use anyhow::{anyhow, bail, Context, Result};
use clap::Args;
use selfsense_proto::request::FaultOrigin;
use selfsense_proto::units::{parse_expect, Dimension};
use selfsense_proto::Command;
use serde_json::{json, Map, Value};

use super::conn::{channel_arg, Conn};

/// `sim fault KIND ...`.
#[derive(Debug, Clone, Args)]
pub struct FaultArgs {
    /// What to inject: adc-read-error, dac-write-error, uo-stuck, uo-at-rail, noise-burst;
    /// `table` (a whole fault table, TOML); `clear` (no fault).
    #[arg(value_parser = ["adc-read-error", "dac-write-error", "uo-stuck", "uo-at-rail",
        "noise-burst", "table", "clear"])]
    pub kind: String,
    /// With `table`: the table in the config's TOML form, e.g.
    /// 'adc_read_error = { start_tick = 0, ticks = 20 }', or a file holding it.
    pub table: Option<String>,
    /// First tick of the fault, counted from now (or from tick 0 with --from-start).
    #[arg(long, default_value_t = 0)]
    pub start: u64,
    /// Length in ticks (20 kHz: 20 ticks = 1 ms); absent: persistent.
    #[arg(long)]
    pub ticks: Option<u64>,
    /// Repeat every this many ticks (needs --ticks).
    #[arg(long, requires = "ticks")]
    pub every: Option<u64>,
    /// Count --start from tick 0 (the recording's tick column), not from now.
    #[arg(long)]
    pub from_start: bool,
    /// uo-at-rail: which rail.
    #[arg(long, value_parser = ["positive", "negative"])]
    pub rail: Option<String>,
    /// noise-burst: the added noise, rms, with its unit (50mV).
    #[arg(long)]
    pub rms: Option<String>,
    /// Channel (default: all).
    #[arg(long, allow_negative_numbers = true, value_parser = channel_arg())]
    pub channel: Option<u8>,
    #[command(flatten)]
    pub conn: Conn,
}

/// `sim contact --stiffness`: a number with a unit of N/m, N/mm, N/um, mN/um or mN/mm (a bare
/// number is N/m, as before units were taken), in N/m.
pub fn stiffness_n_per_m(text: &str) -> Result<f64> {
    let t = text.trim();
    let split = t
        .find(|c: char| !(c.is_ascii_digit() || matches!(c, '.' | '-' | '+' | 'e' | 'E')))
        .unwrap_or(t.len());
    let (num, unit) = t.split_at(split);
    let unit = unit.trim();
    let scale = match unit {
        "" | "N/m" => 1.0,
        "N/mm" | "mN/um" | "mN/µm" => 1e3,
        "N/um" | "N/µm" => 1e6,
        "mN/mm" => 1.0,
        "kN/m" => 1e3,
        _ => bail!(
            "--stiffness '{text}': unknown unit '{unit}': write e.g. 2000N/m (also N/mm, N/um, mN/um)"
        ),
    };
    let v: f64 = num
        .parse()
        .map_err(|_| anyhow!("--stiffness '{text}': not a number with a unit, e.g. 2000N/m"))?;
    let k = v * scale;
    if !(k.is_finite() && k > 0.0) {
        bail!("--stiffness '{text}': must be positive, e.g. 2000N/m");
    }
    Ok(k)
}

/// The `sim-fault` request of `sim fault ...`: the fault table in the config's form.
pub fn fault_command(a: &FaultArgs) -> Result<Command> {
    let kind = a.kind.as_str();
    let single = !matches!(kind, "table" | "clear");
    if !single && (a.start != 0 || a.ticks.is_some() || a.from_start) {
        bail!("sim fault {kind}: --start, --ticks, --every and --from-start apply to a single fault (adc-read-error, ...), not to {kind}");
    }
    if a.rail.is_some() && kind != "uo-at-rail" {
        bail!("sim fault {kind}: --rail applies to uo-at-rail only");
    }
    if a.rms.is_some() && kind != "noise-burst" {
        bail!("sim fault {kind}: --rms applies to noise-burst only");
    }
    if a.table.is_some() && kind != "table" {
        bail!(
            "sim fault {kind} takes no table: give the fault's window with --start/--ticks, or use `sim fault table '...'`"
        );
    }
    let mut window = Map::new();
    window.insert("start_tick".into(), json!(a.start));
    if let Some(n) = a.ticks {
        window.insert("ticks".into(), json!(n));
    }
    if let Some(n) = a.every {
        window.insert("repeat_every_ticks".into(), json!(n));
    }
    let window = Value::Object(window);
    let faults = match kind {
        "clear" => None,
        "table" => {
            let text = a.table.as_deref().ok_or_else(|| {
                anyhow!("sim fault table: give the table, e.g. 'adc_read_error = {{ start_tick = 0, ticks = 20 }}', or a file holding it")
            })?;
            let text = if Path::new(text).is_file() {
                std::fs::read_to_string(text).with_context(|| format!("reading {text}"))?
            } else {
                text.to_string()
            };
            let t: toml::Table = toml::from_str(&text)
                .map_err(|e| anyhow!("sim fault table: not a TOML table: {e}"))?;
            Some(serde_json::to_value(t)?)
        }
        "adc-read-error" => Some(json!({ "adc_read_error": window })),
        "dac-write-error" => Some(json!({ "dac_write_error": window })),
        "uo-stuck" => Some(json!({ "uo_stuck": window })),
        "uo-at-rail" => Some(json!({ "uo_at_rail": {
            "window": window,
            "rail": a.rail.as_deref().unwrap_or("positive"),
        }})),
        _ => {
            let rms = a
                .rms
                .as_deref()
                .ok_or_else(|| anyhow!("sim fault noise-burst needs --rms, e.g. --rms 50mV"))?;
            if rms.trim().parse::<f64>().is_ok() {
                bail!(
                    "--rms '{rms}' has no unit: write e.g. {}mV (the added noise, rms)",
                    rms.trim()
                );
            }
            let rms_v =
                parse_expect("--rms", rms, Dimension::Voltage).map_err(|e| anyhow!("{e}"))?;
            Some(json!({ "noise_burst": { "window": window, "rms_v": rms_v } }))
        }
    };
    let faults = match faults {
        Some(Value::Object(m)) => Some(m),
        Some(other) => bail!("sim fault: the table must be a table, got {other}"),
        None => None,
    };
    Ok(Command::SimFault {
        faults,
        origin: if a.from_start {
            FaultOrigin::Start
        } else {
            FaultOrigin::Now
        },
        channel: a.channel,
    })
}

/// `80us` -> 80 (us), bounded by `max` in `unit`s.
pub fn duration_in(text: &str, what: &str, unit_s: f64, unit: &str, max: u64) -> Result<u64> {
    let s = if text.trim() == "0" {
        0.0
    } else {
        parse_expect(what, text, Dimension::Time).map_err(|e| anyhow!("{e}"))?
    };
    let n = (s / unit_s).round();
    if !(n >= 0.0 && n <= max as f64) {
        bail!("{what} {text} is out of range: 0 to {max} {unit}");
    }
    Ok(n as u64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use selfsense_proto::Request;

    fn args(kind: &str) -> FaultArgs {
        FaultArgs {
            kind: kind.into(),
            table: None,
            start: 0,
            ticks: None,
            every: None,
            from_start: false,
            rail: None,
            rms: None,
            channel: None,
            conn: super::super::conn::Conn { socket: None },
        }
    }

    /// What the daemon decodes from the line the CLI sends.
    fn decoded(c: Command) -> Command {
        let line = Request::new(c.clone()).encode_line();
        let back = Request::decode(line.trim_end().as_bytes()).unwrap().command;
        assert_eq!(back, c, "{line}");
        back
    }

    fn table(c: Command) -> (Value, FaultOrigin, Option<u8>) {
        match c {
            Command::SimFault {
                faults,
                origin,
                channel,
            } => (faults.map_or(Value::Null, Value::Object), origin, channel),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn sim_fault_forms_send_the_config_table() {
        let a = FaultArgs {
            start: 100,
            ticks: Some(20),
            every: Some(1000),
            channel: Some(1),
            ..args("adc-read-error")
        };
        let (t, origin, channel) = table(decoded(fault_command(&a).unwrap()));
        assert_eq!(
            t,
            json!({"adc_read_error": {"start_tick": 100, "ticks": 20, "repeat_every_ticks": 1000}})
        );
        assert_eq!((origin, channel), (FaultOrigin::Now, Some(1)));
        let a = FaultArgs {
            from_start: true,
            ..args("uo-stuck")
        };
        let (t, origin, _) = table(decoded(fault_command(&a).unwrap()));
        assert_eq!(t, json!({"uo_stuck": {"start_tick": 0}}));
        assert_eq!(origin, FaultOrigin::Start);
        let a = FaultArgs {
            rail: Some("negative".into()),
            ticks: Some(20),
            ..args("uo-at-rail")
        };
        let (t, _, _) = table(decoded(fault_command(&a).unwrap()));
        assert_eq!(
            t,
            json!({"uo_at_rail": {"window": {"start_tick": 0, "ticks": 20}, "rail": "negative"}})
        );
        let a = FaultArgs {
            rms: Some("50mV".into()),
            ticks: Some(2000),
            ..args("noise-burst")
        };
        let (t, _, _) = table(decoded(fault_command(&a).unwrap()));
        let rms = t["noise_burst"]["rms_v"].as_f64().unwrap();
        assert!((rms - 0.05).abs() < 1e-15, "{t}");
        let (t, _, _) = table(decoded(fault_command(&args("dac-write-error")).unwrap()));
        assert_eq!(t, json!({"dac_write_error": {"start_tick": 0}}));
        let a = FaultArgs {
            table: Some(
                "adc_read_error = { start_tick = 5, ticks = 2 }\nnoise_burst = { window = { \
                 start_tick = 0 }, rms_v = 0.01 }"
                    .into(),
            ),
            ..args("table")
        };
        let (t, _, _) = table(decoded(fault_command(&a).unwrap()));
        assert_eq!(
            t,
            json!({"adc_read_error": {"start_tick": 5, "ticks": 2},
                   "noise_burst": {"window": {"start_tick": 0}, "rms_v": 0.01}})
        );
        let (t, _, _) = table(decoded(fault_command(&args("clear")).unwrap()));
        assert_eq!(t, Value::Null);
    }

    #[test]
    fn sim_fault_bad_arguments_say_what_is_wrong() {
        let e = |a: FaultArgs| fault_command(&a).unwrap_err().to_string();
        assert!(e(args("noise-burst")).contains("needs --rms"));
        assert!(e(FaultArgs {
            rms: Some("50".into()),
            ..args("noise-burst")
        })
        .contains("no unit"));
        assert!(e(FaultArgs {
            rms: Some("5um".into()),
            ..args("noise-burst")
        })
        .contains("voltage"));
        assert!(e(FaultArgs {
            rail: Some("negative".into()),
            ..args("uo-stuck")
        })
        .contains("--rail applies to uo-at-rail only"));
        assert!(e(FaultArgs {
            ticks: Some(3),
            ..args("clear")
        })
        .contains("not to clear"));
        assert!(e(args("table")).contains("give the table"));
        assert!(e(FaultArgs {
            table: Some("x = ".into()),
            ..args("table")
        })
        .contains("not a TOML table"));
        assert!(e(FaultArgs {
            table: Some("a = 1".into()),
            ..args("uo-stuck")
        })
        .contains("takes no table"));
    }

    #[test]
    fn debug_durations_take_units_and_bounds() {
        assert_eq!(
            duration_in("80us", "delay", 1e-6, "us", 10_000).unwrap(),
            80
        );
        assert_eq!(duration_in("0", "delay", 1e-6, "us", 10_000).unwrap(), 0);
        assert_eq!(
            duration_in("0.2 s", "stall", 1e-3, "ms", 10_000).unwrap(),
            200
        );
        let e = duration_in("20ms", "delay", 1e-6, "us", 10_000).unwrap_err();
        assert!(e.to_string().contains("0 to 10000 us"), "{e}");
        let e = duration_in("80", "delay", 1e-6, "us", 10_000).unwrap_err();
        assert!(e.to_string().contains("no unit"), "{e}");
    }
}
