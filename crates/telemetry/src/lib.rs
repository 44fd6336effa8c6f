//! The per-tick telemetry frame: one fixed-size `Copy` value per channel and tick, pushed by
//! the real-time loop into a wait-free ring and written by the recorder.
//! No workspace dependencies. Frames are filled on the RT thread (plain `Copy` data, no
//! allocation) and read off it by the logger and the tools.
//!
//! The recording columns (CSV, SI units, one row per tick and channel) are exactly
//! [`COLUMNS`]; [`Frame::NAN_TRUTH`] marks the truth columns of a bench run, which has no
//! simulated truth.
#![forbid(unsafe_code)]

use serde::{Deserialize, Serialize};

pub mod timing;

/// Serde helpers (`#[serde(with = "nan_as_null")]`): a float that may be NaN travels as JSON
/// `null` and is read back as NaN.
pub mod nan_as_null {
    use serde::{Deserialize, Deserializer, Serializer};

    /// Finite: the number; otherwise `null`.
    pub fn serialize<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
        if v.is_finite() {
            s.serialize_f64(*v)
        } else {
            s.serialize_none()
        }
    }

    /// A number, or NaN for `null`.
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
    }
}

/// What a channel is doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
#[repr(u8)]
pub enum Mode {
    /// Output held at 0 V (ramped there), observer running.
    #[default]
    Off = 0,
    /// Free observation: the voltage follows the open-loop command, the observer estimates.
    Observe = 1,
    /// Displacement control on y_hat.
    Control = 2,
    /// Fault: output ramped to 0 V and held until cleared.
    Fault = 3,
    /// Force control on F_hat (the reference in newtons, `f_ref_n`).
    Force = 4,
}

impl Mode {
    /// Every mode, by code (`Mode::ALL[m as usize] == m`).
    pub const ALL: [Mode; 5] = [
        Mode::Off,
        Mode::Observe,
        Mode::Control,
        Mode::Fault,
        Mode::Force,
    ];

    /// The name used in recordings and on the CLI.
    pub const fn as_str(self) -> &'static str {
        match self {
            Mode::Off => "off",
            Mode::Observe => "observe",
            Mode::Control => "control",
            Mode::Fault => "fault",
            Mode::Force => "force",
        }
    }

    /// Parses [`Mode::as_str`]'s names.
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "off" => Some(Mode::Off),
            "observe" => Some(Mode::Observe),
            "control" => Some(Mode::Control),
            "fault" => Some(Mode::Fault),
            "force" => Some(Mode::Force),
            _ => None,
        }
    }
}

/// The contact state declared to the observer: detect it, or declare free motion or
/// contact. The one type of the config (`[observer.contact] mode`), the protocol
/// (`contact-mode`), the experiment files and the observer.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ContactMode {
    /// Detect contact from the low-passed `|F_s|` (threshold with hysteresis, debounced).
    Auto,
    /// Declared free: `y_hat = Delta * y_s_free`.
    Free,
    /// Declared contact: the force terms enter `y_hat`.
    Contact,
}

impl ContactMode {
    /// The mode of name `s` (`auto`, `free`, `contact`).
    pub fn from_wire(s: &str) -> Option<ContactMode> {
        match s {
            "auto" => Some(ContactMode::Auto),
            "free" => Some(ContactMode::Free),
            "contact" => Some(ContactMode::Contact),
            _ => None,
        }
    }

    /// Its name.
    pub fn as_str(self) -> &'static str {
        match self {
            ContactMode::Auto => "auto",
            ContactMode::Free => "free",
            ContactMode::Contact => "contact",
        }
    }
}

