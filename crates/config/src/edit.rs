//! Writing tables into a model file without hand edits: [`replace_tables`] puts every
//! top-level table of a fragment (what `selfsense synth` or `identify` writes) in place of the
//! same table of a model file, keeping everything else of the file as it was, comments
//! included (toml_edit's format-preserving document). [`write_atomically`] then replaces the
//! file so that a crash leaves the old file or the new one, never a mix.

use std::io::Write;
use std::path::Path;

use toml_edit::{DocumentMut, Item};

/// Why tables could not be written into a model file.
#[derive(Debug, thiserror::Error)]
pub enum EditError {
    /// The model file or the fragment is not TOML.
    #[error("{what} is not valid TOML: {message}")]
    Parse {
        /// `the model file` or `the fragment`.
        what: &'static str,
        /// The parser's message, with line and column.
        message: String,
    },
    /// The fragment has a top-level key that is not a table.
    #[error("the fragment's top-level `{0}` is not a table: only whole tables are written")]
    NotATable(String),
    /// Writing failed.
    #[error("writing {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
}

/// `model` with each top-level table of `fragment` in place of the same table (appended when
/// the model has none), the fragment's comments with it; every other line of `model` kept.
/// A fragment table that only holds sub-tables (`[charge_amp.transfer]` alone makes
/// `charge_amp` implicit) replaces those sub-tables, not the model's whole table: the
/// model's `[charge_amp]` keys stay. Returns the new text and the names of the tables
/// written (dotted for sub-tables).
pub fn replace_tables(model: &str, fragment: &str) -> Result<(String, Vec<String>), EditError> {
    let mut doc: DocumentMut =
        model
            .parse()
            .map_err(|e: toml_edit::TomlError| EditError::Parse {
                what: "the model file",
                message: e.to_string(),
            })?;
    let frag: DocumentMut =
        fragment
            .parse()
            .map_err(|e: toml_edit::TomlError| EditError::Parse {
                what: "the fragment",
                message: e.to_string(),
            })?;
    // Where a new table goes when the model has none: after every table there is.
    let last = doc
        .iter()
        .filter_map(|(_, i)| i.as_table()?.position())
        .max()
        .map_or(0, |p| p + 1);
    let mut written = Vec::new();
    for (key, item) in frag.iter() {
        let Item::Table(table) = item else {
            return Err(EditError::NotATable(key.to_string()));
        };
        put_table(doc.as_table_mut(), key, table, last, key, &mut written);
    }
    Ok((doc.to_string(), written))
}

/// Puts `table` under `key` of `into` (see [`replace_tables`]); `name` is its dotted name.
fn put_table(
    into: &mut toml_edit::Table,
    key: &str,
    table: &toml_edit::Table,
    last: usize,
    name: &str,
    written: &mut Vec<String>,
) {
    if table.is_implicit() {
        if let Some(old) = into.get_mut(key).and_then(Item::as_table_mut) {
            for (k, sub) in table.iter() {
                if let Item::Table(sub) = sub {
                    put_table(old, k, sub, last, &format!("{name}.{k}"), written);
                }
            }
            return;
        }
    }
    let mut table = table.clone();
    // Where the old table stood (toml_edit orders tables by position); a new one last.
    let old = into.get(key).and_then(Item::as_table);
    // A blank line before the table stays a blank line before its replacement.
    if let (Some(old), Some(prefix)) = (old, table.decor().prefix().and_then(|p| p.as_str())) {
        let blank = old
            .decor()
            .prefix()
            .and_then(|p| p.as_str())
            .is_some_and(|p| p.starts_with('\n'));
        if blank && !prefix.starts_with('\n') {
            let p = format!("\n{prefix}");
            table.decor_mut().set_prefix(p);
        }
    }
    let position = match old {
        Some(old) => old.position(),
        None => Some(last),
    };
    if let Some(p) = position {
        table.set_position(p);
    }
    into.insert(key, Item::Table(table));
    written.push(name.to_string());
}

