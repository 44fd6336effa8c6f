//! Which header column carries which signal, and in which unit.
//!
//! A generic input names its columns with the unit in a suffix (`u_v`, `y_ext_um`) or in
//! brackets (`U [V]`, `y_ext (um)`); names are matched case-insensitively. Columns this module
//! does not know are ignored. [`ColumnMap`] (`--columns ROLE=HEADER[:UNIT]`) maps any header
//! to a role, and gives the unit of a header that has none.

use crate::ReplayError;

/// A signal the replay reads from a generic input.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Role {
    /// Time, seconds (`t_s`, `time [ms]`).
    Time,
    /// Tick number, unitless (needs a sample period when there is no time column).
    Tick,
    /// Channel number, unitless (selects the rows of one channel).
    Channel,
    /// Voltage on the piezo, held over the interval that ended at the row's sample.
    U,
    /// Charge-amplifier output sampled at the row's instant.
    Uo,
    /// Displacement reference (copied to the output, optional).
    YRef,
    /// Externally measured displacement (optional; fills `y_true_m`).
    YExt,
    /// Externally measured force (optional; fills `f_true_n`).
    FExt,
    /// Charge-amplifier reset relay closed (non-zero), unitless (optional).
    Reset,
}

/// What a role's unit measures.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Quantity {
    Time,
    Voltage,
    Length,
    Force,
    Count,
}

impl Role {
    /// Every role, in the order the reader keeps them.
    pub const ALL: [Role; 9] = [
        Role::Time,
        Role::Tick,
        Role::Channel,
        Role::U,
        Role::Uo,
        Role::YRef,
        Role::YExt,
        Role::FExt,
        Role::Reset,
    ];

    /// The role's name on the command line (`--columns u=...`).
    pub fn name(self) -> &'static str {
        match self {
            Role::Time => "t",
            Role::Tick => "tick",
            Role::Channel => "channel",
            Role::U => "u",
            Role::Uo => "uo",
            Role::YRef => "y_ref",
            Role::YExt => "y_ext",
            Role::FExt => "f_ext",
            Role::Reset => "reset",
        }
    }

    /// What it is, for messages.
    pub fn what(self) -> &'static str {
        match self {
            Role::Time => "the time",
            Role::Tick => "the tick number",
            Role::Channel => "the channel",
            Role::U => "the piezo voltage U",
            Role::Uo => "the charge-amplifier output U_o",
            Role::YRef => "the displacement reference",
            Role::YExt => "the external displacement sensor",
            Role::FExt => "the external force sensor",
            Role::Reset => "the reset relay state",
        }
    }

    /// The SI name the recording format uses (`u_v`), as an example in messages.
    pub fn si_name(self) -> &'static str {
        match self {
            Role::Time => "t_s",
            Role::Tick => "tick",
            Role::Channel => "channel",
            Role::U => "u_v",
            Role::Uo => "uo_v",
            Role::YRef => "y_ref_m",
            Role::YExt => "y_ext_m",
            Role::FExt => "f_ext_n",
            Role::Reset => "reset",
        }
    }

    fn quantity(self) -> Quantity {
        match self {
            Role::Time => Quantity::Time,
            Role::Tick | Role::Channel | Role::Reset => Quantity::Count,
            Role::U | Role::Uo => Quantity::Voltage,
            Role::YRef | Role::YExt => Quantity::Length,
            Role::FExt => Quantity::Force,
        }
    }

    /// Parses [`Role::name`].
    pub fn parse(s: &str) -> Option<Role> {
        Role::ALL.into_iter().find(|r| r.name() == s)
    }

    /// The header base names (lower case, without unit) recognised for this role.
    fn bases(self) -> &'static [&'static str] {
        match self {
            Role::Time => &["t", "time"],
            Role::Tick => &["tick"],
            Role::Channel => &["channel"],
            Role::U => &["u"],
            Role::Uo => &["uo", "u_o"],
            Role::YRef => &["y_ref"],
            Role::YExt => &["y_ext", "y_true"],
            Role::FExt => &["f_ext", "f_true"],
            Role::Reset => &["reset", "reset_relay"],
        }
    }

    fn example_units(self) -> &'static str {
        match self.quantity() {
            Quantity::Time => "s, ms, us",
            Quantity::Voltage => "V, mV, kV",
            Quantity::Length => "m, mm, um, nm",
            Quantity::Force => "N, mN, uN",
            Quantity::Count => "none",
        }
    }
}

