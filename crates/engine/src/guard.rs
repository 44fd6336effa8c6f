//! The runaway guard: in control, the signatures of a wrong model that no true state of the
//! actuator can produce, checked without trusting the estimate.
//!
//! A wrong free-charge model (creep, hysteresis, leakage drifted from the file) biases the
//! force channel, and in contact that bias reaches `y_hat` about 32 times amplified; the loop
//! on `y_hat` can then push the true tip far past its reference while `y_hat` says all is
//! well (positive feedback: `y_hat` falls while U rises). Three checks, each a physical
//! impossibility with a stated margin:
//!
//! 1. **Deflection.** In contact `y = y_free - s_p F`, and the free displacement is what the
//!    voltage model says, `y_U = (Gamma(U) + Q_cr(U) - Q_DA) / alpha`, within the model's
//!    accuracy. So `|y_U - y_hat|` cannot exceed `s_p F_max` plus that accuracy
//!    (`model_margin x |y_U| + margin_m`) unless the force is past the configured maximum or
//!    the estimate is wrong. Low-passed at 20 Hz (the ringing of a step is not a force).
//! 2. **Against the voltage.** With the tip in contact with a still object, `dy/dU =
//!    d_p / (1 + s_p k) > 0`: `y_hat` falling by more than `dy_min_m` over a window while U
//!    rises by more than `du_min_v` (or the mirror) is a negative stiffness. A disturbance
//!    (the object pushed into the tip) does that for one settling time, the runaway for
//!    seconds: the check trips after `persist` consecutive windows.
//! 3. **Force.** `|F_hat|` past `force_factor x F_max` (the force limit holds the voltage at
//!    F_max; a force that goes on rising while it holds is the model drifting).
//! 4. **Force against the voltage, in force control.** In contact `dF/dU = k d_p / (1 + s_p
//!    k) > 0`, and free `F = 0` whatever U. `F_hat` rising by more than `dy_min_m / s_p` (the
//!    force of check 2's tip move) over a window while U falls by more than `du_min_v` (or
//!    the mirror) is a negative stiffness, and in force control exactly the positive
//!    feedback of a wrong model: the loop lowers U to lower F_hat, which rises. Measured on
//!    drifted actuators holding a grasp (`experiments/campaign-grasp-drift-no-dp.toml`): a
//!    finger that lost its object drove U to the -150 V limit with F_hat at 2-3 mN and no
//!    force on it, in three 50 ms windows, then held there. A window at the voltage
//!    limit continues a streak already started (the loop pushing into the limit after a
//!    negative stiffness is the same runaway, stopped by the clamp only); same windows and
//!    persistence as check 2.
//!
//! Each trips after being true for `persist_ticks` in a row; the engine then faults the
//! channels (ramp to 0 V) with [`RunawayCause`] as the reason. RT-safe: O(1) per tick, no
//! allocation.

use selfsense_dsp::FirstOrderLowpass;

/// Which impossibility the guard saw.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RunawayCause {
    /// `|y_U - y_hat|` beyond what the maximum force and the model's accuracy explain.
    Deflection,
    /// `y_hat` moving against U in contact (a negative stiffness).
    AgainstVoltage,
    /// `|F_hat|` past the plausible force.
    Force,
    /// `F_hat` moving against U in contact, in force control (a negative stiffness).
    ForceAgainstVoltage,
}

impl RunawayCause {
    /// A small number for fault codes (1 to 4).
    pub const fn index(self) -> u16 {
        match self {
            RunawayCause::Deflection => 1,
            RunawayCause::AgainstVoltage => 2,
            RunawayCause::Force => 3,
            RunawayCause::ForceAgainstVoltage => 4,
        }
    }

    /// The cause of [`index`](Self::index).
    pub const fn from_index(i: u16) -> Option<Self> {
        match i {
            1 => Some(RunawayCause::Deflection),
            2 => Some(RunawayCause::AgainstVoltage),
            3 => Some(RunawayCause::Force),
            4 => Some(RunawayCause::ForceAgainstVoltage),
            _ => None,
        }
    }

