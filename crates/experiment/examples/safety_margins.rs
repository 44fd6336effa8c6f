//! The margins of the engine's stuck-U_o check and bridging limit (`docs/safety.md`, rows
//! R7 and R9) on the normal simulated plant: runs every experiment of `experiments/` (or
//! those given) in full, on the default truth (1 mV ADC noise) and again without ADC noise
//! (U_o then moves only by whole 16-bit codes: the harder case for the stuck check), and
//! prints per run
//!
//! - the largest range of U over a stretch of trusted samples in which U_o stayed within
//!   `uo_stuck_tolerance_mv` of where it started and which lasted at most one window (the
//!   quantity the check compares with its threshold `10 tol / g`; the check trips only
//!   above it), and the threshold;
//! - the longest run of bridged ticks, against `max_bridging_ms`;
//! - the ticks flagged `UO_STUCK` or `BRIDGING_TIMEOUT` (must be 0).
//!
//!     cargo run --release -p selfsense-experiment --example safety_margins [-- FILE...]

use std::path::{Path, PathBuf};

use selfsense_experiment::Experiment;
use selfsense_telemetry::{events, Frame};

/// The check's anchor logic (crates/engine StuckCheck) without the trip: how far U moved
/// while U_o stood still.
struct Excursion {
    tol_v: f64,
    window: u32,
    anchored: bool,
    uo_a: f64,
    lo: f64,
    hi: f64,
    age: u32,
    io_before: bool,
    worst_v: f64,
    worst_tick: u64,
}

impl Excursion {
    fn step(&mut self, f: &Frame) {
        let io = f.events & (events::IO_READ_ERROR | events::IO_WRITE_ERROR) != 0;
        let trusted = f.events & events::BRIDGING == 0 && !io && !self.io_before;
        self.io_before = io;
        if !trusted {
            self.anchored = false;
            return;
        }
        if !self.anchored || (f.uo_v - self.uo_a).abs() > self.tol_v || self.age >= self.window {
            self.anchored = true;
            self.uo_a = f.uo_v;
            self.lo = f.u_v;
            self.hi = f.u_v;
            self.age = 0;
            return;
        }
        self.lo = self.lo.min(f.u_v);
        self.hi = self.hi.max(f.u_v);
        self.age += 1;
        if self.hi - self.lo > self.worst_v {
            self.worst_v = self.hi - self.lo;
            self.worst_tick = f.tick;
        }
    }
}

fn run(path: &Path, noiseless: bool) -> Result<(), String> {
    let mut exp = Experiment::load(path).map_err(|e| e.to_string())?;
    if noiseless {
        exp.plant.daq.adc_noise_v_rms = 0.0;
    }
    let stuck = exp
        .plan
        .uo_stuck
        .ok_or("the stuck check is off in this model")?;
    let ts = exp.plan.ts_s;
    let gain = exp.plan.observer.min_uo_gain();
    let threshold_v = 10.0 * stuck.tolerance_v / gain;
    let mut x = Excursion {
        tol_v: stuck.tolerance_v,
        window: (stuck.window_s / ts).round() as u32,
        anchored: false,
        uo_a: 0.0,
        lo: 0.0,
        hi: 0.0,
        age: 0,
        io_before: false,
        worst_v: 0.0,
        worst_tick: 0,
    };
    let (mut run_len, mut longest, mut flagged) = (0u64, 0u64, 0u64);
    exp.run(&mut |f| {
        x.step(f);
        if f.events & events::BRIDGING != 0 {
            run_len += 1;
            longest = longest.max(run_len);
        } else {
            run_len = 0;
        }
        if f.events & (events::UO_STUCK | events::BRIDGING_TIMEOUT) != 0 {
            flagged += 1;
        }
        Ok(())
    })
    .map_err(|e| e.to_string())?;
    let max_bridging = exp.plan.max_bridging_s.map_or(f64::NAN, |t| t * 1e3);
    println!(
        "{:<34} {:<9} U moved {:7.4} V (t = {:7.3} s) with U_o still; threshold {:.4} V \
         ({:5.1}x); longest bridging {:6.2} ms of {} ms; flagged {}",
        path.file_name().map_or("?".into(), |n| n.to_string_lossy()),
        if noiseless { "no noise" } else { "noise" },
        x.worst_v,
        x.worst_tick as f64 * ts,
        threshold_v,
        threshold_v / x.worst_v.max(1e-12),
        longest as f64 * ts * 1e3,
        max_bridging,
        flagged
    );
    Ok(())
}

fn main() {
    let mut files: Vec<PathBuf> = std::env::args().skip(1).map(PathBuf::from).collect();
    if files.is_empty() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../experiments");
        let mut all: Vec<PathBuf> = std::fs::read_dir(&dir)
            .map(|d| d.filter_map(|e| e.ok().map(|e| e.path())).collect())
            .unwrap_or_default();
        all.retain(|p| p.extension().is_some_and(|e| e == "toml"));
        all.sort();
        files = all;
    }
    let mut failed = false;
    for f in &files {
        for noiseless in [false, true] {
            if let Err(e) = run(f, noiseless) {
                eprintln!("{}: {e}", f.display());
                failed = true;
            }
        }
    }
    if failed {
        std::process::exit(1);
    }
}
