//! The controllers in closed loop on the paper's plant G = d_p D(s) (docs/model.md
//! sections 2 and 4), with the timing contract of docs/observer-spec.md and the output stage in the
//! loop.
//!
//! The "truth" is G discretised by zero-order hold at Ts = 50 us (exact for the held DAC
//! voltage). At tick k the DAQ samples y(t_k-) = C x[k] + D w[k-1] (the voltage held over
//! the interval that just ended), then writes w[k]; the controller at tick k computes
//! w[k+1], which the output stage limits at once. So the loop has the contract's one tick
//! of delay from measurement to actuation.
//!
//! Reference numbers come from an independent simulation of the same loop in scipy
//! (`scipy.signal.cont2discrete` ZOH of `tf2ss(d_p D)`, `zpk2sos` of the bilinear-mapped K,
//! `sosfilt`): `python3 crates/control/scripts/closed_loop_reference.py` prints them.
//!
//! | step | method | overshoot | 2 % settling | static error at 0.5 s | peak U per um |
//! |---|---|---|---|---|---|
//! | 1 and 5 um | tustin-prewarp 3688 | 4.75e-7 | 22.70 ms | 6.11e-6 | 1.4503 V |
//! | 1 and 5 um | plain tustin | 4.24e-4 | 22.90 ms | 6.12e-6 | 1.4503 V |
//!
//! The static error is not zero: K's near-integrator (-0.001 rad/s) leaves
//! 1/(1 + K(0) G(0)) = 6.11e-6 of the reference (K(0) G(0) = 1.637e5).

use selfsense_control::{
    paper_k, Controller, HinfController, OutputLimits, OutputStage, PidController, PidParams,
    StateSpaceController, VoltageLimits, PAPER_K_METHOD,
};
use selfsense_dsp::{discretise, Biquad, Complex, ContinuousTf, Discretisation, SosFilter};

const TS: f64 = 50e-6;
const D_P: f64 = 0.690e-6;
const PREWARP: Discretisation = PAPER_K_METHOD;

/// G = d_p D(s), m/V (docs/model.md section 2, Eq. 31).
fn plant_tf() -> ContinuousTf {
    ContinuousTf::new(
        D_P * 5.752e-3,
        vec![vec![1.0, 3.06e4], vec![1.0, -1.95e4, 3.07e8]],
        vec![vec![1.0, 3976.0], vec![1.0, 54.37, 1.36e7]],
    )
    .unwrap()
}

/// G discretised by ZOH, as sections: the complex zero pair with the complex pole pair,
/// the real zero with the real pole. (`SosFilter::from_zpk` refuses this zpk: its greedy
/// pairing gives the real zero near 0 to the resonant pair first and is then left with a
/// zero pair that fits nowhere: `NonCausal { zeros: 3, poles: 3 }`.)
fn plant_zoh() -> SosFilter {
    let z = discretise(&plant_tf(), Discretisation::Zoh, TS).unwrap();
    let pair =
        |r: &[Complex]| -> Vec<Complex> { r.iter().copied().filter(|c| c.im > 0.0).collect() };
    let real =
        |r: &[Complex]| -> Vec<f64> { r.iter().filter(|c| c.im == 0.0).map(|c| c.re).collect() };
    let (zc, pc, zr, pr) = (
        pair(&z.zeros),
        pair(&z.poles),
        real(&z.zeros),
        real(&z.poles),
    );
    assert_eq!(
        (zc.len(), pc.len(), zr.len(), pr.len()),
        (1, 1, 1, 1),
        "{z:?}"
    );
    let quad = |c: Complex| [-2.0 * c.re, c.re * c.re + c.im * c.im];
    let (qz, qp) = (quad(zc[0]), quad(pc[0]));
    let f = SosFilter::from_sections(
        z.gain,
        vec![
            Biquad::new([1.0, qz[0], qz[1]], qp),
            Biquad::new([1.0, -zr[0], 0.0], [-pr[0], 0.0]),
        ],
    );
    // The sections are the zpk.
    for w in [1.0, 3688.0, 3e4] {
        let p = Complex::unit(w * TS);
        assert!((f.eval(p) - z.eval(p)).abs() < 1e-12 * z.eval(p).abs());
    }
    f
}