    /// What it means, for messages.
    pub const fn describe(self) -> &'static str {
        match self {
            RunawayCause::Deflection => {
                "y_hat is farther from the voltage model's free displacement than the maximum \
                 force explains"
            }
            RunawayCause::AgainstVoltage => {
                "y_hat moved against U in contact (an implied negative stiffness)"
            }
            RunawayCause::Force => "|F_hat| went past the plausible force",
            RunawayCause::ForceAgainstVoltage => {
                "F_hat moved against U in contact in force control (an implied negative \
                 stiffness)"
            }
        }
    }
}

/// The guard's parameters, SI.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GuardParams {
    /// The maximum force F_max, N.
    pub max_force_n: f64,
    /// s_p, m/N.
    pub s_p_m_per_n: f64,
    /// Accuracy of the voltage model's free displacement, fraction of it.
    pub model_margin: f64,
    /// Absolute margin of the deflection check, m.
    pub margin_m: f64,
    /// Plausible force: this times F_max.
    pub force_factor: f64,
    /// Window of the against-the-voltage check, ticks.
    pub window_ticks: u32,
    /// A check must hold this long in a row, ticks.
    pub persist_ticks: u32,
    /// Smallest move of U per window for check 2, V.
    pub du_min_v: f64,
    /// Smallest move of y_hat against it per window, m.
    pub dy_min_m: f64,
    /// Sample period, s.
    pub ts_s: f64,
}

/// One tick's inputs of the guard.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GuardSample {
    /// The voltage held, V.
    pub u_v: f64,
    /// The voltage model's free displacement, m.
    pub y_u_m: f64,
    /// The estimate, m.
    pub y_hat_m: f64,
    /// The force estimate, N.
    pub f_hat_n: f64,
    /// The contact weight is above 0.
    pub contact: bool,
    /// The loop is on F_hat (check 4).
    pub force_control: bool,
    /// U is at its voltage limit.
    pub at_limit: bool,
}

/// The guard of one channel.
#[derive(Debug, Clone, Copy)]
pub struct RunawayGuard {
    p: GuardParams,
    deflection: FirstOrderLowpass,
    deflection_ticks: u32,
    force_ticks: u32,
    window_age: u32,
    window_u: f64,
    window_y: f64,
    window_f: f64,
    windows_against: u32,
    windows_force_against: u32,
}

impl RunawayGuard {
    /// A guard at rest.
    pub fn new(p: GuardParams) -> Self {
        Self {
            p,
            deflection: FirstOrderLowpass::new(20.0, p.ts_s),
            deflection_ticks: 0,
            force_ticks: 0,
            window_age: 0,
            window_u: 0.0,
            window_y: 0.0,
            window_f: 0.0,
            windows_against: 0,
            windows_force_against: 0,
        }
    }

    /// The largest `|y_U - y_hat|` the deflection check accepts at free displacement `y_u_m`.
    pub fn deflection_bound_m(&self, y_u_m: f64) -> f64 {
        self.p.s_p_m_per_n * self.p.max_force_n + self.model_accuracy_m(y_u_m.abs())
    }

    /// The voltage model's accuracy on a free displacement of magnitude `y_abs_m`:
    /// `model_margin x y_abs_m + margin_m`.
    fn model_accuracy_m(&self, y_abs_m: f64) -> f64 {
        self.p.model_margin * y_abs_m + self.p.margin_m
    }

    /// How far a grasp's grip (the sum of its held fingers' voltage-model free
    /// displacements, `sum_abs_y_u_m` of them in magnitude when it was held) may open while
    /// it holds its force before the estimate cannot be true: the deflection check's model
    /// accuracy on it, `model_margin x sum_abs_y_u_m + margin_m` (the grasp sequencer's
    /// check, [`crate::GraspPhase::Slipped`]).
    pub fn grip_bound_m(&self, sum_abs_y_u_m: f64) -> f64 {
        self.model_accuracy_m(sum_abs_y_u_m)
    }

    /// Back to rest (on entering control), from the present values.
    pub fn restart(&mut self, u_v: f64, y_u_m: f64, y_hat_m: f64, f_hat_n: f64) {
        self.deflection.set(y_u_m - y_hat_m);
        self.deflection_ticks = 0;
        self.force_ticks = 0;
        self.window_age = 0;
        self.window_u = u_v;
        self.window_y = y_hat_m;
        self.window_f = f_hat_n;
        self.windows_against = 0;
        self.windows_force_against = 0;
    }

