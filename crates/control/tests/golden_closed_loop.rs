//! The paper's K in closed loop on G = d_p D, tick by tick, against the independent golden
//! run of `scripts/golden/generate.py` (tests/golden/closed_loop.json, computed exactly in
//! mpmath; docs/golden.md gives the loop equations): tick k samples y[k] = P(w)[k], then
//! computes w[k+1] = Kd(1 um - y[k]).

use selfsense_control::{build_controller, ControllerSpec, VoltageLimits};
use serde_json::Value;

fn arr(v: &Value) -> Vec<f64> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_f64().expect("number"))
        .collect()
}

/// A direct-form filter with the golden plant coefficients (order 3, well within f64).
struct Df {
    b: Vec<f64>,
    a: Vec<f64>,
    x: Vec<f64>,
    y: Vec<f64>,
}

impl Df {
    fn step(&mut self, x: f64) -> f64 {
        self.x.rotate_right(1);
        self.x[0] = x;
        let mut acc: f64 = self.b.iter().zip(&self.x).map(|(b, x)| b * x).sum();
        acc -= self.a[1..]
            .iter()
            .zip(&self.y)
            .map(|(a, y)| a * y)
            .sum::<f64>();
        self.y.rotate_right(1);
        self.y[0] = acc;
        acc
    }
}

#[test]
fn paper_k_on_g_matches_the_golden_discrete_loop() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../tests/golden/closed_loop.json"
    );
    let g: Value = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    let d = &g["discrete"];
    let (b, a) = (arr(&d["plant_left_limit_b"]), arr(&d["Gd_a"]));
    let n = b.len().max(a.len());
    let mut a = a;
    a.resize(n, 0.0);
    let mut plant = Df {
        x: vec![0.0; n],
        y: vec![0.0; n - 1],
        b,
        a,
    };
    let (y_want, w_want) = (arr(&d["y"]), arr(&d["w"]));
    let mut k = build_controller(&ControllerSpec::paper_defaults(), 50e-6).unwrap();
    let wide = VoltageLimits::symmetric(1e6);
    let mut w = 0.0;
    let (mut worst_y, mut worst_w) = (0.0_f64, 0.0_f64);
    for i in 0..y_want.len() {
        let y = plant.step(w);
        worst_w = worst_w.max((w - w_want[i]).abs() / 1.4503);
        worst_y = worst_y.max((y - y_want[i]).abs());
        w = k.step((1.0 - y) * 1e-6, w, &wide);
    }
    // Errors relative to the 1 um step and to the peak voltage of 1.4503 V: the split
    // integrator and sections are the same bilinear transform, evaluated differently.
    assert!(worst_y < 1e-9, "y: {worst_y:e} um");
    assert!(worst_w < 1e-9, "w: {worst_w:e} of peak");
}
