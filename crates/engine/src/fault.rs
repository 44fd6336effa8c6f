//! Why the engine faults ([`FaultReason`], with the numeric codes the recording and the
//! protocol carry) and the stuck-U_o check, one of the causes.

use crate::RunawayCause;

/// Why the engine entered the fault state: the first cause since the last
/// [`Command::ClearFault`](crate::Command::ClearFault).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FaultReason {
    /// [`Command::Fault`](crate::Command::Fault) (the daemon's overrun fault uses it too).
    Commanded,
    /// A channel's estimate or output stage went non-finite.
    NonFinite {
        /// The first channel that did.
        channel: u8,
    },
    /// More than `io_error_limit` failed exchanges in a row, the last a read error.
    ReadErrors,
    /// More than `io_error_limit` failed exchanges in a row, the last a write error (or
    /// the device gone): the DAC keeps the last code it took, whatever the engine asks;
    /// see [`Engine::output_lost`](crate::Engine::output_lost).
    WriteErrors,
    /// U moved and U_o did not (stuck charge amplifier, ADC or cable, or no voltage at the
    /// piezo): event `UO_STUCK`.
    UoStuck {
        /// The channel.
        channel: u8,
    },
    /// The observer bridged (ignored U_o) for longer than `max_bridging_ms` in a row:
    /// event `BRIDGING_TIMEOUT`.
    BridgingTimeout {
        /// The channel.
        channel: u8,
    },
    /// The runaway guard saw an estimate no true state explains: event `RUNAWAY_GUARD`.
    Runaway {
        /// The channel.
        channel: u8,
        /// Which check.
        cause: RunawayCause,
    },
}

impl FaultReason {
    /// A compact code (for an atomic shared with another thread): the kind in the high
    /// byte, the channel in the low byte. Never 0.
    pub const fn code(self) -> u16 {
        match self {
            FaultReason::Commanded => 0x100,
            FaultReason::NonFinite { channel } => 0x200 | channel as u16,
            FaultReason::ReadErrors => 0x300,
            FaultReason::WriteErrors => 0x400,
            FaultReason::UoStuck { channel } => 0x500 | channel as u16,
            FaultReason::BridgingTimeout { channel } => 0x600 | channel as u16,
            FaultReason::Runaway { channel, cause } => {
                ((0x6 + cause.index()) << 8) | channel as u16
            }
        }
    }

    /// The reason of a [`code`](Self::code) (None for 0 or an unknown code).
    pub const fn from_code(code: u16) -> Option<Self> {
        let channel = (code & 0xff) as u8;
        match code >> 8 {
            1 => Some(FaultReason::Commanded),
            2 => Some(FaultReason::NonFinite { channel }),
            3 => Some(FaultReason::ReadErrors),
            4 => Some(FaultReason::WriteErrors),
            5 => Some(FaultReason::UoStuck { channel }),
            6 => Some(FaultReason::BridgingTimeout { channel }),
            k @ 7..=10 => match RunawayCause::from_index(k - 6) {
                Some(cause) => Some(FaultReason::Runaway { channel, cause }),
                None => None,
            },
            _ => None,
        }
    }
}

impl core::fmt::Display for FaultReason {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            FaultReason::Commanded => write!(f, "fault commanded"),
            FaultReason::NonFinite { channel } => {
                write!(f, "channel {channel}: non-finite estimate or output")
            }
            FaultReason::ReadErrors => write!(f, "repeated ADC read errors"),
            FaultReason::WriteErrors => write!(
                f,
                "repeated DAC write errors: the outputs no longer follow the loop"
            ),
            FaultReason::UoStuck { channel } => write!(
                f,
                "channel {channel}: U_o did not follow U (stuck charge amplifier, ADC or \
                 cable, or no voltage at the piezo)"
            ),
            FaultReason::BridgingTimeout { channel } => write!(
                f,
                "channel {channel}: the observer ignored U_o for too long (U_o at a rail \
                 or unreadable)"
            ),
            FaultReason::Runaway { channel, cause } => write!(
                f,
                "channel {channel}: runaway guard: {} (the model no longer fits the \
                 actuator: identify it again or let the self-calibration adapt it)",
                cause.describe()
            ),
        }
    }
}

/// The stuck-U_o check of one channel: O(1) work and no allocation per tick.
///
/// The anchor is the last trusted sample where U_o moved (by more than `tol_v`) or the
/// window expired. While U_o stays within `tol_v` of it, the check tracks the range of U
/// since the anchor; once that exceeds `du_v` (pending), U_o has `window_ticks` more ticks
/// to move (an HV amplifier's lag), else the check trips. With U_o alive the range of U_o
/// over any stretch is at least `g` times the range of U (`g` =
/// `ObserverParams::min_uo_gain`: between the times of U's minimum and maximum Gamma's
/// plays move by 0 to the range), and `du_v = 10 tol_v / g`: it never trips. Untrusted
/// samples (bridged, a failed exchange and the tick after it) drop the anchor.
#[derive(Debug, Clone, Copy)]
pub(crate) struct StuckCheck {
    pub(crate) du_v: f64,
    pub(crate) tol_v: f64,
    pub(crate) window_ticks: u32,
    pub(crate) anchored: bool,
    pub(crate) uo_a: f64,
    pub(crate) u_min: f64,
    pub(crate) u_max: f64,
    pub(crate) age: u32,
    pub(crate) pending: u32,
}

impl StuckCheck {
    /// How many tolerances of U_o the threshold on U's range is worth.
    const MARGIN: f64 = 10.0;

    pub(crate) fn new(window_ticks: u32, tol_v: f64, gain: f64) -> Option<Self> {
        let du_v = Self::MARGIN * tol_v / gain;
        (window_ticks > 0 && du_v.is_finite() && du_v > 0.0).then_some(Self {
            du_v,
            tol_v,
            window_ticks,
            anchored: false,
            uo_a: 0.0,
            u_min: 0.0,
            u_max: 0.0,
            age: 0,
            pending: 0,
        })
    }

    pub(crate) fn anchor(&mut self, u: f64, uo: f64) {
        self.anchored = true;
        self.uo_a = uo;
        self.u_min = u;
        self.u_max = u;
        self.age = 0;
        self.pending = 0;
    }

    /// One sample: `u` held over the interval that ended at `uo`. True when it trips.
    #[inline]
    pub(crate) fn step(&mut self, u: f64, uo: f64, trusted: bool) -> bool {
        if !trusted {
            self.anchored = false;
            return false;
        }
        if !self.anchored || (uo - self.uo_a).abs() > self.tol_v {
            self.anchor(u, uo);
            return false;
        }
        self.u_min = self.u_min.min(u);
        self.u_max = self.u_max.max(u);
        self.age = self.age.saturating_add(1);
        if self.pending > 0 {
            self.pending += 1;
            if self.pending > self.window_ticks {
                self.anchor(u, uo);
                return true;
            }
        } else if self.u_max - self.u_min > self.du_v {
            self.pending = 1;
        } else if self.age >= self.window_ticks {
            self.anchor(u, uo);
        }
        false
    }
}
