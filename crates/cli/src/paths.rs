//! Where the CLI finds the shipped actuator model when none is given, from any directory:
//! `$SELFSENSE_MODEL`, then `config/paper-actuator.toml` of the working directory (the
//! repository), the installed `/etc/selfsense/paper-actuator.toml`, and the repository the
//! binary was built in (`target/<profile>/selfsense` -> `config/`).

use std::path::{Path, PathBuf};

use anyhow::{bail, Result};

const MODEL: &str = "paper-actuator.toml";

/// `given`, or the first existing default model.
pub fn model_or_default(given: Option<&Path>) -> Result<PathBuf> {
    if let Some(p) = given {
        return Ok(p.to_path_buf());
    }
    let mut candidates: Vec<PathBuf> = Vec::new();
    if let Some(p) = std::env::var_os("SELFSENSE_MODEL") {
        candidates.push(PathBuf::from(p));
    }
    candidates.push(Path::new("config").join(MODEL));
    candidates.push(Path::new("/etc/selfsense").join(MODEL));
    if let Ok(exe) = std::env::current_exe() {
        // target/<profile>/selfsense: the repository is three levels up.
        if let Some(repo) = exe.parent().and_then(Path::parent).and_then(Path::parent) {
            candidates.push(repo.join("config").join(MODEL));
        }
    }
    match candidates.iter().find(|p| p.is_file()) {
        Some(p) => Ok(p.clone()),
        None => bail!(
            "no actuator model given and none of the defaults exists ({}): give the model file",
            candidates
                .iter()
                .map(|p| p.display().to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

/// Puts the TOML `fragment`'s tables into the model file `model` in place of its own
/// (comments and everything else kept), after checking that the result loads; atomic.
pub fn write_into_model(model: &Path, fragment: &str) -> Result<Vec<String>> {
    use anyhow::Context;
    let text =
        std::fs::read_to_string(model).with_context(|| format!("reading {}", model.display()))?;
    let (new, tables) = selfsense_config::edit::replace_tables(&text, fragment)
        .with_context(|| format!("putting the new sections into {}", model.display()))?;
    selfsense_config::parse_actuator(model, &new, &[]).with_context(|| {
        format!(
            "{} with the new sections does not load (left unchanged)",
            model.display()
        )
    })?;
    selfsense_config::edit::write_atomically(model, &new)?;
    Ok(tables)
}

/// Refuses a daemon config (`selfsensed --config`: it has `[daemon]`, `[backend]` or
/// `[[channel]]`) where an actuator model is expected (`flag`), naming the model files it
/// lists. Anything else, unreadable or not, is left to the model's loader to judge.
pub fn refuse_daemon_config(path: &Path, flag: &str) -> Result<()> {
    let Ok(text) =
        selfsense_config::read_regular_file(path, selfsense_config::MAX_CONFIG_FILE_BYTES)
    else {
        return Ok(());
    };
    let Ok(t) = text.parse::<toml::Table>() else {
        return Ok(());
    };
    if !["daemon", "backend", "channel"]
        .iter()
        .any(|k| t.contains_key(*k))
    {
        return Ok(());
    }
    let dir = path.parent().unwrap_or(Path::new(""));
    let models: Vec<String> = t
        .get("channel")
        .and_then(toml::Value::as_array)
        .map(|chs| {
            chs.iter()
                .filter_map(|c| c.get("model").and_then(toml::Value::as_str))
                .map(|m| dir.join(m).display().to_string())
                .collect()
        })
        .unwrap_or_default();
    let hint = match models.as_slice() {
        [] => String::new(),
        [one] => format!(": the model it names is {one}"),
        many => format!(": the models it names are {}", many.join(", ")),
    };
    bail!(
        "{}: this is a daemon config (selfsensed --config); {flag} takes an actuator model \
         (such as config/paper-actuator.toml){hint}",
        path.display()
    )
}