/// The factor that converts `unit` (case-insensitive; `µ`/`μ` read as `u`) to SI for `q`.
fn unit_scale(q: Quantity, unit: &str) -> Option<f64> {
    let u = unit.trim().replace(['µ', 'μ'], "u").to_ascii_lowercase();
    let s = match (q, u.as_str()) {
        (Quantity::Time, "s") => 1.0,
        (Quantity::Time, "ms") => 1e-3,
        (Quantity::Time, "us") => 1e-6,
        (Quantity::Time, "ns") => 1e-9,
        (Quantity::Voltage, "v") => 1.0,
        (Quantity::Voltage, "mv") => 1e-3,
        (Quantity::Voltage, "kv") => 1e3,
        (Quantity::Length, "m") => 1.0,
        (Quantity::Length, "mm") => 1e-3,
        (Quantity::Length, "um") => 1e-6,
        (Quantity::Length, "nm") => 1e-9,
        (Quantity::Force, "n") => 1.0,
        (Quantity::Force, "mn") => 1e-3,
        (Quantity::Force, "un") => 1e-6,
        _ => return None,
    };
    Some(s)
}

fn is_any_unit(unit: &str) -> bool {
    [
        Quantity::Time,
        Quantity::Voltage,
        Quantity::Length,
        Quantity::Force,
    ]
    .into_iter()
    .any(|q| unit_scale(q, unit).is_some())
}

/// Splits a header cell into a lower-case base name and its unit: `U [V]` -> (`u`, `V`),
/// `y_ext (um)` -> (`y_ext`, `um`), `u_v` -> (`u`, `v`), `tick` -> (`tick`, none).
pub fn split_header(h: &str) -> (String, Option<String>) {
    let h = h.trim();
    for (open, close) in [('[', ']'), ('(', ')')] {
        if let Some(inner) = h.strip_suffix(close) {
            if let Some((base, unit)) = inner.rsplit_once(open) {
                return (
                    base.trim().to_ascii_lowercase(),
                    Some(unit.trim().to_owned()),
                );
            }
        }
    }
    if let Some((base, unit)) = h.rsplit_once('_') {
        if is_any_unit(unit) {
            return (base.trim().to_ascii_lowercase(), Some(unit.to_owned()));
        }
    }
    (h.to_ascii_lowercase(), None)
}

/// `--columns ROLE=HEADER[:UNIT]` entries: which header carries a role, and optionally its unit.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ColumnMap {
    entries: Vec<(Role, String, Option<String>)>,
}

impl ColumnMap {
    /// No mapping: every role is found by its name.
    pub fn new() -> Self {
        Self::default()
    }

    /// Parses `ROLE=HEADER` or `ROLE=HEADER:UNIT` (e.g. `y_ext=y [um]`, `y_ext=laser:um`).
    pub fn add(&mut self, text: &str) -> Result<(), ReplayError> {
        let bad = |message: String| ReplayError::Option {
            option: "--columns",
            message: format!("`{text}`: {message}"),
        };
        let (role, header) = text.split_once('=').ok_or_else(|| {
            bad("expected ROLE=HEADER[:UNIT], e.g. `y_ext=y [um]` or `u=CH1:V`".into())
        })?;
        let role = Role::parse(role.trim()).ok_or_else(|| {
            bad(format!(
                "unknown role `{}`: use one of {}",
                role.trim(),
                Role::ALL.map(Role::name).join(", ")
            ))
        })?;
        let (header, unit) = match header.rsplit_once(':') {
            Some((h, u)) if role.quantity() != Quantity::Count => {
                if unit_scale(role.quantity(), u).is_none() {
                    return Err(bad(format!(
                        "`{u}` is not a unit of {} (use {})",
                        role.what(),
                        role.example_units()
                    )));
                }
                (h.trim().to_owned(), Some(u.trim().to_owned()))
            }
            _ => (header.trim().to_owned(), None),
        };
        if header.is_empty() {
            return Err(bad("empty header name".into()));
        }
        if self.entries.iter().any(|(r, _, _)| *r == role) {
            return Err(bad(format!("role `{}` is mapped twice", role.name())));
        }
        self.entries.push((role, header, unit));
        Ok(())
    }