/// Event bits carried in [`Frame::events`].
pub mod events {
    /// The output stage clamped the voltage to the hard limit.
    pub const CLAMPED: u32 = 1 << 0;
    /// The output stage limited the slew.
    pub const SLEW_LIMITED: u32 = 1 << 1;
    /// The controller or observer produced NaN or infinity; the output went to the safe state.
    pub const NON_FINITE: u32 = 1 << 2;
    /// The estimator is in contact (force terms in y_hat).
    pub const CONTACT: u32 = 1 << 3;
    /// The observer bridges over a charge-amplifier reset or a railed sample.
    pub const BRIDGING: u32 = 1 << 4;
    /// U_o was at the op-amp rail.
    pub const UO_AT_RAIL: u32 = 1 << 5;
    /// The charge-amplifier reset relay is closed.
    pub const RESET_RELAY: u32 = 1 << 6;
    /// The HAL read failed this tick (the previous input was reused).
    pub const IO_READ_ERROR: u32 = 1 << 7;
    /// The HAL write failed this tick.
    pub const IO_WRITE_ERROR: u32 = 1 << 8;
    /// This tick overran its period.
    pub const OVERRUN: u32 = 1 << 9;
    /// The mode changed at this tick.
    pub const MODE_CHANGE: u32 = 1 << 10;
    /// The force limit was exceeded.
    pub const FORCE_LIMIT: u32 = 1 << 11;
    /// The output is ramping to 0 V (stop or fault).
    pub const RAMPING_DOWN: u32 = 1 << 12;
    /// The automatic charge-amplifier reset triggered on this sample: the observer treated
    /// it as a reset sample (not trusted), and the relay closes from the next tick.
    pub const AUTO_RESET: u32 = 1 << 13;
    /// U_o did not follow U (the engine's stuck-U_o check, `[limits] uo_stuck_window_ms`):
    /// U moved by more than the model says U_o must show, while U_o stayed within
    /// `uo_stuck_tolerance_mv`, and U_o still had not moved one window later. Set on the
    /// tick the check trips: every channel faults (a stuck charge amplifier or ADC, or no
    /// voltage at the piezo).
    pub const UO_STUCK: u32 = 1 << 14;
    /// The observer bridged (ignored U_o) for longer than `[limits] max_bridging_ms` in a
    /// row: set on the tick the limit is passed; every channel faults.
    pub const BRIDGING_TIMEOUT: u32 = 1 << 15;
    /// The runaway guard acted: the estimate contradicts the voltage model (y_hat moving
    /// against U in contact, y_hat farther from the model's free displacement than the
    /// maximum force explains, or |F_hat| past a plausible force); the channel faults.
    pub const RUNAWAY_GUARD: u32 = 1 << 16;
    /// The loop stalled just before this tick: the gap since the previous tick's wake-up
    /// exceeded the daemon's `stall_event_ms` (the thread was stopped, SIGSTOP, or starved
    /// of CPU); the gap is in the loop's timing (`status`, the recording's `.timing.json`).
    pub const STALL: u32 = 1 << 17;
    /// Grasp: the finger closes in displacement control, looking for the touch.
    pub const GRASP_APPROACH: u32 = 1 << 18;
    /// Grasp: the finger touched; it holds the touch force until every finger has.
    pub const GRASP_TOUCHED: u32 = 1 << 19;
    /// Grasp: the force reference goes to the grasp force.
    pub const GRASP_SQUEEZE: u32 = 1 << 20;
    /// Grasp: the grasp force is held, steady.
    pub const GRASP_HELD: u32 = 1 << 21;
    /// Grasp: the force was lost while held (the object slipped or dropped) or the finger
    /// went past its travel; it holds its position.
    pub const GRASP_SLIPPED: u32 = 1 << 22;
    /// Grasp: the finger reached its maximum travel without a touch.
    pub const GRASP_NO_OBJECT: u32 = 1 << 23;
    /// Grasp: the finger opens back to where the grasp started.
    pub const GRASP_RELEASING: u32 = 1 << 24;

    /// Every bit with its name, as recordings' sidecars carry them (`events` of
    /// `.meta.json`) for readers in other languages: one table, here.
    pub const NAMES: &[(&str, u32)] = &[
        ("clamped", CLAMPED),
        ("slew_limited", SLEW_LIMITED),
        ("non_finite", NON_FINITE),
        ("contact", CONTACT),
        ("bridging", BRIDGING),
        ("uo_at_rail", UO_AT_RAIL),
        ("reset_relay", RESET_RELAY),
        ("io_read_error", IO_READ_ERROR),
        ("io_write_error", IO_WRITE_ERROR),
        ("overrun", OVERRUN),
        ("mode_change", MODE_CHANGE),
        ("force_limit", FORCE_LIMIT),
        ("ramping_down", RAMPING_DOWN),
        ("auto_reset", AUTO_RESET),
        ("uo_stuck", UO_STUCK),
        ("bridging_timeout", BRIDGING_TIMEOUT),
        ("runaway_guard", RUNAWAY_GUARD),
        ("stall", STALL),
        ("grasp_approach", GRASP_APPROACH),
        ("grasp_touched", GRASP_TOUCHED),
        ("grasp_squeeze", GRASP_SQUEEZE),
        ("grasp_held", GRASP_HELD),
        ("grasp_slipped", GRASP_SLIPPED),
        ("grasp_no_object", GRASP_NO_OBJECT),
        ("grasp_releasing", GRASP_RELEASING),
    ];
}

