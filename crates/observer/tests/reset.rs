//! Charge-amplifier reset and rail samples: the observer bridges with its model and
//! re-baselines, so y_hat and F_hat do not jump (observer-spec.md, "Charge-amplifier reset").

mod common;

use common::{linear, ChargeAmp};
use selfsense_observer::{CompleteObserver, ContactMode, Estimate, ObserverParams};

const TS: f64 = 50e-6;

fn params() -> ObserverParams {
    let mut p = linear(TS);
    p.contact.mode = ContactMode::Contact;
    p
}

/// 20 V + a 5 Hz, 10 V sine on the piezo, a 0.5 mN force: the physics, tick by tick.
fn drive(k: usize) -> (f64, f64) {
    let t = k as f64 * TS;
    let u = if k == 0 {
        0.0
    } else {
        20.0 + 10.0 * (2.0 * std::f64::consts::PI * 5.0 * t).sin()
    };
    (u, 0.5e-3)
}

struct Run {
    est: Vec<Estimate>,
}

/// Runs the observer on the true U_o transformed by `meas(k, uo_true) -> (uo, resetting)`.
fn run(n: usize, mut meas: impl FnMut(usize, f64) -> (f64, bool)) -> Run {
    let p = params();
    let mut obs = CompleteObserver::new(&p).unwrap();
    let mut amp = ChargeAmp::new(&p);
    let est = (0..n)
        .map(|k| {
            let (u, f) = drive(k);
            let uo_true = amp.uo(u, u, f);
            let (uo, resetting) = meas(k, uo_true);
            obs.step(u, uo, resetting)
        })
        .collect();
    Run { est }
}

/// The largest step-to-step change of a series over a window.
fn max_step(x: &[f64]) -> f64 {
    x.windows(2)
        .map(|w| (w[1] - w[0]).abs())
        .fold(0.0, f64::max)
}

#[test]
fn reset_does_not_make_y_hat_or_f_hat_jump() {
    let n = 12_000;
    let reference = run(n, |_, uo| (uo, false));
    // The relay closes at tick 8000 for 2 ms (40 ticks): U_o reads 0. When it opens the
    // amplifier restarts from 0 (the charge baseline is lost) and rings for a while: a
    // 1 V glitch decaying over 5 ticks, inside the 1 ms settle window (20 ticks).
    let (k_close, k_open, settle) = (8_000, 8_040, 20);
    let mut base = 0.0;
    let mut last_true = 0.0;
    let with_reset = run(n, |k, uo| {
        let out = if (k_close..k_open).contains(&k) {
            (0.0, true)
        } else if k >= k_open {
            if k == k_open {
                base = last_true;
            }
            let glitch = if k < k_open + settle {
                (-((k - k_open) as f64) / 5.0).exp()
            } else {
                0.0
            };
            (uo - base + glitch, false)
        } else {
            (uo, false)
        };
        last_true = uo;
        out
    });
    // Bridged while the relay is closed, for the settle window, then for the averaged
    // re-baseline (5 ms, 100 ticks).
    let average = 100;
    for (k, e) in with_reset.est.iter().enumerate() {
        let want = (k_close..k_open + settle + average).contains(&k);
        assert_eq!(e.bridging, want, "tick {k}");
    }
    // Without the bridge the charge would drop by C U_o: several micrometres in y_s_free.
    let uo_at_close = last_true_at(k_close);
    let naive_jump = 47e-9 * uo_at_close.abs() / 2.48019e-2;
    let y_ref: Vec<f64> = reference.est.iter().map(|e| e.y_hat_m).collect();
    let f_ref: Vec<f64> = reference.est.iter().map(|e| e.f_hat_n).collect();
    let y: Vec<f64> = with_reset.est.iter().map(|e| e.y_hat_m).collect();
    let f: Vec<f64> = with_reset.est.iter().map(|e| e.f_hat_n).collect();
    let window = k_close - 200..k_open + settle + 200;
    let ref_step = max_step(&y_ref[window.clone()]);
    let step = max_step(&y[window.clone()]);
    let dev_y = (0..n).map(|k| (y[k] - y_ref[k]).abs()).fold(0.0, f64::max);
    let dev_f = (0..n).map(|k| (f[k] - f_ref[k]).abs()).fold(0.0, f64::max);
    eprintln!(
        "reset: naive jump {naive_jump:e} m; max step of y_hat {step:e} m (reference {ref_step:e} m); \
         max |y_hat - ref| {dev_y:e} m, max |F_hat - ref| {dev_f:e} N"
    );
    assert!(naive_jump > 1e-6, "the scenario must matter: {naive_jump}");
    // No tick of y_hat moves by more than the noise-free motion does anyway.
    assert!(step <= 1.01 * ref_step, "{step} vs {ref_step}");
    // With a perfect model and a constant force the bridge is exact up to the absorption
    // filter's one-tick lag, summed over the 8 ms of bridge (relay, settle, averaged
    // re-baseline): y_hat and F_hat follow the reference throughout.
    assert!(dev_y < 1e-3 * ref_step, "{dev_y} vs {ref_step}");
    assert!(dev_f < 5e-6 * 0.5e-3, "{dev_f}");
    let f_step = max_step(&f[window]);
    assert!(f_step < 1e-9, "F_hat moved by {f_step} N in one tick");
}

