//! The grasp sequencer: fingers that close on an object in displacement control, each
//! detecting its touch, then hold a force on F_hat together; the release opens them back to
//! where they started. It runs inside the tick (RT-safe: fixed-size state, no allocation),
//! so `simulate` and the daemon run the same sequence tick for tick.
//!
//! Per finger ([`GraspPhase`], carried in each frame's event bits, `events::GRASP_*`):
//!
//! | phase | mode | what the finger does | leaves when |
//! |---|---|---|---|
//! | approach | control | its reference ramps from where it was at `speed` | the low-passed F_hat rises by `touch` above its mean over the first 10 ms (the tare; to touched), or the reference reaches `max_travel` (to no-object) |
//! | touched | force | holds the touch force, waiting | every finger of the grasp has touched (to squeeze) |
//! | squeeze | force | the force reference goes to `force` | the low-passed F_hat stays within 5 % of it for `settle` (to held) |
//! | held | force | holds the force, less [`CENTRING_N_PER_M`] times how far it went on since held beyond the mean of the held fingers' moves (the object stays centred, the grip stays the force) | F_hat below half the force for 5 ms, y_hat past `max_travel`, or the grip opened (to slipped): the sum of the held fingers' free displacements by the voltage model fell since held by more than the runaway guard's model accuracy on it (`guard_model_margin_pct` of the sum's magnitude plus `guard_margin_um`) for 50 ms, with the guard on |
//! | slipped | observe | holds the voltage where it noticed (no loop on an estimate that may be what drifted) | a release |
//! | no-object | observe | the voltage back to where it was at the start, at the voltage rate of `speed` (`speed / d_p`), then its mode before the grasp | (latched until the next grasp or release) |
//! | releasing | observe | the same | arrived: the mode it had before the grasp |
//!
//! A mode change or a reference from the user cancels the sequence of that finger; a fault
//! cancels every finger's.

use selfsense_telemetry::{events, Mode};

use crate::{Channel, LeaveControl};

/// Where one finger is in a grasp.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum GraspPhase {
    /// No grasp.
    #[default]
    Idle,
    /// Closing in displacement control.
    Approach,
    /// Touched the object; holding the touch force until the other fingers touch.
    Touched,
    /// Going to the grasp force.
    Squeeze,
    /// Holding the grasp force, steady.
    Held,
    /// The force was lost while held (the object slipped or dropped), or the finger went past
    /// its travel: holding its position.
    Slipped,
    /// Reached its travel without a touch: going back to the start (`returning`) or back.
    NoObject {
        /// Still on the way back.
        returning: bool,
    },
    /// Opening back to the start.
    Releasing,
}

impl GraspPhase {
    /// The phase's event bits (`events::GRASP_*`).
    pub fn events(self) -> u32 {
        match self {
            GraspPhase::Idle => 0,
            GraspPhase::Approach => events::GRASP_APPROACH,
            GraspPhase::Touched => events::GRASP_TOUCHED,
            GraspPhase::Squeeze => events::GRASP_SQUEEZE,
            GraspPhase::Held => events::GRASP_HELD,
            GraspPhase::Slipped => events::GRASP_SLIPPED,
            GraspPhase::NoObject { returning: true } => {
                events::GRASP_NO_OBJECT | events::GRASP_RELEASING
            }
            GraspPhase::NoObject { returning: false } => events::GRASP_NO_OBJECT,
            GraspPhase::Releasing => events::GRASP_RELEASING,
        }
    }

    /// The phase of a frame's event bits (the inverse of [`GraspPhase::events`]).
    pub fn from_events(ev: u32) -> GraspPhase {
        let has = |b: u32| ev & b != 0;
        if has(events::GRASP_NO_OBJECT) {
            GraspPhase::NoObject {
                returning: has(events::GRASP_RELEASING),
            }
        } else if has(events::GRASP_RELEASING) {
            GraspPhase::Releasing
        } else if has(events::GRASP_SLIPPED) {
            GraspPhase::Slipped
        } else if has(events::GRASP_HELD) {
            GraspPhase::Held
        } else if has(events::GRASP_SQUEEZE) {
            GraspPhase::Squeeze
        } else if has(events::GRASP_TOUCHED) {
            GraspPhase::Touched
        } else if has(events::GRASP_APPROACH) {
            GraspPhase::Approach
        } else {
            GraspPhase::Idle
        }
    }