    /// One tick in control. Returns the cause once a check has held for long enough.
    /// RT-safe: yes.
    #[inline]
    pub fn step(&mut self, s: &GuardSample) -> Option<RunawayCause> {
        let GuardSample {
            u_v,
            y_u_m,
            y_hat_m,
            f_hat_n,
            contact,
            force_control,
            at_limit,
        } = *s;
        let d = self.deflection.step(y_u_m - y_hat_m);
        let persist = self.p.persist_ticks;
        if d.abs() > self.deflection_bound_m(y_u_m) {
            self.deflection_ticks += 1;
            if self.deflection_ticks >= persist {
                return Some(RunawayCause::Deflection);
            }
        } else {
            self.deflection_ticks = 0;
        }
        if f_hat_n.abs() > self.p.force_factor * self.p.max_force_n {
            self.force_ticks += 1;
            if self.force_ticks >= persist {
                return Some(RunawayCause::Force);
            }
        } else {
            self.force_ticks = 0;
        }
        self.window_age += 1;
        if self.window_age >= self.p.window_ticks {
            let du = u_v - self.window_u;
            let dy = y_hat_m - self.window_y;
            let df = f_hat_n - self.window_f;
            let moved = contact && du.abs() > self.p.du_min_v;
            let against = moved && dy * du.signum() < -self.p.dy_min_m;
            let df_min = self.p.dy_min_m / self.p.s_p_m_per_n;
            let force_against = force_control
                && ((moved && df * du.signum() < -df_min)
                    || (at_limit && self.windows_force_against > 0));
            self.windows_against = if against { self.windows_against + 1 } else { 0 };
            self.windows_force_against = if force_against {
                self.windows_force_against + 1
            } else {
                0
            };
            self.window_age = 0;
            self.window_u = u_v;
            self.window_y = y_hat_m;
            self.window_f = f_hat_n;
            let long = |windows: u32| {
                u64::from(windows) * u64::from(self.p.window_ticks) >= u64::from(persist)
            };
            if long(self.windows_against) {
                return Some(RunawayCause::AgainstVoltage);
            }
            if long(self.windows_force_against) {
                return Some(RunawayCause::ForceAgainstVoltage);
            }
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(
        u_v: f64,
        y_u_m: f64,
        y_hat_m: f64,
        f_hat_n: f64,
        contact: bool,
        force_control: bool,
        at_limit: bool,
    ) -> GuardSample {
        GuardSample {
            u_v,
            y_u_m,
            y_hat_m,
            f_hat_n,
            contact,
            force_control,
            at_limit,
        }
    }

    fn params() -> GuardParams {
        GuardParams {
            max_force_n: 5e-3,
            s_p_m_per_n: 1.2858e-3,
            model_margin: 0.25,
            margin_m: 1e-6,
            force_factor: 1.5,
            window_ticks: 1000,
            persist_ticks: 4000,
            du_min_v: 0.5,
            dy_min_m: 50e-9,
            ts_s: 50e-6,
        }
    }

    #[test]
    fn a_true_contact_at_the_maximum_force_never_trips() {
        // A 1500 N/m object at 4 um, the tip free at 12 um: y = (y_free + s_p k y_c) /
        // (1 + s_p k), F = k (y - y_c) = 4.1 mN < 5 mN. Held for 10 s, estimate exact.
        let mut g = RunawayGuard::new(params());
        let (k, s_p, yc, yf) = (1500.0, 1.2858e-3, 4e-6, 12e-6);
        let y = (yf + s_p * k * yc) / (1.0 + s_p * k);
        let f = k * (y - yc);
        assert!(f < 5e-3);
        g.restart(29.0, yf, y, 0.0);
        for _ in 0..200_000 {
            assert_eq!(g.step(&sample(29.0, yf, y, f, true, false, false)), None);
        }
    }

    #[test]
    fn a_deflection_no_force_explains_trips_after_the_persistence() {
        let mut g = RunawayGuard::new(params());
        // y_U 60 um, y_hat 8 um: 52 um, the bound 6.4 + 15 + 1 = 22.4 um.
        let bound = g.deflection_bound_m(60e-6);
        assert!((bound - 22.43e-6).abs() < 0.01e-6, "{bound}");
        g.restart(90.0, 60e-6, 8e-6, 0.0);
        let mut tripped = None;
        for k in 0..10_000 {
            if let Some(c) = g.step(&sample(90.0, 60e-6, 8e-6, 1e-3, true, false, false)) {
                tripped = Some((k, c));
                break;
            }
        }
        assert_eq!(tripped, Some((3999, RunawayCause::Deflection)));
    }

    #[test]
    fn y_hat_falling_while_u_rises_in_contact_trips_and_a_short_disturbance_does_not() {
        let p = params();
        // Runaway: U +1 V and y_hat -0.1 um per 50 ms window, for ever.
        let mut g = RunawayGuard::new(p);
        g.restart(10.0, 10e-6, 8e-6, 0.0);
        let mut at = None;
        for k in 1..20_000u32 {
            let t = f64::from(k) / 1000.0;
            if let Some(c) = g.step(&sample(
                10.0 + t,
                10e-6,
                8e-6 - t * 0.1e-6,
                1e-3,
                true,
                false,
                false,
            )) {
                at = Some((k, c));
                break;
            }
        }
        assert_eq!(at, Some((4000, RunawayCause::AgainstVoltage)));
        // The object pushed into the tip for 100 ms, then the controller recovers.
        let mut g = RunawayGuard::new(p);
        g.restart(10.0, 10e-6, 8e-6, 0.0);
        for k in 1..20_000u32 {
            let t = f64::from(k.min(2000)) / 1000.0;
            let y = if k < 2000 { 8e-6 - t * 0.1e-6 } else { 8e-6 };
            assert_eq!(
                g.step(&sample(10.0 + t, 10e-6, y, 1e-3, true, false, false)),
                None,
                "tick {k}"
            );
        }
        // Free motion: not checked.
        let mut g = RunawayGuard::new(p);
        g.restart(10.0, 10e-6, 8e-6, 0.0);
        for k in 1..20_000u32 {
            let t = f64::from(k) / 1000.0;
            assert_eq!(
                g.step(&sample(
                    10.0 + t,
                    10e-6,
                    8e-6 - t * 0.1e-6,
                    0.0,
                    false,
                    false,
                    false
                )),
                None
            );
        }
    }

    /// Check 4: in force control, F_hat rising while U falls (the finger that lost its
    /// object, the loop lowering U to lower F_hat) trips after the persistence; a true
    /// contact (F rising with U) never does, nor the same signature in displacement control.
    #[test]
    fn f_hat_rising_while_u_falls_in_force_control_trips() {
        let p = params();
        let df_min = p.dy_min_m / p.s_p_m_per_n;
        // U -1 V and F_hat +0.1 mN per 50 ms window (2.6 x df_min), y_hat following U.
        let run = |sign: f64, force_control: bool| {
            let mut g = RunawayGuard::new(p);
            g.restart(-10.0, -7e-6, -7e-6, 2e-3);
            for k in 1..20_000u32 {
                let t = f64::from(k) / 1000.0;
                let u = -10.0 - t;
                let y = u * 0.7e-6;
                let f = 2e-3 + sign * t * 0.1e-3;
                if let Some(c) = g.step(&sample(u, y, y, f, true, force_control, false)) {
                    return Some((k, c));
                }
            }
            None
        };
        assert!(0.1e-3 > 2.0 * df_min);
        assert_eq!(
            run(1.0, true),
            Some((4000, RunawayCause::ForceAgainstVoltage))
        );
        assert_eq!(run(-1.0, true), None, "F falling with U is a true contact");
        assert_eq!(
            run(1.0, false),
            None,
            "displacement control: check 2's business"
        );
    }

    #[test]
    fn a_force_past_the_plausible_one_trips() {
        let mut g = RunawayGuard::new(params());
        g.restart(10.0, 10e-6, 8e-6, 0.0);
        let mut n = 0;
        while g
            .step(&sample(10.0, 10e-6, 8e-6, 7.6e-3, true, false, false))
            .is_none()
        {
            n += 1;
            assert!(n < 10_000);
        }
        assert_eq!(n, 3999);
        let mut g = RunawayGuard::new(params());
        for _ in 0..10_000 {
            assert_eq!(
                g.step(&sample(10.0, 10e-6, 8e-6, 7.4e-3, true, false, false)),
                None
            );
        }
    }
}
