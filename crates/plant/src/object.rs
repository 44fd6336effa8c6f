//! An object held between two fingers: two channels facing each other on one axis, the
//! microgripper of the paper's Fig. 1. The two forces on it are the two tips' contact
//! forces, equal and opposite when it is held still; it slides when they differ by more
//! than the substrate's friction, and once lifted (`lift_at_s`) it is held only by the grip's
//! friction: below `weight_n / (2 grip_friction)` per finger it drops.
//!
//! Geometry, in metres on the gripper's axis x, the origin midway between the two tips at
//! rest: finger `fingers[0]`'s tip is at `-gap/2 + y_0` (its +y closes the gripper), finger
//! `fingers[1]`'s at `+gap/2 - y_1` (mirrored: its +y closes too); the object spans
//! `center +/- width/2`. So finger 0 meets the object's left face at `y_c = center - width/2 +
//! gap/2` of its own coordinates, finger 1 its right face at `y_c = gap/2 - center -
//! width/2`, both on their positive side: each is a [`Contact`] of its channel, moved with
//! the object every tick. The object is quasi-static (its mass is far too small for its
//! inertia to matter at 20 kHz): a stiction play moves its centre just enough that the
//! net force stays within the friction.

use serde::{Deserialize, Serialize};

use crate::error::PlantError;
use crate::params::{finite, non_negative, positive};
use crate::{Contact, ContactSide};

/// The object and the two fingers holding it (`[object]` of an experiment, or of the
/// daemon's `[backend.sim]`).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectParams {
    /// The two channels: `fingers[0]` closes along +x, `fingers[1]` along -x.
    #[serde(default = "default_fingers")]
    pub fingers: [u8; 2],
    /// Distance between the two tips at rest, m.
    pub gap_m: f64,
    /// The object's width along the axis, m (less than the gap).
    pub width_m: f64,
    /// Its centre at the start, m from the midpoint of the tips (0: centred).
    #[serde(default)]
    pub center_m: f64,
    /// Its contact stiffness at each face, N/m.
    pub stiffness_n_per_m: f64,
    /// Penetration at which the stiffness has doubled, m (a stiffening contact law; absent:
    /// linear).
    #[serde(default)]
    pub stiffening_m: Option<f64>,
    /// Friction of the substrate it rests on before it is lifted, N: the net force that
    /// makes it slide.
    #[serde(default)]
    pub substrate_friction_n: f64,
    /// When it is lifted off the substrate, s (absent: never).
    #[serde(default)]
    pub lift_at_s: Option<f64>,
    /// Its weight, N (what the grip must hold once lifted).
    #[serde(default)]
    pub weight_n: f64,
    /// Friction coefficient between a finger and the object.
    #[serde(default = "default_grip_friction")]
    pub grip_friction: f64,
}

fn default_fingers() -> [u8; 2] {
    [0, 1]
}

fn default_grip_friction() -> f64 {
    0.5
}

/// How long the grip may be too weak before a lifted object drops, s.
pub const DROP_AFTER_S: f64 = 5e-3;

impl ObjectParams {
    /// Checks the values; `key` prefixes the messages.
    pub fn validate(&self, key: &str, channels: usize) -> Result<(), PlantError> {
        positive(&format!("{key}.gap_m"), self.gap_m)?;
        positive(&format!("{key}.width_m"), self.width_m)?;
        finite(&format!("{key}.center_m"), self.center_m)?;
        non_negative(&format!("{key}.stiffness_n_per_m"), self.stiffness_n_per_m)?;
        if let Some(d) = self.stiffening_m {
            positive(&format!("{key}.stiffening_m"), d)?;
        }
        non_negative(
            &format!("{key}.substrate_friction_n"),
            self.substrate_friction_n,
        )?;
        non_negative(&format!("{key}.weight_n"), self.weight_n)?;
        non_negative(&format!("{key}.grip_friction"), self.grip_friction)?;
        if let Some(t) = self.lift_at_s {
            non_negative(&format!("{key}.lift_at_s"), t)?;
        }
        let [a, b] = self.fingers;
        if a == b || a as usize >= channels || b as usize >= channels {
            return Err(PlantError::Invalid {
                key: format!("{key}.fingers"),
                reason: format!("[{a}, {b}]: two different channels of the {channels} simulated"),
            });
        }
        if self.width_m + 2.0 * self.center_m.abs() >= self.gap_m {
            return Err(PlantError::Invalid {
                key: format!("{key}.width_m"),
                reason: format!(
                    "{} um at {} um from the middle does not fit in the {} um gap: the fingers \
                     would start inside it",
                    self.width_m * 1e6,
                    self.center_m * 1e6,
                    self.gap_m * 1e6
                ),
            });
        }
        Ok(())
    }
}