/// The plant, the controller, and the output stage with the paper's limits.
struct Loop<C: Controller> {
    plant: SosFilter,
    k: C,
    stage: OutputStage,
    limits: VoltageLimits,
    /// The voltage held over the interval that ends at the next sample.
    w_held: f64,
    /// The voltage computed last tick, written at this tick.
    w_next: f64,
    /// When set, the controller sees the estimate of a perfect-model observer with the
    /// observer spec's timing instead of the sampled displacement: `G_d` (ZOH) run on
    /// `u[k] = w[k-1]`, which lags the sample by the state part of one tick.
    observer: Option<SosFilter>,
    /// When set, the controller is told its own last output as `applied_v` (it does not
    /// see what the output stage did): a controller without tracking.
    blind: bool,
    last_wanted: f64,
}

/// One tick's signals.
#[derive(Clone, Copy, Debug)]
struct Sample {
    y_m: f64,
    /// The voltage written at this tick.
    w_v: f64,
}

impl<C: Controller> Loop<C> {
    fn new(k: C) -> Self {
        let plant = plant_zoh();
        let stage = OutputStage::new(&OutputLimits::paper_defaults(), TS).unwrap();
        let limits = stage.limits();
        Self {
            plant,
            k,
            stage,
            limits,
            w_held: 0.0,
            w_next: 0.0,
            observer: None,
            blind: false,
            last_wanted: 0.0,
        }
    }

    fn with_stage(mut self, l: OutputLimits) -> Self {
        self.stage = OutputStage::new(&l, TS).unwrap();
        self.limits = self.stage.limits();
        self
    }

    fn with_observer_timing(mut self) -> Self {
        self.observer = Some(plant_zoh());
        self
    }

    /// One tick with reference `r_m`.
    fn tick(&mut self, r_m: f64) -> Sample {
        // exchange(): sample, then write the voltage computed last tick.
        let y = self.plant.peek() + self.plant.feedthrough() * self.w_held;
        let y_hat = match &mut self.observer {
            Some(o) => o.step(self.w_held),
            None => y,
        };
        let w = self.w_next;
        self.plant.commit(w);
        self.w_held = w;
        // Observer (perfect here) -> controller -> output stage: the voltage of tick k+1.
        let applied = if self.blind {
            self.last_wanted
        } else {
            self.w_next
        };
        let wanted = self.k.step(r_m - y_hat, applied, &self.limits);
        self.last_wanted = wanted;
        self.w_next = self.stage.apply(wanted);
        Sample { y_m: y, w_v: w }
    }

    fn run(&mut self, r_m: f64, n: usize) -> Vec<Sample> {
        (0..n).map(|_| self.tick(r_m)).collect()
    }
}

#[derive(Debug)]
struct StepMetrics {
    overshoot: f64,
    settling_s: f64,
    static_error: f64,
    peak_v_per_um: f64,
}

fn metrics(s: &[Sample], r: f64) -> StepMetrics {
    let ymax = s.iter().map(|x| x.y_m).fold(f64::MIN, f64::max);
    let last_out = s
        .iter()
        .rposition(|x| (x.y_m - r).abs() > 0.02 * r)
        .map_or(0, |i| i + 1);
    let from = (0.5 / TS) as usize;
    StepMetrics {
        overshoot: (ymax - r) / r,
        settling_s: last_out as f64 * TS,
        static_error: s[from..]
            .iter()
            .map(|x| (x.y_m - r).abs() / r)
            .fold(0.0, f64::max),
        peak_v_per_um: s.iter().map(|x| x.w_v.abs()).fold(0.0, f64::max) / (r * 1e6),
    }
}

fn step(method: Discretisation, r: f64) -> StepMetrics {
    let mut l = Loop::new(HinfController::new(&paper_k(), method, TS).unwrap());
    let s = l.run(r, (0.6 / TS) as usize);
    assert!(!l.stage.events().any(), "{:?}", l.stage.events());
    metrics(&s, r)
}