    /// Its name (status, the CLI): `approach`, `touched`, `squeeze`, `held`, `slipped`,
    /// `no-object`, `releasing`, or `idle`.
    pub fn as_str(self) -> &'static str {
        match self {
            GraspPhase::Idle => "idle",
            GraspPhase::Approach => "approach",
            GraspPhase::Touched => "touched",
            GraspPhase::Squeeze => "squeeze",
            GraspPhase::Held => "held",
            GraspPhase::Slipped => "slipped",
            GraspPhase::NoObject { returning: true } => "no-object (returning)",
            GraspPhase::NoObject { returning: false } => "no-object",
            GraspPhase::Releasing => "releasing",
        }
    }
}

/// What a grasp asks of its fingers, SI units (checked by the sender).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GraspSpec {
    /// The fingers: bit i for channel i.
    pub fingers: u32,
    /// The force to hold, N (positive: closing).
    pub force_n: f64,
    /// Approach and release speed, m/s (positive).
    pub speed_m_per_s: f64,
    /// A finger stops (no object) after this travel from where it started, m.
    pub max_travel_m: f64,
    /// The low-passed F_hat that counts as a touch, N.
    pub touch_n: f64,
    /// Held once F_hat stays within 5 % of the force this long, s.
    pub settle_s: f64,
}

/// The corner of the low-pass on F_hat the sequencer decides on, Hz.
const FORCE_LP_HZ: f64 = 100.0;
/// Held: within this fraction of the force.
const HELD_BAND: f64 = 0.05;
/// Slipped: below this fraction of the force, for [`SLIP_S`].
const SLIP_FRACTION: f64 = 0.5;
/// How long the force must stay low to count as a slip, s.
const SLIP_S: f64 = 5e-3;
/// Held: the centring stiffness, N/m. Two fingers in force control on a free (lifted)
/// object leave its position undetermined: any difference of the two F_hat's errors moves it
/// until a finger runs out of travel. Each finger's force reference is lowered by this times
/// how far the finger went on since the grasp was held less the mean of the held fingers'
/// moves (the difference mode only), so that a drift of the object by x meets a restoring
/// net force of 2 x [`CENTRING_N_PER_M`] while the grip (the sum of the references) stays
/// exactly the grasp force: a common move (the object compressing further, y_hat drifting
/// alike in both fingers) biases neither force. A difference b of the two estimates' errors
/// then moves it by b / (2 x 50 N/m): 1 um for 0.1 mN.
pub const CENTRING_N_PER_M: f64 = 50.0;

/// How long the grip must stay open beyond its bound to count as a slip, s.
const GRIP_PERSIST_S: f64 = 50e-3;

/// The tare at the start of the approach (F_hat's mean over it is the zero of the touch), s.
const TARE_S: f64 = 10e-3;

/// One finger's sequencer state (fixed size, `Copy`).
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct Grasp {
    pub(crate) phase: GraspPhase,
    spec: Option<GraspSpec>,
    /// y_hat, the voltage and the mode when the grasp started (the release goes back there).
    start_y_m: f64,
    start_u_v: f64,
    start_mode: Option<Mode>,
    /// The moving voltage of the release, V, and its step per tick.
    volt_v: f64,
    step_v: f64,
    /// The moving reference (approach, release), m.
    target_m: f64,
    /// Low-passed F_hat, N, its value at the start (the touch is a rise from there: a
    /// free-motion bias of F_hat is tared away), and the low-pass coefficient per tick.
    f_lp_n: f64,
    f_base_n: f64,
    /// The tare: F_hat averaged over the first [`TARE_S`] of the approach.
    tare_sum_n: f64,
    tare_ticks: u32,
    tare_len: u32,
    lp_a: f64,
    /// Ticks the held or slip condition has lasted.
    count: u32,
    /// y_hat when the grasp was held, m (the centring's zero).
    held_y_m: f64,
    /// The voltage model's free displacement when the grasp was held, m (the grip check's
    /// zero), and the ticks the grip has been open beyond its bound.
    held_y_u_m: f64,
    grip_count: u32,
    grip_ticks: u32,
    step_m: f64,
    settle_ticks: u32,
    slip_ticks: u32,
}

impl Grasp {
    /// Stops the sequence where it is (the user took over, or a fault).
    pub(crate) fn cancel(&mut self) {
        self.phase = GraspPhase::Idle;
        self.spec = None;
    }

