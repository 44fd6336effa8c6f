//! The discretised filters of the paper's model against the independent golden vectors of
//! `scripts/golden/generate.py` (exact in 60-digit mpmath, rounded once to f64; see
//! docs/golden.md): D, H, DA and K, each with ZOH, Tustin and Tustin prewarped at 3688 rad/s.

use selfsense_dsp::{discretise, Complex, ContinuousTf, Discretisation, SosFilter};
use serde_json::Value;

fn golden() -> Value {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../tests/golden/filters.json"
    );
    serde_json::from_str(&std::fs::read_to_string(path).expect("golden file")).expect("json")
}

fn arr(v: &Value) -> Vec<f64> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_f64().expect("number"))
        .collect()
}

fn factors(v: &Value) -> Vec<Vec<f64>> {
    v.as_array().expect("factors").iter().map(arr).collect()
}

fn max_abs(v: &[f64]) -> f64 {
    v.iter().fold(0.0_f64, |m, x| m.max(x.abs()))
}

#[test]
fn discretised_filters_match_the_golden_vectors() {
    let g = golden();
    let ts = g["meta"]["Ts"].as_f64().unwrap();
    let w = arr(&g["w_rad_s"]);
    let mut worst = 0.0_f64;
    for name in ["D", "H", "DA", "K"] {
        let c = &g[name]["continuous"];
        let tf = ContinuousTf::new(
            c["gain"].as_f64().unwrap(),
            factors(&c["num_factors"]),
            factors(&c["den_factors"]),
        )
        .unwrap();
        for (key, method) in [
            ("zoh", Discretisation::Zoh),
            ("tustin", Discretisation::Tustin),
            (
                "tustin_prewarp",
                Discretisation::TustinPrewarp {
                    prewarp_rad_s: 3688.0,
                },
            ),
        ] {
            let gd = &g[name][key];
            let zpk = discretise(&tf, method, ts).unwrap();
            let dc = gd["dc_gain"].as_f64().unwrap();
            // K's DC gain sits on the pole at 1 - 5e-8: f64 holds 1 - p to ~2e-9.
            assert!(
                (zpk.dc_gain() - dc).abs() <= 1e-8 * dc.abs(),
                "{name}.{key} dc {} vs {dc}",
                zpk.dc_gain()
            );
            for (seq, step_input) in [("impulse", false), ("step", true)] {
                let want = arr(&gd[seq]);
                let mut f = SosFilter::from_zpk(&zpk).unwrap();
                let scale = max_abs(&want);
                for (k, y) in want.iter().enumerate() {
                    let x = if step_input || k == 0 { 1.0 } else { 0.0 };
                    let e = (f.step(x) - y).abs() / scale;
                    worst = worst.max(e);
                    assert!(e <= 1e-9, "{name}.{key}.{seq}[{k}]: relative error {e:e}");
                }
            }
            let (re, im) = (arr(&gd["fr_re"]), arr(&gd["fr_im"]));
            for (i, wi) in w.iter().enumerate() {
                let want = Complex::new(re[i], im[i]);
                let got = zpk.eval(Complex::unit(wi * ts));
                let e = (got - want).abs() / want.abs();
                assert!(
                    e <= 1e-9,
                    "{name}.{key} at {wi} rad/s: relative error {e:e}"
                );
            }
        }
    }
    eprintln!("worst sample error over scale: {worst:e}");
}
