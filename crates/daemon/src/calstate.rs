//! The free-motion self-calibration's learnt corrections kept across restarts, only when the
//! daemon config asks for it (`daemon.calibration_state = "PATH"`): written at every clean
//! stop (atomically), read at start. A channel's saved corrections are used only when its
//! model's calibration has the same parameters (the same plays and lags); what is restored
//! are the corrections, not their confidence: learning resumes from them at the prior's
//! uncertainty, so a changed actuator is learnt again as fast as a new one. A missing file is
//! a first start; an unreadable one is reported and ignored (the daemon starts from the model
//! file's values), never a reason not to start.

use std::path::Path;

use selfsense_config::ActuatorPlan;
use selfsense_observer::CalibrationState;
use serde::{Deserialize, Serialize};

/// One channel's saved corrections.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SavedChannel {
    /// The channel.
    pub channel: u8,
    /// Updates learnt from when saved.
    pub updates: u64,
    /// The parameters' names (`play[0]`, `lag 2 s`, `leakage`), in order.
    pub parameters: Vec<String>,
    /// Their values (relative corrections; 0: the model file's).
    pub values: Vec<f64>,
}

#[derive(Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct File {
    #[serde(default)]
    channel: Vec<SavedChannel>,
}

/// The parameters' names of a calibration with `n_plays` plays, `n_corr` hysteresis
/// corrections (hat functions centred `spacing_v` apart from 0 V) and lags `lags_s`: the
/// names `calibration show` and the saved state use.
pub fn parameter_names(
    n_plays: usize,
    n_corr: usize,
    spacing_v: f64,
    lags_s: &[f64],
) -> Vec<String> {
    (0..n_plays)
        .map(|i| format!("play[{i}]"))
        .chain((0..n_corr).map(|c| format!("hyst {} V", spacing_v * c as f64)))
        .chain(lags_s.iter().map(|t| format!("lag {t} s")))
        .chain(std::iter::once("leakage".to_string()))
        .collect()
}

/// The names of a published state's parameters.
pub fn state_names(s: &CalibrationState) -> Vec<String> {
    parameter_names(
        s.n_plays,
        s.n_corr,
        s.correction_spacing_v,
        &s.lags_s[..s.n_lags],
    )
}

/// The names the calibration of `plan` has, or `None` when it has none.
fn plan_names(plan: &ActuatorPlan) -> Option<Vec<String>> {
    let c = plan.observer.calibration.as_ref()?;
    Some(parameter_names(
        plan.observer.hysteresis_weights_c_per_v.len(),
        c.n_corrections(),
        c.correction_spacing_v(),
        &c.lags_s,
    ))
}

/// Reads the saved corrections at `path` into the channels' plans (their calibration's
/// `initial`). Returns one line per channel restored or skipped, and why.
pub fn restore(path: &Path, plans: &mut [ActuatorPlan]) -> Vec<String> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return vec![format!(
                "calibration state {}: none yet (written at the first clean stop)",
                path.display()
            )]
        }
        Err(e) => {
            return vec![format!(
                "calibration state {}: cannot read it ({e}): starting from the model files",
                path.display()
            )]
        }
    };
    let file: File = match toml::from_str(&text) {
        Ok(f) => f,
        Err(e) => {
            return vec![format!(
                "calibration state {}: not a saved state ({e}): starting from the model files",
                path.display()
            )]
        }
    };
    let mut said = Vec::new();
    for saved in file.channel {
        let ch = saved.channel as usize;
        let Some(plan) = plans.get_mut(ch) else {
            said.push(format!(
                "calibration state: channel {ch} is not configured: skipped"
            ));
            continue;
        };
        let Some(names) = plan_names(plan) else {
            said.push(format!(
                "calibration state: channel {ch}'s model has no [observer.calibration]: skipped"
            ));
            continue;
        };
        if names != saved.parameters || saved.values.len() != names.len() {
            said.push(format!(
                "calibration state: channel {ch}'s saved parameters ({}) are not its model's \
                 ({}): skipped, learning from the model file's values",
                saved.parameters.join(", "),
                names.join(", ")
            ));
            continue;
        }
        if let Some(v) = saved.values.iter().find(|v| !v.is_finite()) {
            said.push(format!(
                "calibration state: channel {ch} has a non-finite value ({v}): skipped"
            ));
            continue;
        }
        if let Some(c) = plan.observer.calibration.as_mut() {
            c.initial = saved.values.clone();
        }
        said.push(format!(
            "calibration state: channel {ch} restored ({} updates learnt before)",
            saved.updates
        ));
    }
    said
}