    /// Starts a grasp of this finger from where it is (RT-safe: yes).
    pub(crate) fn start(
        &mut self,
        spec: GraspSpec,
        (y_hat_m, f_hat_n, u_v, mode): (f64, f64, f64, Mode),
        d_p_m_per_v: f64,
        ts_s: f64,
    ) {
        *self = Grasp {
            phase: GraspPhase::Approach,
            spec: Some(spec),
            start_y_m: y_hat_m,
            start_u_v: u_v,
            start_mode: Some(mode),
            volt_v: u_v,
            step_v: (spec.speed_m_per_s / d_p_m_per_v).abs() * ts_s,
            target_m: y_hat_m,
            f_lp_n: f_hat_n,
            f_base_n: f_hat_n,
            tare_sum_n: 0.0,
            tare_ticks: 0,
            tare_len: (TARE_S / ts_s).round().max(1.0) as u32,
            lp_a: 1.0 - (-2.0 * core::f64::consts::PI * FORCE_LP_HZ * ts_s).exp(),
            count: 0,
            held_y_m: f64::NAN,
            held_y_u_m: f64::NAN,
            grip_count: 0,
            grip_ticks: (GRIP_PERSIST_S / ts_s).round().max(1.0) as u32,
            step_m: spec.speed_m_per_s * ts_s,
            settle_ticks: (spec.settle_s / ts_s).round().max(1.0) as u32,
            slip_ticks: (SLIP_S / ts_s).round().max(1.0) as u32,
        };
    }

    /// Opens back to the start (RT-safe: yes); a finger not grasping stays as it is, one
    /// back from a grasp that found no object forgets it.
    pub(crate) fn release(&mut self) {
        match self.phase {
            GraspPhase::NoObject { returning: false } => self.cancel(),
            // On its way back already: the same ramp, ending idle instead of latched.
            GraspPhase::NoObject { returning: true } => self.phase = GraspPhase::Releasing,
            GraspPhase::Idle => {}
            _ if self.spec.is_some() => self.phase = GraspPhase::Releasing,
            _ => {}
        }
    }

    /// The fingers of this finger's grasp (0: none).
    pub(crate) fn group(&self) -> u32 {
        self.spec.map_or(0, |s| s.fingers)
    }

    /// Has touched the object (and not let go).
    pub(crate) fn touched(&self) -> bool {
        matches!(
            self.phase,
            GraspPhase::Touched | GraspPhase::Squeeze | GraspPhase::Held
        )
    }

    /// How far the finger went on since the grasp was held, from `y_hat_m` (None: not held).
    pub(crate) fn moved_since_held_m(&self, y_hat_m: f64) -> Option<f64> {
        (self.phase == GraspPhase::Held && self.held_y_m.is_finite() && y_hat_m.is_finite())
            .then_some(y_hat_m - self.held_y_m)
    }

    /// How far the voltage model's free displacement `y_u_m` went on since the grasp was
    /// held, and its magnitude then, m (`(0, 0)` before).
    pub(crate) fn grip_since_held_m(&self, y_u_m: f64) -> (f64, f64) {
        if self.held_y_u_m.is_finite() && y_u_m.is_finite() {
            (y_u_m - self.held_y_u_m, self.held_y_u_m.abs())
        } else {
            (0.0, 0.0)
        }
    }

    /// Moves `target_m` one step towards `to`; true on arrival.
    fn walk(&mut self, to: f64) -> bool {
        let d = to - self.target_m;
        if d.abs() <= self.step_m {
            self.target_m = to;
            true
        } else {
            self.target_m += self.step_m.copysign(d);
            false
        }
    }
}

