//! What a grasp did, from a recording: per finger, the force overshoot at the grasp, when the
//! force settled, the steady true-force error while held, whether the hold ended in a slip;
//! and the difference of the two fingers' true forces. Streaming ([`GraspAcc::push`] every
//! frame), from the grasp phases in the event bits (`events::GRASP_*`) and the truth columns
//! (a bench recording, without truth, gives the estimate's view: F_hat).

use selfsense_telemetry::nan_as_null;
use selfsense_telemetry::{events, Frame};
use serde::{Deserialize, Serialize};

/// One finger's grasp.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FingerGrasp {
    /// The channel.
    pub channel: u8,
    /// The grasp force (the force reference when held), N.
    #[serde(with = "nan_as_null")]
    pub force_n: f64,
    /// When the finger first touched (true force > 0, else the touch phase), s.
    #[serde(with = "nan_as_null")]
    pub touch_s: f64,
    /// When the grasp was held, s (NaN: never).
    #[serde(with = "nan_as_null")]
    pub held_s: f64,
    /// Largest force from the touch to the end of the hold above the grasp force, % of it.
    #[serde(with = "nan_as_null")]
    pub overshoot_pct: f64,
    /// From the contact of the grasp (the last finger's touch) until the force stays within
    /// 2 % of the force it holds (the mean while held), ms, within the first second (NaN:
    /// not held, or not settled by then).
    #[serde(with = "nan_as_null")]
    pub settle_ms: f64,
    /// Mean force while held, N (the true force when the recording has it).
    #[serde(with = "nan_as_null")]
    pub held_force_n: f64,
    /// Its error, % of the grasp force.
    #[serde(with = "nan_as_null")]
    pub steady_error_pct: f64,
    /// Seconds held.
    #[serde(with = "nan_as_null")]
    pub held_for_s: f64,
    /// The hold ended in a slip (the force lost, or the finger past its travel).
    pub slipped: bool,
    /// The finger reached its travel without a touch.
    pub no_object: bool,
}

#[derive(Debug, Clone, Default)]
struct Acc {
    channel: u8,
    force_n: f64,
    touch_s: Option<f64>,
    held_s: Option<f64>,
    peak_n: f64,
    /// The force from the touch on, for 1 s (bounded: 20 000 samples at 20 kHz).
    trace: Vec<(f64, f64)>,
    sum_n: f64,
    n: u64,
    held_for_s: f64,
    slipped: bool,
    no_object: bool,
    done: bool,
    ts_s: f64,
    prev_t: Option<f64>,
}

/// The streaming accumulator of [`FingerGrasp`]s: the first grasp of each channel.
#[derive(Debug, Clone, Default)]
pub struct GraspAcc {
    fingers: Vec<Acc>,
}

/// How long after the touch the settling is looked at, s.
const TRACE_S: f64 = 1.0;
/// At most this many samples of it.
const MAX_TRACE: usize = 200_000;

const GRASPING: u32 = events::GRASP_APPROACH
    | events::GRASP_TOUCHED
    | events::GRASP_SQUEEZE
    | events::GRASP_HELD
    | events::GRASP_SLIPPED
    | events::GRASP_NO_OBJECT;