#[test]
fn paper_k_meets_the_section_iv_b_specs() {
    let l0 = HinfController::new(&paper_k(), PREWARP, TS)
        .unwrap()
        .dc_gain()
        * plant_tf().dc_gain();
    let floor = 1.0 / (1.0 + l0);
    for r in [1e-6, 5e-6] {
        let m = step(PREWARP, r);
        println!("tustin-prewarp, {} um: {m:?}", r * 1e6);
        // No overshoot: below 0.01 % of the step; the same 4.754e-7 as scipy to 1 %.
        assert!(m.overshoot < 1e-4, "{m:?}");
        assert!((m.overshoot - 4.754e-7).abs() < 0.01 * 4.754e-7, "{m:?}");
        // Settling under 100 ms (scipy: 22.70 ms).
        assert!(m.settling_s < 0.1, "{m:?}");
        assert!((m.settling_s - 0.0227).abs() < 0.2e-3, "{m:?}");
        // Zero static error within 1e-4 relative after 0.5 s; it is the near-integrator's
        // floor 1/(1 + K(0) G(0)) = 6.11e-6.
        assert!(m.static_error < 1e-4, "{m:?}");
        assert!(
            (m.static_error - floor).abs() < 0.01 * floor,
            "{m:?} vs {floor}"
        );
        // |U| / |y_r| at most 5 V/um (scipy: 1.4503, the static 1/G(0) = 1/0.6895).
        assert!(m.peak_v_per_um <= 5.0, "{m:?}");
        assert!((m.peak_v_per_um - 1.4503).abs() < 1e-3, "{m:?}");
    }
}

#[test]
fn paper_k_with_the_observer_timing() {
    // The engine feeds the observer's y_hat, which (observer spec) runs the discretised
    // model on u[k] = w[k-1]: with a perfect model the loop sees one more tick of lag.
    for r in [1e-6, 5e-6] {
        let mut l =
            Loop::new(HinfController::new(&paper_k(), PREWARP, TS).unwrap()).with_observer_timing();
        let s = l.run(r, (0.6 / TS) as usize);
        let m = metrics(&s, r);
        println!("observer timing, {} um: {m:?}", r * 1e6);
        assert!(m.overshoot < 1e-4, "{m:?}");
        assert!(m.settling_s < 0.1, "{m:?}");
        assert!(m.static_error < 1e-4, "{m:?}");
        assert!(m.peak_v_per_um <= 5.0, "{m:?}");
    }
}

#[test]
fn plain_tustin_overshoots_more_than_prewarped() {
    // docs/model.md section 4: plain Tustin moves the notch by ~10 rad/s off the plant's
    // mode. In closed loop the residual mode shows as overshoot (scipy: 4.24e-4 against
    // 4.75e-7).
    let plain = step(Discretisation::Tustin, 1e-6);
    let warped = step(PREWARP, 1e-6);
    println!("plain tustin, 1 um: {plain:?}");
    assert!(
        (plain.overshoot - 4.2414e-4).abs() < 0.01 * 4.2414e-4,
        "{plain:?}"
    );
    assert!(warped.overshoot < plain.overshoot / 100.0);
}

/// The natural frequency of the discrete zero pair nearest `w` (rad/s), mapped back with
/// the exact z = e^(s Ts).
fn notch_rad_s(k: &HinfController, w: f64) -> f64 {
    let mut best = f64::NAN;
    for b in k.sections().sections() {
        let [b0, b1, b2] = b.b;
        if b0 == 0.0 {
            continue;
        }
        let disc = b1 * b1 - 4.0 * b0 * b2;
        if disc >= 0.0 {
            continue;
        }
        let z = Complex::new(-b1 / (2.0 * b0), (-disc).sqrt() / (2.0 * b0.abs()));
        let s_re = z.abs().ln() / TS;
        let s_im = z.arg() / TS;
        let wn = (s_re * s_re + s_im * s_im).sqrt();
        if best.is_nan() || (wn - w).abs() < (best - w).abs() {
            best = wn;
        }
    }
    best
}

#[test]
fn prewarped_notch_sits_on_the_continuous_one() {
    // K's notch: s^2 + 54 s + 1.36e7, natural frequency sqrt(1.36e7) = 3687.818 rad/s.
    let wn = 1.36e7_f64.sqrt();
    let warped = notch_rad_s(&HinfController::new(&paper_k(), PREWARP, TS).unwrap(), wn);
    let plain = notch_rad_s(
        &HinfController::new(&paper_k(), Discretisation::Tustin, TS).unwrap(),
        wn,
    );
    println!(
        "notch: continuous {wn:.4}, prewarped {warped:.4} ({:+.4}), plain tustin {plain:.4} ({:+.4}) rad/s",
        warped - wn,
        plain - wn
    );
    // scipy: +0.0021 rad/s prewarped; -10.395 rad/s plain (the frequency warping
    // w - (2/Ts) atan(w Ts/2) = w (w Ts/2)^2 / 3 to first order).
    assert!((warped - wn).abs() < 0.1, "{warped}");
    let warp = wn - (2.0 / TS) * (wn * TS / 2.0).atan();
    assert!((plain - wn + warp).abs() < 0.05, "{plain} vs {}", wn - warp);
    assert!((9.5..11.5).contains(&(wn - plain)));
}