/// Replaces `path` with `text`: a temporary file in the same directory, fsynced, renamed
/// over it.
pub fn write_atomically(path: &Path, text: &str) -> Result<(), EditError> {
    let io = |source| EditError::Io {
        path: path.display().to_string(),
        source,
    };
    let dir = path
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = dir.join(format!(".{name}.tmp-{}", std::process::id()));
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(text.as_bytes())?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result.map_err(io)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_table_is_replaced_in_place_and_the_comments_stay() {
        let model = "# my actuator\n[piezo]\nd_p_um_per_v = 0.25 # measured\n\n\
                     [controller]\nkind = \"pid\"\nkp = 1.0\n\n# limits below\n[limits]\nu_max_v = 150.0\n";
        let frag =
            "# from synth\n[controller]\nkind = \"hinf\"\ngain_v_per_um = 2.0\n\n[new]\nx = 1\n";
        let (out, written) = replace_tables(model, frag).unwrap();
        assert_eq!(written, ["controller", "new"]);
        // A table the model lacks goes last.
        assert!(
            out.find("[new]").unwrap() > out.find("[limits]").unwrap(),
            "{out}"
        );
        assert!(out.contains("# my actuator") && out.contains("# measured"));
        assert!(out.contains("# limits below") && out.contains("# from synth"));
        assert!(
            out.contains("kind = \"hinf\"") && !out.contains("kp = 1.0"),
            "{out}"
        );
        // The order of the tables is kept: controller still before limits.
        assert!(out.find("[controller]").unwrap() < out.find("[limits]").unwrap());
        let v: toml::Table = toml::from_str(&out).unwrap();
        assert_eq!(v["controller"]["gain_v_per_um"].as_float(), Some(2.0));
        assert_eq!(v["piezo"]["d_p_um_per_v"].as_float(), Some(0.25));
    }

    /// identify's fragment with the charge amplifier's transfer but not its values (no
    /// hold record): `[charge_amp.transfer]` alone. The model's `[charge_amp]` values stay
    /// (before, the whole table was replaced and the model no longer loaded: "missing field
    /// `c_feedback_f`").
    #[test]
    fn a_sub_table_alone_replaces_the_sub_table_only() {
        let model = "[charge_amp]\nc_feedback_f = 47e-9 # the card's\n\n\
                     [charge_amp.transfer]\ngain = 1.0\n\n[hysteresis]\nw = 1\n";
        let frag = "[charge_amp.transfer]\n# fitted\ngain = 2.0\n";
        let (new, tables) = replace_tables(model, frag).unwrap();
        assert_eq!(tables, ["charge_amp.transfer"]);
        let v: toml::Table = new.parse().unwrap();
        assert_eq!(v["charge_amp"]["c_feedback_f"].as_float(), Some(47e-9));
        assert_eq!(v["charge_amp"]["transfer"]["gain"].as_float(), Some(2.0));
        assert!(
            new.contains("# the card's") && new.contains("# fitted"),
            "{new}"
        );
        // A sub-table the model lacks is added; a table with values of its own replaces.
        let (new, _) = replace_tables(model, "[charge_amp.extra]\nx = 1\n").unwrap();
        let v: toml::Table = new.parse().unwrap();
        assert_eq!(v["charge_amp"]["c_feedback_f"].as_float(), Some(47e-9));
        assert_eq!(v["charge_amp"]["extra"]["x"].as_integer(), Some(1));
        let (new, _) = replace_tables(model, "[charge_amp]\nrail_v = 10.0\n").unwrap();
        let v: toml::Table = new.parse().unwrap();
        assert!(v["charge_amp"].get("c_feedback_f").is_none(), "{new}");
    }

    #[test]
    fn bad_input_says_which() {
        let e = replace_tables("[a\n", "[b]\n").unwrap_err();
        assert!(
            e.to_string()
                .starts_with("the model file is not valid TOML"),
            "{e}"
        );
        let e = replace_tables("[a]\n", "x = 1\n").unwrap_err();
        assert!(e.to_string().contains("`x` is not a table"), "{e}");
    }
}
