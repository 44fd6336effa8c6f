//! Writes a synthetic replay input for the throughput benchmark (not committed: generate it
//! in /tmp): `make_bench_input OUT SECONDS [generic|recording]` at 20 kHz.
//!
//! generic: `t_s,u_v,uo_v,y_ext_m,f_ext_n`; recording: the telemetry columns. The signals are a
//! 1 Hz sine of 40 V around 50 V and U_o = H(0) U; their values do not matter for the speed.

use std::io::{BufWriter, Write};

fn main() -> std::io::Result<()> {
    let a: Vec<String> = std::env::args().skip(1).collect();
    if a.len() < 2 {
        eprintln!("usage: make_bench_input OUT SECONDS [generic|recording]");
        std::process::exit(2);
    }
    let secs: f64 = a[1].parse().unwrap_or(1.0);
    let recording = a.get(2).is_some_and(|k| k == "recording");
    let ts = 50e-6;
    let n = (secs / ts).round() as u64;
    let mut w = BufWriter::with_capacity(1 << 20, std::fs::File::create(&a[0])?);
    if recording {
        writeln!(w, "{}", selfsense_telemetry::COLUMNS.join(","))?;
    } else {
        writeln!(w, "t_s,u_v,uo_v,y_ext_m,f_ext_n")?;
    }
    for k in 0..n {
        let t = k as f64 * ts;
        let u = if k == 0 {
            0.0
        } else {
            50.0 + 40.0 * (std::f64::consts::TAU * t).sin()
        };
        let uo = -0.18965 * u;
        let y = 0.69e-6 * u;
        if recording {
            writeln!(w, "{k},{t},0,observe,nan,{u},{uo},{y},0.0,{y},{y},0.0,0,0")?;
        } else {
            writeln!(w, "{t},{u},{uo},{y},0.0")?;
        }
    }
    w.flush()
}