impl Channel {
    /// One tick of this finger's grasp, before the mode's command: switches its mode and
    /// sets its references' holds. `all_touched`: every finger of the grasp has touched
    /// (computed by the engine over the group); `bridging`: the observer bridges this
    /// sample (a charge-amplifier reset), so no decision is taken on it; `centring_m`: how
    /// far this finger went on since held beyond the mean of the group's held fingers (the
    /// engine's, from the last tick's y_hat; 0 until held); `grip_opened`: the group's grip
    /// by the voltage model opened beyond its bound since held (the engine's, from the last
    /// tick). `est` is this tick's F_hat, y_hat and the voltage model's free displacement.
    /// RT-safe: yes.
    pub(crate) fn grasp_step(
        &mut self,
        (f_hat_n, y_hat_m, y_u_m): (f64, f64, f64),
        all_touched: bool,
        bridging: bool,
        centring_m: f64,
        grip_opened: bool,
    ) {
        let Some(spec) = self.grasp.spec else {
            return;
        };
        if self.mode == Mode::Fault {
            self.grasp.cancel();
            return;
        }
        let g = &mut self.grasp;
        if f_hat_n.is_finite() && !bridging {
            g.f_lp_n += g.lp_a * (f_hat_n - g.f_lp_n);
        }
        let limit = g.start_y_m + spec.max_travel_m;
        match g.phase {
            GraspPhase::Idle => {}
            GraspPhase::Approach => {
                let taring = g.tare_ticks < g.tare_len;
                if taring && f_hat_n.is_finite() {
                    g.tare_sum_n += f_hat_n;
                    g.tare_ticks += 1;
                    g.f_base_n = g.tare_sum_n / f64::from(g.tare_ticks);
                }
                if !taring && !bridging && g.f_lp_n - g.f_base_n > spec.touch_n {
                    g.phase = GraspPhase::Touched;
                    self.switch_mode(Mode::Force, LeaveControl::Hold);
                    if let Some(f) = self.force.as_mut() {
                        f.hold = Some(spec.touch_n);
                    }
                } else {
                    if self.mode != Mode::Control {
                        self.switch_mode(Mode::Control, LeaveControl::Hold);
                    }
                    let arrived = self.grasp.walk(limit);
                    self.ref_hold = Some(self.grasp.target_m);
                    if arrived {
                        self.grasp.phase = GraspPhase::NoObject { returning: true };
                    }
                }
            }
            GraspPhase::Touched => {
                if all_touched {
                    g.phase = GraspPhase::Squeeze;
                    g.count = 0;
                    if let Some(f) = self.force.as_mut() {
                        f.hold = Some(spec.force_n);
                    }
                }
            }
            GraspPhase::Squeeze | GraspPhase::Held if bridging => {}
            GraspPhase::Squeeze | GraspPhase::Held => {
                let held = g.phase == GraspPhase::Held;
                if y_hat_m > limit {
                    g.phase = GraspPhase::Slipped;
                } else if held {
                    g.count = if g.f_lp_n < SLIP_FRACTION * spec.force_n {
                        g.count + 1
                    } else {
                        0
                    };
                    g.grip_count = if grip_opened { g.grip_count + 1 } else { 0 };
                    if g.count >= g.slip_ticks || g.grip_count >= g.grip_ticks {
                        g.phase = GraspPhase::Slipped;
                    }
                } else {
                    g.count = if (g.f_lp_n - spec.force_n).abs() < HELD_BAND * spec.force_n {
                        g.count + 1
                    } else {
                        0
                    };
                    if g.count >= g.settle_ticks {
                        g.phase = GraspPhase::Held;
                        g.count = 0;
                        g.held_y_m = y_hat_m;
                        g.held_y_u_m = y_u_m;
                    }
                }
                if self.grasp.phase == GraspPhase::Slipped {
                    // Open loop at the voltage it has: no estimate to chase (a control loop
                    // on y_hat holds the estimate, which a drifted model carries away).
                    self.switch_mode(Mode::Observe, LeaveControl::Hold);
                    self.grasp.volt_v = self.u_now_v;
                } else if self.grasp.phase == GraspPhase::Held && centring_m.is_finite() {
                    if let Some(f) = self.force.as_mut() {
                        f.hold = Some(spec.force_n - CENTRING_N_PER_M * centring_m);
                    }
                }
            }
            GraspPhase::Slipped | GraspPhase::NoObject { returning: false } => {}
            GraspPhase::Releasing | GraspPhase::NoObject { returning: true } => {
                if self.mode != Mode::Observe {
                    // Open loop from the present voltage back to the one it started at.
                    self.switch_mode(Mode::Observe, LeaveControl::Hold);
                    self.grasp.volt_v = self.u_now_v;
                }
                let g = &mut self.grasp;
                let d = g.start_u_v - g.volt_v;
                let arrived = d.abs() <= g.step_v;
                g.volt_v = if arrived {
                    g.start_u_v
                } else {
                    g.volt_v + g.step_v.copysign(d)
                };
                self.volt_hold = Some(g.volt_v);
                if arrived {
                    let back = self.grasp.start_mode.unwrap_or(Mode::Observe);
                    self.switch_mode(back, LeaveControl::Hold);
                    if self.grasp.phase == GraspPhase::Releasing {
                        self.grasp.cancel();
                    } else {
                        self.grasp.phase = GraspPhase::NoObject { returning: false };
                        self.grasp.spec = None;
                    }
                }
            }
        }
    }
}
