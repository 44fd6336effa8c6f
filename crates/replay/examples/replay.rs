//! A minimal driver of the library (the benchmark runs it; the `selfsense replay` CLI is the
//! user's tool): `replay INPUT CONFIG OUT [key=value ...]`.

use std::path::Path;
use std::time::Instant;

use selfsense_replay::{replay_to_dir, ReplayOptions};

fn main() {
    let a: Vec<String> = std::env::args().skip(1).collect();
    if a.len() < 3 {
        eprintln!("usage: replay INPUT CONFIG OUT [key=value ...]");
        std::process::exit(2);
    }
    let opts = ReplayOptions {
        overrides: a[3..].to_vec(),
        ..ReplayOptions::default()
    };
    let t = Instant::now();
    match replay_to_dir(
        Path::new(&a[0]),
        Path::new(&a[1]),
        Path::new(&a[2]),
        &opts,
        &mut |_, _| {},
    ) {
        Ok(o) => {
            let r = &o.summary.replay;
            println!(
                "{} ticks in {:.2} s: {:.3e} samples/s",
                r.ticks_stepped,
                t.elapsed().as_secs_f64(),
                r.samples_per_s
            );
        }
        Err(e) => {
            eprintln!("error: {e}");
            std::process::exit(1);
        }
    }
}