    /// Whether nothing is mapped.
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }
}

/// One resolved column: which header, and the factor to SI.
#[derive(Debug, Clone, PartialEq)]
pub struct Resolved {
    /// The role.
    pub role: Role,
    /// The header cell, verbatim (as the CSV reader matches it).
    pub header: String,
    /// Multiply the cells by this to get SI.
    pub scale: f64,
}

/// Assigns roles to the header's columns (explicit mapping first, then by name) and checks
/// units. Errors name the column (line 1).
pub fn resolve(
    path: &str,
    header: &[String],
    map: &ColumnMap,
) -> Result<Vec<Resolved>, ReplayError> {
    let err = |column: &str, message: String| ReplayError::input(path, 1, column, message);
    let mut out: Vec<Resolved> = Vec::new();
    let mut claimed: Vec<&str> = Vec::new();
    for (role, h, unit) in &map.entries {
        let Some(found) = header.iter().find(|c| c.trim() == h.as_str()) else {
            return Err(ReplayError::Option {
                option: "--columns",
                message: format!(
                    "`{}={h}`: no column named `{h}` in {path} (its columns: {})",
                    role.name(),
                    header.join(", ")
                ),
            });
        };
        let scale = match unit {
            Some(u) => unit_scale(role.quantity(), u).unwrap_or(1.0),
            None => unit_of(*role, found, &err)?,
        };
        claimed.push(found);
        out.push(Resolved {
            role: *role,
            header: found.clone(),
            scale,
        });
    }
    for role in Role::ALL {
        if out.iter().any(|r| r.role == role) {
            continue;
        }
        let mut hit: Option<&String> = None;
        for h in header {
            if claimed.contains(&h.as_str()) {
                continue;
            }
            let (base, _) = split_header(h);
            if role.bases().contains(&base.as_str()) {
                if let Some(first) = hit {
                    return Err(err(
                        h,
                        format!(
                            "both '{first}' and '{h}' give {}: keep one, or choose with --columns {}=NAME",
                            role.what(),
                            role.name()
                        ),
                    ));
                }
                hit = Some(h);
            }
        }
        if let Some(h) = hit {
            let scale = unit_of(role, h, &err)?;
            out.push(Resolved {
                role,
                header: h.clone(),
                scale,
            });
        }
    }
    for role in [Role::U, Role::Uo] {
        if !out.iter().any(|r| r.role == role) {
            return Err(err(
                role.si_name(),
                format!(
                    "missing column for {}: name it '{}' (or '{} [V]'), or map one with --columns {}=NAME (columns found: {})",
                    role.what(),
                    role.si_name(),
                    if role == Role::U { "U" } else { "Uo" },
                    role.name(),
                    header.join(", ")
                ),
            ));
        }
    }
    Ok(out)
}

