//! Shared by the integration tests: an independent charge-amplifier model and the
//! paper's actuator with a linear charge model.
#![allow(dead_code)] // each test binary uses a part

use selfsense_dsp::{discretise, SosFilter};
use selfsense_observer::ObserverParams;

/// The paper's actuator with a linear charge model: one play with r = 0 and weight
/// alpha d_p (Gamma is then exactly the linear part).
pub fn linear(ts: f64) -> ObserverParams {
    let mut p = ObserverParams::paper_defaults(ts);
    p.hysteresis_thresholds_v = vec![0.0];
    p.hysteresis_weights_c_per_v = vec![p.alpha_c_per_m * p.d_p_m_per_v];
    p
}

/// The charge amplifier of the simulated bench, written independently of the observer:
/// `C_r U - C U_o = (C_r - C H(s)) U_eq + beta F + L + Q_DA` (docs/model.md section 6), with
/// the leakage and the absorption integrated exactly for a voltage held over each tick.
pub struct ChargeAmp {
    hd: SosFilter,
    c: f64,
    c_r: f64,
    beta: f64,
    k_da: f64,
    a_da: f64,
    leak_per_tick: f64,
    qda: f64,
    l: f64,
}

impl ChargeAmp {
    pub fn new(p: &ObserverParams) -> Self {
        let z = discretise(&p.charge_amp.tf, p.charge_amp.method, p.ts_s).unwrap();
        Self {
            hd: SosFilter::from_zpk(&z).unwrap(),
            c: p.c_feedback_f,
            c_r: p.c_reference_f,
            beta: p.beta_c_per_n,
            k_da: p.k_da_c_per_v,
            a_da: (-p.ts_s / p.tau_da_s).exp(),
            leak_per_tick: p.ts_s / p.r_leak_ohm,
            qda: 0.0,
            l: 0.0,
        }
    }

    /// `u`: the voltage held over the tick that ends now; `u_eq`: the voltage equivalent of
    /// the quasi-static free displacement (= u for a linear actuator); `f`: the force.
    pub fn uo(&mut self, u: f64, u_eq: f64, f: f64) -> f64 {
        self.l += self.leak_per_tick * u;
        self.qda = self.a_da * self.qda + (1.0 - self.a_da) * self.k_da * u;
        // (C_r - C H) U_eq = C_r U_eq - C Hd(U_eq); the charge the amplifier sees:
        let q = self.c_r * u_eq - self.c * self.hd.step(u_eq) + self.beta * f + self.l + self.qda;
        (self.c_r * u - q) / self.c
    }
}

/// D(0) of Eq. 31 with the rounded coefficients (docs/model.md section 2: 0.99929).
pub fn d0() -> f64 {
    5.752e-3 * 3.06e4 * 3.07e8 / (3976.0 * 1.36e7)
}
