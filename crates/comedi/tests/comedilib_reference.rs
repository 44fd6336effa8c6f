//! The conversions of `selfsense_comedi::convert` against comedilib's own functions
//! (`comedi_to_phys`, `comedi_from_phys`, `comedi_to_physical`, `comedi_from_physical`),
//! called on structs built here. Needs the `hardware` feature (links libcomedi):
//! `cargo test -p selfsense-comedi --features hardware`.
#![cfg(feature = "hardware")]

use selfsense_comedi::{reference, ChannelScaling, Conversion, LinearRange, Polynomial};

const RANGES: [LinearRange; 5] = [
    LinearRange {
        min: -10.0,
        max: 10.0,
        maxdata: 65535,
    },
    LinearRange {
        min: -5.0,
        max: 5.0,
        maxdata: 65535,
    },
    LinearRange {
        min: 0.0,
        max: 5.0,
        maxdata: 4095,
    },
    LinearRange {
        min: -0.05,
        max: 0.05,
        maxdata: 262143,
    },
    LinearRange {
        min: -10.24,
        max: 10.24,
        maxdata: 16383,
    },
];

/// Calibration-like polynomials: linear through mid-scale, slightly curved, cubic.
fn polynomials(maxdata: u32) -> Vec<Polynomial> {
    let m = f64::from(maxdata);
    vec![
        Polynomial {
            coefficients: [0.0012, 20.0 / m, 0.0, 0.0],
            expansion_origin: m / 2.0,
            order: 1,
        },
        Polynomial {
            coefficients: [-10.003, 20.0002 / m, 1.3e-12, 0.0],
            expansion_origin: 0.0,
            order: 2,
        },
        Polynomial {
            coefficients: [0.01, 19.99 / m, -2.0e-13, 4.0e-19],
            expansion_origin: 32768.0,
            order: 3,
        },
        Polynomial {
            coefficients: [3.0, 99.0, 7.0, 1.0],
            expansion_origin: 0.0,
            order: 0,
        },
    ]
}

/// Inverse direction (volts to codes), as comedi_get_*_converter(COMEDI_FROM_PHYSICAL) gives.
fn inverse_polynomials(maxdata: u32) -> Vec<Polynomial> {
    let m = f64::from(maxdata);
    vec![
        Polynomial {
            coefficients: [m / 2.0, m / 20.0, 0.0, 0.0],
            expansion_origin: 0.0,
            order: 1,
        },
        Polynomial {
            coefficients: [m / 2.0 + 3.7, m / 20.01, -0.9, 0.0],
            expansion_origin: 0.013,
            order: 2,
        },
        Polynomial {
            coefficients: [m / 2.0, m / 19.99, 0.4, -0.02],
            expansion_origin: -0.5,
            order: 3,
        },
        // Exact half-integers: ties must round as comedilib does (half to even).
        Polynomial {
            coefficients: [0.5, 1.0, 0.0, 0.0],
            expansion_origin: 0.0,
            order: 1,
        },
    ]
}

fn codes(maxdata: u32) -> impl Iterator<Item = u32> {
    let step = (maxdata / 997).max(1);
    (0..=maxdata).step_by(step as usize).chain([
        1,
        maxdata - 1,
        maxdata,
        maxdata / 2,
        maxdata / 2 + 1,
    ])
}

fn volts(range: &LinearRange) -> Vec<f64> {
    let span = range.max - range.min;
    let mut v: Vec<f64> = (0..=2000)
        .map(|k| range.min - 0.1 * span + 1.2 * span * f64::from(k) / 2000.0)
        .collect();
    v.extend([range.min, range.max, 0.0, -0.0, 1e-9, -1e-9]);
    // Exact ties of the linear formula: (c + 0.5) LSB above min.
    let lsb = span / f64::from(range.maxdata);
    v.extend((0..50).map(|k| range.min + (f64::from(k * 1311 % range.maxdata) + 0.5) * lsb));
    v
}

#[test]
fn linear_to_volts_is_comedi_to_phys() {
    for r in &RANGES {
        let c = Conversion::Linear(*r);
        for code in codes(r.maxdata) {
            let ours = c.to_volts(code);
            let theirs = reference::to_phys(code, r);
            assert_eq!(
                ours.to_bits(),
                theirs.to_bits(),
                "{r:?} code {code}: {ours} vs {theirs}"
            );
        }
    }
}

#[test]
fn linear_from_volts_is_comedi_from_phys() {
    for r in &RANGES {
        let c = Conversion::Linear(*r);
        for v in volts(r) {
            assert_eq!(
                c.from_volts(v, r.maxdata, 0),
                reference::from_phys(v, r),
                "{r:?} at {v} V"
            );
        }
    }
}

#[test]
fn polynomial_to_volts_is_comedi_to_physical() {
    for maxdata in [4095, 65535, 262143] {
        for p in polynomials(maxdata) {
            let c = Conversion::Polynomial(p);
            for code in codes(maxdata) {
                let ours = c.to_volts(code);
                let theirs = reference::to_physical(code, &p);
                assert_eq!(
                    ours.to_bits(),
                    theirs.to_bits(),
                    "{p:?} code {code}: {ours} vs {theirs}"
                );
            }
        }
    }
}

#[test]
fn polynomial_from_volts_is_comedi_from_physical_within_the_dac_range() {
    let mut compared = 0;
    for maxdata in [4095u32, 65535, 262143] {
        let range = LinearRange {
            min: -10.0,
            max: 10.0,
            maxdata,
        };
        for p in inverse_polynomials(maxdata) {
            let c = Conversion::Polynomial(p);
            let mut vs = volts(&range);
            vs.extend((0..200).map(f64::from)); // ties of the 0.5 + x polynomial
            for v in vs {
                let ours = c.from_volts(v, maxdata, 0);
                let raw = p.eval(v);
                if (0.0..=f64::from(maxdata)).contains(&raw) {
                    // comedilib does not clamp; inside the range the codes must agree.
                    assert_eq!(ours, reference::from_physical(v, &p), "{p:?} at {v} V");
                    compared += 1;
                } else {
                    // Outside, ours clamps where comedilib would wrap.
                    assert!(ours == 0 || ours == maxdata, "{p:?} at {v} V -> {ours}");
                }
            }
        }
    }
    assert!(compared > 10_000, "only {compared} values compared");
}

#[test]
fn scaling_is_gain_then_comedi_from_phys() {
    let r = RANGES[0];
    let s = ChannelScaling::new(
        (Conversion::Linear(r), r.maxdata),
        (Conversion::Linear(r), r.maxdata),
        20.0,
        -1.0,
        0.25,
        150.0,
    );
    assert_eq!(s.zero_code, reference::from_phys(0.0, &r));
    for k in -400..=400 {
        let u = f64::from(k) * 0.5; // -200 V .. 200 V at the piezo
        let expected = reference::from_phys(u.clamp(-150.0, 150.0) / 20.0, &r);
        assert_eq!(s.ao_code(u), expected, "{u} V");
    }
    for code in codes(r.maxdata) {
        assert_eq!(s.uo_volts(code), -(reference::to_phys(code, &r) - 0.25));
    }
}
