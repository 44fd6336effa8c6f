//! Campaigns: draws are reproducible and land where the file says, the virtual resonance
//! key moves the resonance only, and the metrics of a run match physics.

use std::path::Path;

use selfsense_experiment::campaign::{summarize, Campaign};

/// A 0.3 s observation at 20 V, the steady window 0.2-0.3 s.
const EXPERIMENT: &str = r#"
name = "step20"
model = "MODEL"
model_overrides = ["observer.contact.mode=\"free\""]
duration_s = 0.3
[[mode]]
at_s = 0.0
mode = "observe"
[voltage_v]
kind = "steps"
points = [[0.0, 0.0], [0.01, 20.0]]
[[metrics.window]]
name = "steady"
t_start_s = 0.2
t_end_s = 0.3
"#;

fn campaign(dir: &Path, body: &str) -> Result<Campaign, String> {
    let model = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/paper-actuator.toml");
    std::fs::write(
        dir.join("step20.toml"),
        EXPERIMENT.replace("MODEL", &model.display().to_string()),
    )
    .unwrap();
    let path = dir.join("c.toml");
    std::fs::write(
        &path,
        format!("name = \"c\"\nexperiment = \"step20.toml\"\n{body}"),
    )
    .unwrap();
    Campaign::load(&path).map_err(|e| e.to_string())
}

fn get(t: &toml::Table, path: &str) -> toml::Value {
    let mut v = toml::Value::Table(t.clone());
    for p in path.split('.') {
        v = v.get(p).unwrap().clone();
    }
    v
}

#[test]
fn draws_depend_on_the_seed_and_index_only_and_stay_in_their_range() {
    let dir = tempfile::tempdir().unwrap();
    let c = campaign(
        dir.path(),
        "plants = 50\nseed = 7\n[[vary]]\nkey = \"charge_amp.r_leak_ohm\"\nlow = -0.3\nhigh = 0.3\nrelative = true\n[[vary]]\nkey = \"creep.fractions\"\nlow = 0.0\nhigh = 0.1\n",
    )
    .unwrap();
    let (a, b) = (c.draw(3), c.draw(3));
    assert_eq!(a.table, b.table);
    assert_eq!(a.seed, b.seed);
    assert_ne!(c.draw(4).table, a.table);
    let (mut lo, mut hi) = (f64::MAX, f64::MIN);
    for i in 0..50 {
        let d = c.draw(i);
        let r = get(&d.table, "charge_amp.r_leak_ohm").as_float().unwrap();
        lo = lo.min(r);
        hi = hi.max(r);
        // The default creep has two terms: each drawn, absolute.
        let f = get(&d.table, "creep.fractions");
        let f = f.as_array().unwrap();
        assert_eq!(f.len(), 2);
        for x in f {
            let x = x.as_float().unwrap();
            assert!((0.0..0.1).contains(&x), "{x}");
        }
        assert_eq!(d.drawn.len(), 3);
    }
    // 4.35e11 x (1 +/- 0.3), and 50 draws spread over most of it.
    assert!(lo >= 4.35e11 * 0.7 && hi < 4.35e11 * 1.3, "{lo} {hi}");
    assert!(lo < 4.35e11 * 0.8 && hi > 4.35e11 * 1.2, "{lo} {hi}");
}

#[test]
fn the_resonance_key_moves_the_resonance_and_keeps_damping_and_static_gain() {
    let dir = tempfile::tempdir().unwrap();
    let c = campaign(
        dir.path(),
        "plants = 1\n[[vary]]\nkey = \"mechanics.dynamics.resonance\"\nlow = 0.03\nhigh = 0.03\nrelative = true\n",
    )
    .unwrap();
    let base = c.experiment.plant.mechanics.dynamics.clone();
    let exp = c.experiment_of(&c.draw(0)).unwrap();
    let d = &exp.plant.mechanics.dynamics;
    let (b, q) = (&base.den[1], &d.den[1]);
    let wn = |a: &Vec<f64>| a[2].sqrt();
    let zeta = |a: &Vec<f64>| a[1] / (2.0 * a[2].sqrt());
    assert!((wn(q) / wn(b) - 1.03).abs() < 1e-12);
    assert!((zeta(q) / zeta(b) - 1.0).abs() < 1e-12);
    let dc = |t: &selfsense_plant::TfParams| t.dc_gain().unwrap();
    assert!((dc(d) / dc(&base) - 1.0).abs() < 1e-12);
}