/// U_o at tick `k` of the reference physics.
fn last_true_at(k: usize) -> f64 {
    let p = params();
    let mut amp = ChargeAmp::new(&p);
    let mut uo = 0.0;
    for j in 0..=k {
        let (u, f) = drive(j);
        uo = amp.uo(u, u, f);
    }
    uo
}

#[test]
fn samples_at_the_rails_are_flagged_and_bridged() {
    let n = 6_000;
    let reference = run(n, |_, uo| (uo, false));
    // Three samples at +10 V (a spike on the ADC), one NaN.
    let railed = [3_000, 3_001, 3_002, 4_500];
    let spiked = run(n, |k, uo| match k {
        3_000..=3_002 => (10.0, false),
        4_500 => (f64::NAN, false),
        _ => (uo, false),
    });
    for (k, e) in spiked.est.iter().enumerate() {
        let want = railed.contains(&k);
        assert_eq!(e.uo_at_rail, want, "tick {k}");
        // Bridged on them and over the averaged re-baseline after (100 ticks).
        let bridged = railed.iter().any(|&r| (r..=r + 100).contains(&k));
        assert_eq!(e.bridging, bridged, "tick {k}");
        assert!(e.y_hat_m.is_finite() && e.f_hat_n.is_finite(), "tick {k}");
    }
    let y_ref: Vec<f64> = reference.est.iter().map(|e| e.y_hat_m).collect();
    let dev = (0..n)
        .map(|k| (spiked.est[k].y_hat_m - y_ref[k]).abs())
        .fold(0.0, f64::max);
    let ref_step = max_step(&y_ref[2_800..4_700]);
    eprintln!("rail: max |y_hat - ref| {dev:e} m (reference max step {ref_step:e} m)");
    assert!(dev < 1e-3 * ref_step, "{dev} vs {ref_step}");
}

/// A Gaussian sequence for the ADC noise (xorshift64* and Box-Muller; independent of the
/// plant's generator).
struct Gauss(u64);

impl Gauss {
    fn uniform(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        ((self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }

    fn next(&mut self) -> f64 {
        let (a, b) = (self.uniform(), self.uniform());
        (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos()
    }
}

/// The rms change of F_hat's offset across `resets` resets (the mean of F_hat - F over the
/// 50 ms after each bridge less that over the 50 ms before), with 1 mV of ADC noise.
fn offset_jumps(p: &ObserverParams, resets: usize) -> f64 {
    let mut obs = CompleteObserver::new(p).unwrap();
    let mut amp = ChargeAmp::new(p);
    let mut noise = Gauss(0x9e37_79b9_7f4a_7c15);
    let period = 4_000; // a reset every 0.2 s
    let (close, open) = (2_000, 2_040);
    let mut base = 0.0;
    let mut last = 0.0;
    let (mut before, mut after, mut sq) = (0.0, 0.0, 0.0);
    for k in 0..period * resets {
        let (u, f) = drive(k);
        let uo_true = amp.uo(u, u, f);
        let phase = k % period;
        let resetting = (close..open).contains(&phase);
        if phase == open {
            base = last;
        }
        if !resetting {
            last = uo_true;
        }
        let uo = if resetting {
            0.0
        } else {
            uo_true - base + 1e-3 * noise.next()
        };
        let e = obs.step(u, uo, resetting);
        let err = e.f_hat_n - f;
        if (close - 1_000..close).contains(&phase) {
            before += err / 1_000.0;
        }
        if (open + 1_000..open + 2_000).contains(&phase) {
            after += err / 1_000.0;
        }
        if phase == period - 1 {
            if k >= period {
                sq += (after - before).powi(2);
            }
            before = 0.0;
            after = 0.0;
        }
    }
    (sq / (resets - 1) as f64).sqrt()
}

#[test]
fn the_held_force_and_the_new_baseline_are_averaged_so_a_reset_does_not_move_f_hat_by_the_noise() {
    // One sample of 1 mV on U_o is C x 1 mV / beta = 45.6 uN of F_s.
    let sigma = 47e-9 * 1e-3 / 1.03e-6;
    let single = {
        let mut p = params();
        p.reset_average_s = 0.0;
        p.reset_hold_tau_s = 0.0;
        offset_jumps(&p, 31)
    };
    // The defaults: the force held low-passed over 5 ms, the baseline averaged over 5 ms:
    // sigma sqrt(Ts / (2 x 5 ms) + Ts / 5 ms) = 0.12 sigma.
    let averaged = offset_jumps(&params(), 31);
    eprintln!(
        "F_hat's offset change at a reset, rms: one sample {:.1} uN, averaged {:.1} uN (sigma {:.1} uN)",
        single * 1e6,
        averaged * 1e6,
        sigma * 1e6
    );
    // One sample held and one baselined: sqrt(2) sigma.
    assert!(single > 0.9 * sigma, "{single}");
    assert!(averaged < 0.25 * sigma, "{averaged}");
}
