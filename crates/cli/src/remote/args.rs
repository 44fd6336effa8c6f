//! The arguments of the subcommands that talk to `selfsensed` (clap derive).

use std::path::PathBuf;

use clap::{Args, Subcommand};

use super::conn::Conn;

/// Options shared by the `ref` forms.
#[derive(Debug, Clone, Args)]
pub struct RefCommon {
    /// Channel (default: all).
    #[arg(long)]
    pub channel: Option<u8>,
    #[command(flatten)]
    pub conn: Conn,
}

/// `ref` waveforms.
#[derive(Debug, Clone, Subcommand)]
pub enum RefWave {
    /// Step to TO after --at (default now).
    Step {
        /// The level after the step, with its unit (10um, 20V).
        to: String,
        /// Delay before the step (100ms).
        #[arg(long)]
        at: Option<String>,
        #[command(flatten)]
        common: RefCommon,
    },
    /// Ramp from the present value to TO, at --rate or over --duration.
    Ramp {
        /// The final level (10um, 50V).
        to: String,
        /// Rate (5um/s, 100V/s).
        #[arg(long, conflicts_with = "duration")]
        rate: Option<String>,
        /// Duration (2s).
        #[arg(long)]
        duration: Option<String>,
        #[command(flatten)]
        common: RefCommon,
    },
    /// offset + amplitude sin(2 pi f t), for --cycles periods (default forever).
    Sine {
        /// Amplitude (2um, 10V).
        #[arg(long)]
        amplitude: String,
        /// Frequency (5Hz).
        #[arg(long)]
        frequency: String,
        /// Offset (5um).
        #[arg(long)]
        offset: Option<String>,
        /// Number of periods.
        #[arg(long)]
        cycles: Option<f64>,
        #[command(flatten)]
        common: RefCommon,
    },
    /// A table file: header `t [s], y [um]` (or `U [V]`), then `time, value` lines.
    File {
        /// The file, read here with your permissions (a regular file of at most 4 MiB and
        /// 20 000 points); its points are sent to the daemon, which opens no file.
        path: PathBuf,
        #[command(flatten)]
        common: RefCommon,
    },
}

/// `ref VALUE` or `ref step|ramp|sine|file ...`.
#[derive(Debug, Clone, Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct RefArgs {
    /// Hold this value from now on: a displacement for control (5um) or a voltage for
    /// observe mode (20V).
    #[arg(required = true)]
    pub value: Option<String>,
    #[command(flatten)]
    pub common: RefCommon,
    #[command(subcommand)]
    pub wave: Option<RefWave>,
}

/// `record start|stop`.
#[derive(Debug, Clone, Subcommand)]
pub enum RecordCmd {
    /// Start recording under the daemon's recording directory (daemon.recording_dir):
    /// NAME.csv, a time-stamped file in its subdirectory NAME, or a time-stamped file there.
    Start {
        /// The recording's name, relative to the daemon's recording directory (`x` and
        /// `x.csv` both write x.csv and x.meta.json; no `..`, no absolute path). An existing
        /// file of the set (.csv, .meta.json, .timing.json, .h5) is never overwritten.
        path: Option<PathBuf>,
        /// `csv`: the CSV and its sidecar. `hdf5`: the CSV as always plus x.h5 next to it
        /// (chunked datasets, the config and versions as attributes); needs a daemon built
        /// with `--features hdf5` (Debian libhdf5-dev).
        #[arg(long, default_value = "csv", value_parser = ["csv", "hdf5"])]
        format: String,
        #[command(flatten)]
        conn: Conn,
    },
    /// Stop recording (the file is flushed, fsynced and its sidecar completed).
    Stop {
        #[command(flatten)]
        conn: Conn,
    },
}

/// `sim ...`: the simulated plant's scenario (backend sim only).
#[derive(Debug, Clone, Subcommand)]
pub enum SimCmd {
    /// Put an object at the tip at POSITION (8um), or remove it (`off`).
    Contact {
        /// The surface position with its unit, or `off`.
        position: String,
        /// The object's stiffness, N/m.
        #[arg(long, default_value_t = 2000.0)]
        stiffness: f64,
        /// Channel (default: all).
        #[arg(long)]
        channel: Option<u8>,
        #[command(flatten)]
        conn: Conn,
    },
    /// Inject the simulated plant's faults into the running loop (the table of
    /// `[backend.sim.plant] faults`): `sim fault adc-read-error --ticks 20`,
    /// `sim fault uo-at-rail --rail negative --ticks 20`, `sim fault noise-burst --rms 50mV
    /// --ticks 2000`, `sim fault table 'uo_stuck = { start_tick = 0 }'`, `sim fault clear`.
    /// Each call replaces the channel's whole fault table. Windows count from the tick that
    /// applies the command (`--from-start`: from tick 0, the recording's tick column).
    Fault(FaultArgs),
}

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
    #[arg(long)]
    pub channel: Option<u8>,
    #[command(flatten)]
    pub conn: Conn,
}