#[test]
fn bumpless_start_at_40_v() {
    let k = HinfController::new(&paper_k(), PREWARP, TS).unwrap();
    let mut l = Loop::new(k);
    // Observation mode: the piezo held at 40 V for long (plant at steady state), the output
    // stage brought to 40 V through its slew limit.
    l.plant.set_steady_state(40.0);
    l.w_held = 40.0;
    while l.stage.last_v() != 40.0 {
        l.w_next = l.stage.apply(40.0);
    }
    l.stage.clear_events();
    let y0 = l.plant.peek() + l.plant.feedthrough() * 40.0;
    assert!((y0 - 40.0 * plant_tf().dc_gain()).abs() < 1e-12);
    // Switch to control at U = 40 V with the reference at the current position.
    let mut switched = Loop { ..l };
    switched.k.bumpless_start(40.0);
    let slew = switched.stage.slew_step_v();
    let s = switched.run(y0, 2000);
    let worst = s.iter().map(|x| (x.w_v - 40.0).abs()).fold(0.0, f64::max);
    println!("bumpless: max |U - 40 V| over 100 ms = {worst:e} V");
    // The first outputs (and the next 100 ms) differ from 40 V by far less than one slew
    // step (10 V): measured 2.4e-4 V, the loop compensating the near-integrator's leak.
    assert!(worst < 1e-3 * slew, "{worst}");
    assert!(!switched.stage.events().any());

    // Contrast: the same switch without the bumpless start (controller at rest) jolts the
    // output by a full slew step at once.
    let mut jolt = Loop::new(HinfController::new(&paper_k(), PREWARP, TS).unwrap());
    jolt.plant.set_steady_state(40.0);
    jolt.w_held = 40.0;
    while jolt.stage.last_v() != 40.0 {
        jolt.w_next = jolt.stage.apply(40.0);
    }
    jolt.k.reset();
    // The controller at rest wants 0 V, but its tracking re-bases on the applied 40 V on
    // the first tick: to show the jolt, feed it an applied voltage equal to its own output.
    let wanted = jolt.k.step(0.0, 0.0, &jolt.limits);
    assert!((jolt.stage.apply(wanted) - 40.0).abs() >= slew - 1e-9);
}

/// K as a single unsplit cascade without anti-windup: the integrator winds up while the
/// output stage clamps the voltage.
struct NaiveK(SosFilter);

impl Controller for NaiveK {
    fn step(&mut self, e: f64, _applied_v: f64, _limits: &VoltageLimits) -> f64 {
        self.0.step(e)
    }
    fn bumpless_start(&mut self, _u_now_v: f64) {}
    fn reset(&mut self) {
        self.0.reset();
    }
    fn transfer_function(&self) -> (Vec<f64>, Vec<f64>) {
        unreachable!("the naive cascade is driven directly, never checked at load")
    }
    fn name(&self) -> &'static str {
        "naive"
    }
}

/// 200 um (beyond the 150 V clamp: 150 V give 103.4 um) for 0.2 s, then 50 um for 0.3 s.
/// Returns (ticks from the reference change until the voltage leaves the clamp, the
/// excursion below 50 um as a fraction of the move, final relative error).
fn saturating_run<C: Controller>(k: C) -> (usize, f64, f64) {
    let mut l = Loop::new(k);
    let sat = l.run(200e-6, (0.2 / TS) as usize);
    assert_eq!(sat.last().unwrap().w_v, 150.0);
    assert!(l.stage.events().clamped);
    let y_sat = sat.last().unwrap().y_m;
    let after = l.run(50e-6, (0.3 / TS) as usize);
    let leave = after
        .iter()
        .position(|x| x.w_v < 150.0)
        .unwrap_or(after.len());
    let ymin = after.iter().map(|x| x.y_m).fold(f64::MAX, f64::min);
    let under = (50e-6 - ymin).max(0.0) / (y_sat - 50e-6);
    let fin = (after.last().unwrap().y_m - 50e-6).abs() / 50e-6;
    (leave, under, fin)
}