fn unit_of(
    role: Role,
    header: &str,
    err: &dyn Fn(&str, String) -> ReplayError,
) -> Result<f64, ReplayError> {
    let (_, unit) = split_header(header);
    if role.quantity() == Quantity::Count {
        return match unit {
            None => Ok(1.0),
            Some(u) => Err(err(
                header,
                format!("{} has no unit, found '{u}'", role.what()),
            )),
        };
    }
    match unit {
        None => Err(err(
            header,
            format!(
                "{} needs a unit in its header: name it '{}' or '{} [unit]' ({}), or give it with --columns {}={header}:UNIT",
                role.what(),
                role.si_name(),
                header.trim(),
                role.example_units(),
                role.name()
            ),
        )),
        Some(u) => unit_scale(role.quantity(), &u).ok_or_else(|| {
            err(
                header,
                format!(
                    "'{u}' is not a unit of {} (use {})",
                    role.what(),
                    role.example_units()
                ),
            )
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn h(cols: &[&str]) -> Vec<String> {
        cols.iter().map(|s| (*s).to_owned()).collect()
    }

    fn scale(r: &[Resolved], role: Role) -> Option<(String, f64)> {
        r.iter()
            .find(|x| x.role == role)
            .map(|x| (x.header.clone(), x.scale))
    }

    #[test]
    fn headers_split_into_base_and_unit() {
        assert_eq!(split_header("U [V]"), ("u".into(), Some("V".into())));
        assert_eq!(
            split_header("y_ext (um)"),
            ("y_ext".into(), Some("um".into()))
        );
        assert_eq!(split_header("uo_v"), ("uo".into(), Some("v".into())));
        assert_eq!(
            split_header("y_true_m"),
            ("y_true".into(), Some("m".into()))
        );
        assert_eq!(split_header("tick"), ("tick".into(), None));
        assert_eq!(split_header("u_o"), ("u_o".into(), None));
        assert_eq!(split_header("t [µs]"), ("t".into(), Some("µs".into())));
    }

    #[test]
    fn suffix_and_bracket_units_convert_to_si() {
        let r = resolve(
            "x",
            &h(&[
                "t [ms]",
                "U [V]",
                "Uo [mV]",
                "y_ext_um",
                "f_ext (mN)",
                "other",
            ]),
            &ColumnMap::new(),
        )
        .unwrap();
        assert_eq!(scale(&r, Role::Time), Some(("t [ms]".into(), 1e-3)));
        assert_eq!(scale(&r, Role::U), Some(("U [V]".into(), 1.0)));
        assert_eq!(scale(&r, Role::Uo), Some(("Uo [mV]".into(), 1e-3)));
        assert_eq!(scale(&r, Role::YExt), Some(("y_ext_um".into(), 1e-6)));
        assert_eq!(scale(&r, Role::FExt), Some(("f_ext (mN)".into(), 1e-3)));
        assert_eq!(scale(&r, Role::Tick), None);
    }

    #[test]
    fn a_required_header_without_units_is_an_error_naming_it() {
        let e = resolve("in.csv", &h(&["t_s", "u", "uo_v"]), &ColumnMap::new()).unwrap_err();
        let m = e.to_string();
        assert!(m.contains("in.csv: line 1, column 'u'"), "{m}");
        assert!(m.contains("needs a unit"), "{m}");
        let e = resolve("in.csv", &h(&["t_s", "u [um]", "uo_v"]), &ColumnMap::new()).unwrap_err();
        assert!(
            e.to_string()
                .contains("'um' is not a unit of the piezo voltage U"),
            "{e}"
        );
    }

    #[test]
    fn missing_and_ambiguous_columns_are_named() {
        let e = resolve("in.csv", &h(&["t_s", "u_v"]), &ColumnMap::new()).unwrap_err();
        assert!(
            e.to_string()
                .contains("missing column for the charge-amplifier output"),
            "{e}"
        );
        let e = resolve(
            "in.csv",
            &h(&["t_s", "u_v", "U [mV]", "uo_v"]),
            &ColumnMap::new(),
        )
        .unwrap_err();
        assert!(e.to_string().contains("both 'u_v' and 'U [mV]'"), "{e}");
    }

    #[test]
    fn the_mapping_names_any_header_and_may_give_its_unit() {
        let mut m = ColumnMap::new();
        m.add("y_ext=laser:um").unwrap();
        m.add("u=CH1 [V]").unwrap();
        m.add("uo=CH2:mV").unwrap();
        let r = resolve("x", &h(&["time_s", "CH1 [V]", "CH2", "laser"]), &m).unwrap();
        assert_eq!(scale(&r, Role::YExt), Some(("laser".into(), 1e-6)));
        assert_eq!(scale(&r, Role::U), Some(("CH1 [V]".into(), 1.0)));
        assert_eq!(scale(&r, Role::Uo), Some(("CH2".into(), 1e-3)));
        assert_eq!(scale(&r, Role::Time), Some(("time_s".into(), 1.0)));
        assert!(ColumnMap::new().add("volts=CH1").is_err());
        assert!(ColumnMap::new().add("u=CH1:um").is_err());
        let mut m = ColumnMap::new();
        m.add("u=nope").unwrap();
        let e = resolve("x", &h(&["t_s", "u_v", "uo_v"]), &m).unwrap_err();
        assert!(e.to_string().contains("no column named `nope`"), "{e}");
    }
}
