//! Measure this machine: run an empty 20 kHz loop on the real clock for a few seconds with
//! the default real-time setup (best effort), then print what was granted and the timing.
//!
//! `cargo run --release -p selfsense-rt --example latency -- [seconds] [priority]`

use std::time::Duration;

use selfsense_rt::runner::{spawn_loop, FnTask, LoopConfig, RtPolicy, TickControl};
use selfsense_rt::setup::RtConfig;
use selfsense_rt::{MonotonicClock, TickInfo};

fn main() {
    let mut args = std::env::args().skip(1);
    let seconds: f64 = args.next().and_then(|s| s.parse().ok()).unwrap_or(5.0);
    let priority: u8 = args.next().and_then(|s| s.parse().ok()).unwrap_or(80);
    let config = LoopConfig {
        rt: RtConfig {
            fifo_priority: Some(priority),
            // Locking all memory of a short example is harmless; the daemon does the same.
            ..RtConfig::default()
        },
        policy: RtPolicy::BestEffort,
        ..LoopConfig::default()
    };
    let task = FnTask::new(
        0u64,
        |n: &mut u64, _info: &TickInfo| {
            *n += 1;
            TickControl::Continue
        },
        |_| {},
    );
    let handle = match spawn_loop(config, MonotonicClock::new(), task) {
        Ok(h) => h,
        Err(e) => {
            eprintln!("cannot start: {e}");
            std::process::exit(1);
        }
    };
    let report = handle.setup_report().clone();
    println!("kernel: {}", report.kernel.describe());
    for reason in report.non_rt_reasons() {
        println!("not real-time: {reason}");
    }
    std::thread::sleep(Duration::from_secs_f64(seconds));
    let timing = handle.timing();
    let _ = handle.stop();
    println!("{timing}");
}