impl GraspAcc {
    /// Accounts one frame (in time order).
    pub fn push(&mut self, f: &Frame) {
        let ev = f.events;
        let i = match self.fingers.iter().position(|a| a.channel == f.channel) {
            Some(i) => i,
            None if ev & GRASPING != 0 => {
                self.fingers.push(Acc {
                    channel: f.channel,
                    force_n: f64::NAN,
                    ..Acc::default()
                });
                self.fingers.len() - 1
            }
            None => return,
        };
        let a = &mut self.fingers[i];
        if a.done {
            return;
        }
        if let Some(p) = a.prev_t {
            a.ts_s = f.t_s - p;
        }
        a.prev_t = Some(f.t_s);
        let force = if f.f_true_n.is_finite() {
            f.f_true_n
        } else {
            f.f_hat_n
        };
        a.no_object |= ev & events::GRASP_NO_OBJECT != 0;
        if a.touch_s.is_none()
            && ((f.f_true_n.is_finite() && f.f_true_n > 0.0)
                || (!f.f_true_n.is_finite() && ev & events::GRASP_TOUCHED != 0))
        {
            a.touch_s = Some(f.t_s);
        }
        let holding = ev & (events::GRASP_SQUEEZE | events::GRASP_HELD) != 0;
        if ev & events::GRASP_HELD != 0 {
            if a.held_s.is_none() {
                a.held_s = Some(f.t_s);
                a.force_n = f.f_ref_n;
            }
            a.sum_n += force;
            a.n += 1;
            a.held_for_s += a.ts_s;
        }
        if let Some(t0) = a.touch_s {
            if holding || ev & events::GRASP_TOUCHED != 0 {
                a.peak_n = a.peak_n.max(force);
            }
            if f.t_s - t0 < TRACE_S && a.trace.len() < MAX_TRACE {
                a.trace.push((f.t_s, force));
            }
        }
        if ev & events::GRASP_SLIPPED != 0 {
            a.slipped = true;
        }
        // The grasp is over at the release (or a slip, or no object): later grasps are not
        // summarised.
        if a.held_s.is_some() && !holding {
            a.done = true;
        }
    }

    /// The fingers that grasped, in channel order.
    pub fn finish(&self) -> Vec<FingerGrasp> {
        let contact = self
            .fingers
            .iter()
            .filter_map(|a| a.touch_s)
            .fold(f64::NAN, f64::max);
        let mut out: Vec<FingerGrasp> = self
            .fingers
            .iter()
            .map(|a| {
                let touch = a.touch_s.unwrap_or(f64::NAN);
                let held = if a.n > 0 {
                    a.sum_n / a.n as f64
                } else {
                    f64::NAN
                };
                FingerGrasp {
                    channel: a.channel,
                    force_n: a.force_n,
                    touch_s: touch,
                    held_s: a.held_s.unwrap_or(f64::NAN),
                    overshoot_pct: ((a.peak_n - a.force_n) / a.force_n * 100.0).max(0.0),
                    settle_ms: settle_ms(&a.trace, held, contact),
                    held_force_n: held,
                    steady_error_pct: (held - a.force_n) / a.force_n * 100.0,
                    held_for_s: a.held_for_s,
                    slipped: a.slipped,
                    no_object: a.no_object,
                }
            })
            .collect();
        out.sort_by_key(|g| g.channel);
        out
    }
}

/// From `t0` until `trace` stays within 2 % of `level`, ms (NaN if it never does).
fn settle_ms(trace: &[(f64, f64)], level: f64, t0: f64) -> f64 {
    if !level.is_finite() || trace.is_empty() {
        return f64::NAN;
    }
    match trace
        .iter()
        .rposition(|(_, f)| (f - level).abs() > 0.02 * level.abs())
    {
        None => 0.0,
        Some(i) if i + 1 < trace.len() => ((trace[i + 1].0 - t0) * 1e3).max(0.0),
        Some(_) => f64::NAN,
    }
}

/// The largest difference of two fingers' mean held forces, % of the grasp force (None with
/// fewer than two fingers held).
pub fn force_difference_pct(g: &[FingerGrasp]) -> Option<f64> {
    let held: Vec<&FingerGrasp> = g.iter().filter(|f| f.held_force_n.is_finite()).collect();
    if held.len() < 2 {
        return None;
    }
    let lo = held.iter().map(|f| f.held_force_n).fold(f64::MAX, f64::min);
    let hi = held.iter().map(|f| f.held_force_n).fold(f64::MIN, f64::max);
    Some((hi - lo) / held[0].force_n * 100.0)
}