#[test]
fn keys_that_are_not_in_the_plant_are_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let e = campaign(
        dir.path(),
        "plants = 1\n[[vary]]\nkey = \"charge_amp.r_leak\"\nlow = 0.0\nhigh = 1.0\n",
    )
    .unwrap_err();
    assert!(e.contains("vary[0].key") && e.contains("r_leak"), "{e}");
    let e = campaign(
        dir.path(),
        "plants = 1\n[[vary]]\nkey = \"seed\"\ndist = \"normal\"\nlow = 0.0\nhigh = 1.0\n",
    )
    .unwrap_err();
    assert!(e.contains("vary[0]") && e.contains("sd"), "{e}");
}

#[test]
fn a_d_p_error_shows_in_the_y_hat_error_as_physics_says() {
    // The charge does not see d_p: with d_p 5 % high the tip moves 5 % more than y_hat
    // says, so y_hat - y = y (1/1.05 - 1), -4.76 % of y (hysteresis and creep of the
    // default plant add their own few tenths of a percent, the same on both draws).
    let dir = tempfile::tempdir().unwrap();
    let c = campaign(
        dir.path(),
        "plants = 2\n[[vary]]\nkey = \"mechanics.d_p_m_per_v\"\nlow = 0.05\nhigh = 0.05\nrelative = true\n",
    )
    .unwrap();
    let runs = c.run(&[0, 1], 2, &mut |_, _, _| {});
    assert_eq!(runs.len(), 2);
    for r in &runs {
        assert!(r.error.is_empty(), "{}", r.error);
        assert!((r.y_hat_err_pct - 4.76).abs() < 0.6, "{}", r.y_hat_err_pct);
        assert!((r.peak_u_v - 20.0).abs() < 0.01, "{}", r.peak_u_v);
        assert_eq!(r.false_contacts + r.faults, 0);
    }
    let s = summarize(&runs);
    let m = s.iter().find(|m| m.name == "y_hat_err_pct").unwrap();
    assert_eq!(
        m.max,
        runs.iter().map(|r| r.y_hat_err_pct).fold(0.0, f64::max)
    );
    // The worst draw's experiment file runs alone and gives the same number.
    let worst = c.draw(m.worst_index);
    let text = c.experiment_file(&worst).unwrap();
    let path = dir.path().join("worst.toml");
    std::fs::write(&path, &text).unwrap();
    let exp = selfsense_experiment::Experiment::load(&path).unwrap();
    let (mut n, mut sum, mut y) = (0.0, 0.0, 0.0);
    exp.run(&mut |f| {
        if f.t_s >= 0.2 && f.t_s <= 0.3 {
            n += 1.0;
            sum += f.y_hat_m - f.y_true_m;
            y += f.y_true_m.abs();
        }
        Ok(())
    })
    .unwrap();
    assert_eq!(100.0 * (sum / n).abs() / (y / n), m.max);
}

/// Issue 13, defect 4: the load-time closed-loop check (every controller must close a stable
/// nominal loop with its model's plant) refuses no shipped experiment or campaign.
#[test]
fn every_shipped_experiment_and_campaign_loads_with_the_closed_loop_check() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../experiments");
    let mut n = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_none_or(|e| e != "toml") {
            continue;
        }
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        if name.starts_with("campaign-") {
            Campaign::load(&path).unwrap_or_else(|e| panic!("{name}: {e}"));
        } else {
            selfsense_experiment::Experiment::load(&path).unwrap_or_else(|e| panic!("{name}: {e}"));
        }
        n += 1;
    }
    assert!(n >= 16, "{n} files");
}