/// `debug ...`: the daemon's test switches (need `daemon.debug_commands = true`).
#[derive(Debug, Clone, Subcommand)]
pub enum DebugCmd {
    /// Spin this long inside every tick (80us; 0 ends it): a delay beyond the period
    /// (50 us at 20 kHz) overruns every tick, and after daemon.overrun_limit overruns in a row
    /// the outputs ramp to 0 V (fault).
    Delay {
        /// The delay per tick with its unit, at most 10ms.
        delay: String,
        #[command(flatten)]
        conn: Conn,
    },
    /// Make the logger thread sleep this long after every batch it writes (200ms; 0 ends
    /// it): the telemetry ring fills and the loop counts the frames it drops.
    LoggerStall {
        /// The sleep per batch with its unit, at most 10s.
        stall: String,
        #[command(flatten)]
        conn: Conn,
    },
}

/// The subcommands that talk to `selfsensed`.
#[derive(Debug, Clone, Subcommand)]
pub enum DaemonCmd {
    /// The daemon's state: lifecycle, channels, real-time grants, loop latency, recording.
    Status {
        /// Print the raw JSON answer.
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        conn: Conn,
    },
    /// The loop's latency statistics (wake-up lateness, compute time, overruns).
    Stats {
        /// Print the raw histograms instead (JSON: every non-empty bucket as [lowest ns,
        /// highest ns, count]; two answers taken apart difference to the ticks between them).
        #[arg(long)]
        histograms: bool,
        #[command(flatten)]
        conn: Conn,
    },
    /// Switch mode (bumpless): observe, control or off.
    Mode {
        /// observe | control | off
        #[arg(value_parser = ["observe", "control", "off"])]
        mode: String,
        /// Channel (default: all).
        #[arg(long)]
        channel: Option<u8>,
        #[command(flatten)]
        conn: Conn,
    },
    /// Set the reference: `ref 5um`, `ref 20V`, `ref step 10um --at 100ms`,
    /// `ref ramp 10um --rate 5um/s`, `ref sine --amplitude 2um --frequency 5Hz`,
    /// `ref file traj.csv`.
    Ref(RefArgs),
    /// Record to CSV (plus HDF5 with `--format hdf5`): `record start [PATH]`, `record stop`.
    #[command(subcommand)]
    Record(RecordCmd),
    /// Discharge the charge amplifier's feedback capacitor.
    ResetChargeAmp {
        /// Channel (default: all).
        #[arg(long)]
        channel: Option<u8>,
        #[command(flatten)]
        conn: Conn,
    },
    /// The configured limits of a channel (read only; they come from its model file).
    Limits {
        /// The channel (default 0).
        #[arg(long)]
        channel: Option<u8>,
        #[command(flatten)]
        conn: Conn,
    },
    /// A live view of y_hat, F_hat and U.
    Watch {
        /// Frames per second, 1 to 50.
        #[arg(long, default_value_t = 20.0)]
        rate: f64,
        /// Stop after this many frames.
        #[arg(long)]
        count: Option<u64>,
        /// One line per frame instead of the terminal view.
        #[arg(long)]
        plain: bool,
        #[command(flatten)]
        conn: Conn,
    },
    /// Declare the contact state of the observer: auto (detect), free or contact.
    ContactMode {
        /// auto | free | contact
        #[arg(value_parser = ["auto", "free", "contact"])]
        mode: String,
        /// Channel (default: all).
        #[arg(long)]
        channel: Option<u8>,
        #[command(flatten)]
        conn: Conn,
    },
    /// Leave the fault state (channels go to off).
    ClearFault {
        #[command(flatten)]
        conn: Conn,
    },
    /// The free-motion self-calibration: show its parameters and their confidence, enable
    /// or disable learning, reset it, or save it as a model-file fragment.
    Calibration(crate::calibration::CalibrationArgs),
    /// The simulated plant's scenario.
    #[command(subcommand)]
    Sim(SimCmd),
    /// Test switches of the daemon (compute delay, logger stall); they need
    /// daemon.debug_commands = true.
    #[command(subcommand)]
    Debug(DebugCmd),
    /// Ramp the outputs to 0 V and stop the daemon.
    Shutdown {
        #[command(flatten)]
        conn: Conn,
    },
}