#[test]
fn anti_windup_leaves_the_clamp_promptly() {
    let (leave, under, fin) = saturating_run(HinfController::new(&paper_k(), PREWARP, TS).unwrap());
    println!(
        "anti-windup: leaves the clamp after {leave} ticks, undershoot {:.3} % of the move, final error {fin:e}",
        under * 100.0
    );
    let naive = SosFilter::from_zpk(&discretise(&paper_k(), PREWARP, TS).unwrap()).unwrap();
    let (n_leave, n_under, _) = saturating_run(NaiveK(naive));
    println!(
        "no anti-windup: leaves the clamp after {n_leave} ticks, undershoot {:.3} %",
        n_under * 100.0
    );
    // The voltage leaves 150 V within a few ticks of the reference change.
    assert!(leave <= 3, "{leave}");
    assert!(under < 0.05, "{under}");
    assert!(fin < 1e-3, "{fin}");
    // Without anti-windup it stays saturated for much longer.
    assert!(n_leave > 100 * leave.max(1), "{n_leave}");
}

#[test]
fn pid_and_state_space_integral_control_follow_the_first_order_law() {
    // An integral controller ki / s with ki G(0) = 10 rad/s: the closed loop is
    // 1/(1 + s/10) up to the plant's dynamics (well above 10 rad/s) and the loop delay.
    let wc = 10.0;
    let ki = wc / plant_tf().dc_gain();
    let pid = PidController::new(
        &PidParams {
            kp_v_per_m: 0.0,
            ki_v_per_m_s: ki,
            kd_v_s_per_m: 0.0,
            derivative_filter_hz: 0.0,
        },
        TS,
    )
    .unwrap();
    let ss =
        StateSpaceController::new(&[vec![0.0]], &[1.0], &[ki], 0.0, Discretisation::Tustin, TS)
            .unwrap();
    let r = 5e-6;
    let n = (0.6 / TS) as usize;
    let a = Loop::new(pid).run(r, n);
    let b = Loop::new(ss).run(r, n);
    for t in [0.05, 0.1, 0.2, 0.5] {
        let i = (t / TS) as usize;
        let exact = r * (1.0 - (-wc * t).exp());
        assert!(
            (a[i].y_m - exact).abs() < 5e-3 * r,
            "pid t={t}: {} vs {exact}",
            a[i].y_m
        );
        // The same discrete integrator, ki Ts/2 (1 + z^-1)/(1 - z^-1), by another road.
        assert!((a[i].y_m - b[i].y_m).abs() < 1e-9 * r, "t={t}");
    }
}

#[test]
fn tracking_the_slew_limited_voltage_avoids_overshoot() {
    // A slow output stage (1000 V/s, 0.05 V per tick) against a 20 um step: the paper's K
    // asks for 163e6 V/m * 20 um = 3260 V/s at first, so the stage slew-limits the rise.
    let slow = OutputLimits {
        u_max_v: 150.0,
        slew_v_per_s: 1000.0,
        ramp_down_v_per_s: 1000.0,
    };
    let r = 20e-6;
    let n = (0.6 / TS) as usize;
    let run = |blind: bool| {
        let mut l =
            Loop::new(HinfController::new(&paper_k(), PREWARP, TS).unwrap()).with_stage(slow);
        l.blind = blind;
        let s = l.run(r, n);
        assert!(l.stage.events().slew_limited);
        metrics(&s, r)
    };
    let tracked = run(false);
    let blind = run(true);
    println!("slew-limited 20 um step: tracking {tracked:?}; blind {blind:?}");
    // Measured: 0.089 % overshoot with tracking (settling 36.9 ms); 60.6 % without (the
    // integrator runs ahead of the slew-limited voltage, peak 2.32 V/um, 86 ms).
    assert!(tracked.overshoot < 2e-3, "{tracked:?}");
    assert!(tracked.settling_s < 0.05, "{tracked:?}");
    assert!(blind.overshoot > 0.3, "{blind:?}");
}

#[test]
fn zoh_realisation_meets_the_specs_with_more_overshoot() {
    // The ZOH of each part (not the ZOH of K) also holds the specs; its notch is off the
    // plant's mode like plain Tustin's. Measured: overshoot 4.35e-4, settling 22.85 ms,
    // static error 6.12e-6, 1.4503 V/um.
    let m = step(Discretisation::Zoh, 1e-6);
    println!("zoh, 1 um: {m:?}");
    assert!(m.overshoot > 3e-4 && m.overshoot < 1e-3, "{m:?}");
    assert!(m.settling_s < 0.1 && m.static_error < 1e-4 && m.peak_v_per_um <= 5.0);
}