/// Every channel of a two-channel experiment runs the drawn plant and the campaign's
/// overrides, as its draw file does under `simulate`; a channel with its own `[plant]` or
/// `model_overrides` is refused by name (the draw would not reach it). Before, a two-finger
/// grasp drew finger 0 only: the campaign's run and its draw file disagreed (peak U 73 V
/// and a fault against 12.8 V and none).
#[test]
fn every_channel_runs_the_drawn_plant_and_the_overrides() {
    let dir = tempfile::tempdir().unwrap();
    let model = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/paper-actuator.toml");
    let two =
        EXPERIMENT.replace("MODEL", &model.display().to_string()) + "[[channel]]\n[[channel]]\n";
    std::fs::write(dir.path().join("two.toml"), &two).unwrap();
    let path = dir.path().join("c.toml");
    std::fs::write(
        &path,
        "name = \"c\"\nexperiment = \"two.toml\"\nplants = 2\n[[vary]]\nkey = \"charge_amp.r_leak_ohm\"\nlow = -0.3\nhigh = 0.3\nrelative = true\n",
    )
    .unwrap();
    let c = Campaign::load_with(&path, &["limits.y_ref_max_um=50".into()]).unwrap();
    let d = c.draw(1);
    let exp = c.experiment_of(&d).unwrap();
    assert_eq!(exp.channels(), 2);
    let r = get(&d.table, "charge_amp.r_leak_ohm").as_float().unwrap();
    assert!((r / 4.35e11 - 1.0).abs() > 1e-6, "{r}");
    for (plan, plant) in
        std::iter::once((&exp.plan, &exp.plant)).chain(exp.others.iter().map(|(p, pl)| (p, pl)))
    {
        assert_eq!(plant.charge_amp.r_leak_ohm, r);
        assert_eq!(plant.seed, d.seed);
        assert!((plan.y_ref_max_m - 50e-6).abs() < 1e-15);
    }
    let own = two.replace(
        "[[channel]]\n[[channel]]\n",
        "[[channel]]\n[[channel]]\n[channel.plant]\nsubsteps_per_tick = 2\n",
    );
    std::fs::write(dir.path().join("two.toml"), own).unwrap();
    let e = Campaign::load(&path).unwrap_err().to_string();
    assert!(e.contains("channel[1].plant"), "{e}");
}

#[test]
fn a_two_channel_run_counts_each_channels_contact_edges_not_their_interleaving() {
    // Channel 0 declares contact with nothing at its tip (one false contact, from its first
    // tick); channel 1 stays free. Pooled, the two channels' frames alternate and every one
    // of channel 0's 6000 frames would be a rising edge after channel 1's.
    let dir = tempfile::tempdir().unwrap();
    let model = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/paper-actuator.toml");
    let two = EXPERIMENT.replace("MODEL", &model.display().to_string())
        + "[[channel]]\n[[channel.mode]]\nat_s = 0.0\nmode = \"observe\"\ncontact = \"contact\"\n[[channel]]\n";
    std::fs::write(dir.path().join("two.toml"), &two).unwrap();
    let path = dir.path().join("c.toml");
    std::fs::write(
        &path,
        "name = \"c\"\nexperiment = \"two.toml\"\nplants = 1\n[[vary]]\nkey = \"charge_amp.r_leak_ohm\"\nlow = -0.1\nhigh = 0.1\nrelative = true\n",
    )
    .unwrap();
    let r = Campaign::load(&path).unwrap().run_one(0);
    assert_eq!(r.error, "");
    assert_eq!(r.false_contacts, 1, "{r:?}");
    // Both channels ran the voltage step to 20 V.
    assert!(r.peak_u_v > 19.9 && r.peak_u_v < 20.1, "{r:?}");
}