/// What the object does, at the last exchange.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct ObjectTruth {
    /// Its centre, m from the midpoint of the tips at rest.
    pub center_m: f64,
    /// The force of `fingers[0]` on it (>= 0), N.
    pub force_0_n: f64,
    /// The force of `fingers[1]` on it (>= 0), N.
    pub force_1_n: f64,
    /// Lifted off the substrate.
    pub lifted: bool,
    /// Dropped (lifted, then the grip was too weak): gone for good.
    pub dropped: bool,
    /// Lifted and held by the grip right now.
    pub held: bool,
}

/// The object's state between exchanges. RT-safe: every method (no allocation).
#[derive(Debug, Clone)]
pub(crate) struct Object {
    pub(crate) p: ObjectParams,
    truth: ObjectTruth,
    weak_s: f64,
}

impl Object {
    pub(crate) fn new(p: ObjectParams) -> Self {
        Self {
            p,
            truth: ObjectTruth {
                center_m: p.center_m,
                ..ObjectTruth::default()
            },
            weak_s: 0.0,
        }
    }

    pub(crate) fn truth(&self) -> &ObjectTruth {
        &self.truth
    }

    /// The contacts the two fingers meet now (None once dropped).
    pub(crate) fn contacts(&self) -> [Option<Contact>; 2] {
        if self.truth.dropped {
            return [None, None];
        }
        let half_gap = 0.5 * self.p.gap_m;
        let half_w = 0.5 * self.p.width_m;
        let c = self.truth.center_m;
        let face = |y_c_m| Contact {
            y_c_m,
            k_env_n_per_m: self.p.stiffness_n_per_m,
            side: ContactSide::Positive,
            stiffening_m: self.p.stiffening_m,
        };
        [
            Some(face(c - half_w + half_gap)),
            Some(face(half_gap - c - half_w)),
        ]
    }

    /// After an exchange at time `t_s`: the fingers' forces on it `f` (>= 0, N), their free
    /// tips past their surfaces `gaps` (m, <= 0 out of contact) and compliances `s_p`
    /// (m/N); moves it, lifts or drops it for the next exchange.
    pub(crate) fn step(&mut self, t_s: f64, ts_s: f64, f: [f64; 2], gaps: [f64; 2], s_p: [f64; 2]) {
        let contacts = self.contacts();
        let t = &mut self.truth;
        t.force_0_n = f[0].max(0.0);
        t.force_1_n = f[1].max(0.0);
        if t.dropped {
            return;
        }
        t.lifted = self.p.lift_at_s.is_some_and(|l| t_s >= l);
        let grip = self.p.grip_friction * (t.force_0_n + t.force_1_n);
        if t.lifted {
            if grip < self.p.weight_n {
                self.weak_s += ts_s;
                if self.weak_s >= DROP_AFTER_S {
                    t.dropped = true;
                    t.held = false;
                    return;
                }
            } else {
                self.weak_s = 0.0;
            }
            t.held = grip >= self.p.weight_n;
        }
        let friction = if t.lifted {
            0.0
        } else {
            self.p.substrate_friction_n
        };
        // Net force along +x; it falls as the centre moves +x (finger 0 presses less,
        // finger 1 more) at the sum of the two contacts' stiffnesses through the tips.
        let net = t.force_0_n - t.force_1_n;
        if net.abs() <= friction {
            return;
        }
        let mut k = 0.0;
        for i in 0..2 {
            if let (Some(c), true) = (contacts[i], gaps[i] > 0.0) {
                let (d, _) = c.penetration(gaps[i], s_p[i]);
                k += c.effective_stiffness(d, s_p[i]);
            }
        }
        if k > 0.0 {
            let excess = net - friction * net.signum();
            // One Newton step per tick toward the friction cone's edge: exact for a linear
            // contact, converging over ticks for a stiffening one.
            t.center_m += excess / k;
        }
    }
}