/// One channel's record of one tick. `Copy`, fixed size, no heap.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Frame {
    /// Tick number since the loop started.
    pub tick: u64,
    /// Time since the loop started, seconds (tick times the period).
    pub t_s: f64,
    /// Actuator channel.
    pub channel: u8,
    /// The channel's mode during this tick.
    pub mode: Mode,
    /// Displacement reference, metres (NaN outside control).
    pub y_ref_m: f64,
    /// Force reference, newtons (NaN outside force control).
    pub f_ref_n: f64,
    /// Voltage held on the piezo over the interval that ended at this tick's sample: the
    /// observer's input on this row. Volts.
    pub u_v: f64,
    /// Charge-amplifier output sampled at this tick, volts.
    pub uo_v: f64,
    /// Complete observer's displacement estimate, metres.
    pub y_hat_m: f64,
    /// Force estimate, newtons.
    pub f_hat_n: f64,
    /// Quasi-static observer's estimate (Eq. 4), metres.
    pub y_hat_qs_m: f64,
    /// True displacement (simulated plant only; NaN on the bench), metres.
    pub y_true_m: f64,
    /// True force (simulated plant only; NaN on the bench), newtons.
    pub f_true_n: f64,
    /// Frames dropped by the ring since the previous frame that got through.
    pub dropped: u32,
    /// Event bits, see [`events`].
    pub events: u32,
}

impl Frame {
    /// The value of the truth columns on a bench (no simulated truth).
    pub const NAN_TRUTH: f64 = f64::NAN;

    /// A frame of zeros (truth NaN), for preallocation.
    pub const EMPTY: Frame = Frame {
        tick: 0,
        t_s: 0.0,
        channel: 0,
        mode: Mode::Off,
        y_ref_m: f64::NAN,
        f_ref_n: f64::NAN,
        u_v: 0.0,
        uo_v: 0.0,
        y_hat_m: 0.0,
        f_hat_n: 0.0,
        y_hat_qs_m: 0.0,
        y_true_m: f64::NAN,
        f_true_n: f64::NAN,
        dropped: 0,
        events: 0,
    };

    /// The float columns, `y_ref_m` to `f_true_n`, in [`COLUMNS`] order (what a recording
    /// writes between `mode` and `dropped`).
    pub const fn float_columns(&self) -> [f64; 9] {
        [
            self.y_ref_m,
            self.f_ref_n,
            self.u_v,
            self.uo_v,
            self.y_hat_m,
            self.f_hat_n,
            self.y_hat_qs_m,
            self.y_true_m,
            self.f_true_n,
        ]
    }
}

/// The column force control added: recordings made before it lack it, and the readers still
/// take them.
pub const F_REF_COLUMN: &str = "f_ref_n";

/// The recording's columns, in order (CSV header).
pub const COLUMNS: [&str; 15] = [
    "tick",
    "t_s",
    "channel",
    "mode",
    "y_ref_m",
    "f_ref_n",
    "u_v",
    "uo_v",
    "y_hat_m",
    "f_hat_n",
    "y_hat_qs_m",
    "y_true_m",
    "f_true_n",
    "dropped",
    "events",
];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_mode_is_at_its_code() {
        for (i, m) in Mode::ALL.iter().enumerate() {
            assert_eq!(*m as usize, i);
        }
    }

    #[test]
    fn the_event_names_cover_every_bit_once() {
        let mut all = 0u32;
        for (i, (name, bit)) in events::NAMES.iter().enumerate() {
            assert_eq!(bit.count_ones(), 1, "{name}");
            assert_eq!(
                *bit,
                1 << i,
                "{name}: the table is in bit order, without gaps"
            );
            assert_eq!(all & bit, 0, "{name} twice");
            all |= bit;
        }
    }

    #[test]
    fn modes_round_trip_by_name() {
        for m in Mode::ALL {
            assert_eq!(Mode::parse(m.as_str()), Some(m));
        }
        assert_eq!(Mode::parse("Control"), None);
    }

    #[test]
    fn frame_stays_small() {
        // The ring carries 20k frames per second per channel: keep the frame to two cache lines.
        assert!(core::mem::size_of::<Frame>() <= 128);
    }
}