/// Writes the channels' learnt corrections to `path`, atomically. `states[i]` is channel
/// i's (None: no calibration).
pub fn save(path: &Path, states: &[Option<CalibrationState>]) -> Result<usize, String> {
    let channel: Vec<SavedChannel> = states
        .iter()
        .enumerate()
        .filter_map(|(i, s)| {
            let s = s.as_ref()?;
            Some(SavedChannel {
                channel: i as u8,
                updates: s.updates,
                parameters: state_names(s),
                values: s.theta[..s.n].to_vec(),
            })
        })
        .collect();
    let n = channel.len();
    let body = toml::to_string(&File { channel }).map_err(|e| e.to_string())?;
    let text = format!(
        "# selfsensed's learnt free-motion self-calibration (daemon.calibration_state),\n\
         # written at each clean stop and read at start. Delete it to start again from the\n\
         # model files' values.\n{body}"
    );
    selfsense_config::edit::write_atomically(path, &text).map_err(|e| e.to_string())?;
    Ok(n)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plans() -> Vec<ActuatorPlan> {
        let p = std::path::Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../config/paper-actuator.toml"
        ));
        vec![selfsense_config::load_actuator(p, &[]).unwrap()]
    }

    /// The hysteresis hats are named by their centres, between the plays and the lags; a
    /// state saved without them is not restored onto a model with them (its values would
    /// land on the wrong parameters).
    #[test]
    fn the_hysteresis_hats_are_named_and_change_the_parameters() {
        let names = parameter_names(2, 4, 8.0, &[0.3, 60.0]);
        assert_eq!(
            names,
            [
                "play[0]",
                "play[1]",
                "hyst 0 V",
                "hyst 8 V",
                "hyst 16 V",
                "hyst 24 V",
                "lag 0.3 s",
                "lag 60 s",
                "leakage"
            ]
        );
        let p = std::path::Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../config/paper-actuator.toml"
        ));
        let on = ["observer.calibration.correction_step_v=1.5".to_string()];
        let with = selfsense_config::load_actuator(p, &on).unwrap();
        let with_names = plan_names(&with).unwrap();
        assert_eq!(with_names.len(), plan_names(&plans()[0]).unwrap().len() + 4);
        assert_eq!(with_names[15], "hyst 0 V");
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("cal.toml");
        let file = File {
            channel: vec![SavedChannel {
                channel: 0,
                updates: 77,
                parameters: plan_names(&plans()[0]).unwrap(),
                values: vec![0.001; 22],
            }],
        };
        std::fs::write(&path, toml::to_string(&file).unwrap()).unwrap();
        let mut p = vec![with];
        let said = restore(&path, &mut p);
        assert!(
            p[0].observer
                .calibration
                .as_ref()
                .unwrap()
                .initial
                .is_empty(),
            "{said:?}"
        );
    }

    #[test]
    fn a_saved_state_is_restored_only_onto_the_same_parameters() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("cal.toml");
        let mut p = plans();
        // First start: nothing saved.
        let said = restore(&path, &mut p);
        assert!(said[0].contains("none yet"), "{said:?}");
        let names = plan_names(&p[0]).unwrap();
        let values: Vec<f64> = (0..names.len()).map(|i| 0.001 * i as f64).collect();
        let file = File {
            channel: vec![SavedChannel {
                channel: 0,
                updates: 77,
                parameters: names.clone(),
                values: values.clone(),
            }],
        };
        std::fs::write(&path, toml::to_string(&file).unwrap()).unwrap();
        let said = restore(&path, &mut p);
        assert!(said[0].contains("restored (77 updates"), "{said:?}");
        assert_eq!(p[0].observer.calibration.as_ref().unwrap().initial, values);
        // Another model (one lag fewer): skipped, the plan keeps the model's values.
        let mut other = plans();
        other[0].observer.calibration.as_mut().unwrap().lags_s.pop();
        let said = restore(&path, &mut other);
        assert!(said[0].contains("are not its model's"), "{said:?}");
        assert!(other[0]
            .observer
            .calibration
            .as_ref()
            .unwrap()
            .initial
            .is_empty());
        // A corrupt file is reported, never fatal.
        std::fs::write(&path, "channel = 3\n").unwrap();
        let said = restore(&path, &mut p);
        assert!(said[0].contains("not a saved state"), "{said:?}");
    }
}
