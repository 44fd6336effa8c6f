//! One tick of the replay: the daemon's observer call and the frame the engine would record.

use selfsense_observer::{CompleteObserver, Estimate, FrameIo, ObserverError, ObserverParams};
use selfsense_telemetry::{events, Frame, Mode};

/// The event bits the observer decides (recomputed by a replay); every other bit of a
/// recording's row (reset relay, I/O errors, clamping, mode change, ...) is carried over.
pub const OBSERVER_EVENTS: u32 =
    events::CONTACT | events::BRIDGING | events::UO_AT_RAIL | events::NON_FINITE;

/// What one tick of a replay is fed: a row of the input on the observer's grid.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickInput {
    /// Tick number (the recording's, or the row index on the grid).
    pub tick: u64,
    /// Time, s.
    pub t_s: f64,
    /// Channel written to the frame.
    pub channel: u8,
    /// Mode written to the frame (a recording's; `observe` for other inputs).
    pub mode: Mode,
    /// Displacement reference, m (NaN if none).
    pub y_ref_m: f64,
    /// Force reference, N (NaN if none).
    pub f_ref_n: f64,
    /// Voltage held on the piezo over the interval that ended at this sample, V.
    pub u_v: f64,
    /// Charge-amplifier output sampled at this tick, V.
    pub uo_v: f64,
    /// External displacement sensor, m (NaN if none): the frame's `y_true_m`.
    pub y_ext_m: f64,
    /// External force sensor, N (NaN if none): the frame's `f_true_n`.
    pub f_ext_n: f64,
    /// The observer's `resetting` input (reset relay closed, or an I/O error in the engine).
    pub resetting: bool,
    /// Event bits to carry over (the observer's own bits are recomputed).
    pub events: u32,
}

/// The complete observer of a config, stepped exactly as the engine steps it:
/// `observer.step(u_held_v, uo_v, resetting || io_error)`, one call per tick, from rest.
///
/// ```
/// use selfsense_observer::{ContactMode, ObserverParams};
/// use selfsense_replay::{Replayer, TickInput};
/// use selfsense_telemetry::Mode;
/// let mut p = ObserverParams::paper_defaults(50e-6);
/// p.contact.mode = ContactMode::Free;
/// let mut r = Replayer::new(&p)?;
/// let input = TickInput {
///     tick: 0, t_s: 0.0, channel: 0, mode: Mode::Observe, y_ref_m: f64::NAN, f_ref_n: f64::NAN,
///     u_v: 0.0, uo_v: 0.0, y_ext_m: f64::NAN, f_ext_n: f64::NAN, resetting: false, events: 0,
/// };
/// let f = r.step(&input);
/// assert_eq!(f.y_hat_m, 0.0);
/// # Ok::<(), selfsense_observer::ObserverError>(())
/// ```
#[derive(Debug, Clone)]
pub struct Replayer {
    observer: CompleteObserver,
    last: Estimate,
}

impl Replayer {
    /// Builds the observer (allocates, validates every parameter).
    pub fn new(p: &ObserverParams) -> Result<Self, ObserverError> {
        Ok(Replayer {
            observer: CompleteObserver::new(p)?,
            last: Estimate::default(),
        })
    }

    /// The last tick's full estimate (contact weight, bridging, ...).
    pub fn last_estimate(&self) -> &Estimate {
        &self.last
    }

    /// One tick: steps the observer and returns the frame, filled as the engine fills it.
    /// Allocation-free.
    #[inline]
    pub fn step(&mut self, i: &TickInput) -> Frame {
        let est = self.observer.step(i.u_v, i.uo_v, i.resetting);
        self.last = est;
        let mut ev = i.events & !OBSERVER_EVENTS;
        if !est.y_hat_m.is_finite() || !est.f_hat_n.is_finite() || !est.y_hat_qs_m.is_finite() {
            ev |= events::NON_FINITE;
        }
        est.frame(FrameIo {
            tick: i.tick,
            t_s: i.t_s,
            channel: i.channel,
            mode: i.mode,
            y_ref_m: i.y_ref_m,
            f_ref_n: i.f_ref_n,
            u_v: i.u_v,
            uo_v: i.uo_v,
            y_true_m: i.y_ext_m,
            f_true_n: i.f_ext_n,
            events: ev,
        })
    }
}
