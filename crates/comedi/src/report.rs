//! What a card offers, as `selfsense probe` prints it, with a suggested config section.

use std::fmt::{self, Display, Write as _};
use std::path::PathBuf;

use selfsense_comedi_sys as sys;

/// The type of a subdevice (`COMEDI_SUBD_*`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SubdeviceKind {
    /// Unused.
    Unused,
    /// Analog input.
    Ai,
    /// Analog output.
    Ao,
    /// Digital input.
    Di,
    /// Digital output.
    Do,
    /// Digital input/output.
    Dio,
    /// Counter.
    Counter,
    /// Timer.
    Timer,
    /// Memory, EEPROM, DPRAM.
    Memory,
    /// Calibration DACs.
    Calib,
    /// Processor, DSP.
    Proc,
    /// Serial I/O.
    Serial,
    /// Pulse-width modulation.
    Pwm,
    /// A type this build does not know.
    Other(u32),
}

impl SubdeviceKind {
    /// From `comedi_get_subdevice_type`'s code.
    pub fn from_code(code: u32) -> Self {
        match code {
            sys::COMEDI_SUBD_UNUSED => Self::Unused,
            sys::COMEDI_SUBD_AI => Self::Ai,
            sys::COMEDI_SUBD_AO => Self::Ao,
            sys::COMEDI_SUBD_DI => Self::Di,
            sys::COMEDI_SUBD_DO => Self::Do,
            sys::COMEDI_SUBD_DIO => Self::Dio,
            sys::COMEDI_SUBD_COUNTER => Self::Counter,
            sys::COMEDI_SUBD_TIMER => Self::Timer,
            sys::COMEDI_SUBD_MEMORY => Self::Memory,
            sys::COMEDI_SUBD_CALIB => Self::Calib,
            sys::COMEDI_SUBD_PROC => Self::Proc,
            sys::COMEDI_SUBD_SERIAL => Self::Serial,
            sys::COMEDI_SUBD_PWM => Self::Pwm,
            other => Self::Other(other),
        }
    }

    /// The `COMEDI_SUBD_*` code.
    pub fn code(self) -> u32 {
        match self {
            Self::Unused => sys::COMEDI_SUBD_UNUSED,
            Self::Ai => sys::COMEDI_SUBD_AI,
            Self::Ao => sys::COMEDI_SUBD_AO,
            Self::Di => sys::COMEDI_SUBD_DI,
            Self::Do => sys::COMEDI_SUBD_DO,
            Self::Dio => sys::COMEDI_SUBD_DIO,
            Self::Counter => sys::COMEDI_SUBD_COUNTER,
            Self::Timer => sys::COMEDI_SUBD_TIMER,
            Self::Memory => sys::COMEDI_SUBD_MEMORY,
            Self::Calib => sys::COMEDI_SUBD_CALIB,
            Self::Proc => sys::COMEDI_SUBD_PROC,
            Self::Serial => sys::COMEDI_SUBD_SERIAL,
            Self::Pwm => sys::COMEDI_SUBD_PWM,
            Self::Other(c) => c,
        }
    }
}

impl Display for SubdeviceKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Unused => f.write_str("unused"),
            Self::Ai => f.write_str("AI"),
            Self::Ao => f.write_str("AO"),
            Self::Di => f.write_str("DI"),
            Self::Do => f.write_str("DO"),
            Self::Dio => f.write_str("DIO"),
            Self::Counter => f.write_str("counter"),
            Self::Timer => f.write_str("timer"),
            Self::Memory => f.write_str("memory"),
            Self::Calib => f.write_str("calib"),
            Self::Proc => f.write_str("proc"),
            Self::Serial => f.write_str("serial"),
            Self::Pwm => f.write_str("PWM"),
            Self::Other(c) => write!(f, "type {c}"),
        }
    }
}

/// The unit of a range (`UNIT_*`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RangeUnit {
    /// Volts.
    Volt,
    /// Milliamperes.
    MilliAmpere,
    /// No unit (digital, counters).
    None,
    /// An external reference (`RF_EXTERNAL`): min and max are fractions of it.
    External,
}

impl Display for RangeUnit {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::Volt => "V",
            Self::MilliAmpere => "mA",
            Self::None => "",
            Self::External => "x ext. ref.",
        })
    }
}

/// One entry of a channel's range table.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RangeInfo {
    /// Physical value at code 0.
    pub min: f64,
    /// Physical value at code maxdata.
    pub max: f64,
    /// Its unit.
    pub unit: RangeUnit,
}

impl RangeInfo {
    /// From a `comedi_range`.
    pub fn from_sys(r: &sys::comedi_range) -> Self {
        let unit = if r.unit & sys::RF_EXTERNAL != 0 {
            RangeUnit::External
        } else {
            match r.unit & 0xff {
                sys::UNIT_volt => RangeUnit::Volt,
                sys::UNIT_mA => RangeUnit::MilliAmpere,
                _ => RangeUnit::None,
            }
        };
        Self {
            min: r.min,
            max: r.max,
            unit,
        }
    }
}

impl Display for RangeInfo {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "[{}, {}] {}", self.min, self.max, self.unit)
    }
}

/// Lists ranges as `0: [-10, 10] V, 1: [-5, 5] V`.
pub(crate) fn list_ranges(ranges: &[RangeInfo]) -> String {
    let mut s = String::new();
    for (i, r) in ranges.iter().enumerate() {
        if i > 0 {
            s.push_str(", ");
        }
        let _ = write!(s, "{i}: {r}");
    }
    s
}

/// What one subdevice offers.
#[derive(Debug, Clone, PartialEq)]
pub struct SubdeviceInfo {
    /// Its index.
    pub index: u32,
    /// Its type.
    pub kind: SubdeviceKind,
    /// `SDF_*` flags.
    pub flags: u32,
    /// Number of channels.
    pub n_channels: u32,
    /// Largest code of channel 0.
    pub maxdata: u32,
    /// Whether maxdata differs between channels.
    pub maxdata_chan_specific: bool,
    /// Range table of channel 0.
    pub ranges: Vec<RangeInfo>,
    /// Whether the range table differs between channels.
    pub range_chan_specific: bool,
}

impl SubdeviceInfo {
    /// Whether the subdevice uses software calibration (`SDF_SOFT_CALIBRATED`).
    pub fn soft_calibrated(&self) -> bool {
        self.flags & sys::SDF_SOFT_CALIBRATED != 0
    }

    /// The analog references it accepts, by config name.
    pub fn arefs(&self) -> Vec<&'static str> {
        [
            (sys::SDF_GROUND, "ground"),
            (sys::SDF_COMMON, "common"),
            (sys::SDF_DIFF, "diff"),
            (sys::SDF_OTHER, "other"),
        ]
        .into_iter()
        .filter(|(bit, _)| self.flags & bit != 0)
        .map(|(_, n)| n)
        .collect()
    }
}

/// The calibration a card offers.
#[derive(Debug, Clone, PartialEq)]
pub enum CalibrationStatus {
    /// No subdevice is software calibrated: conversions use
    /// `comedi_get_hardcal_converter` (after `comedi_calibrate`, where the board has
    /// calibration DACs).
    Hardware {
        /// Whether the board has a calibration-DAC subdevice.
        has_caldacs: bool,
    },
    /// Some subdevices are software calibrated, and this file was parsed.
    SoftwareFile(PathBuf),
    /// Some subdevices are software calibrated, but no usable file: conversions fall back
    /// to the linear ranges until `comedi_soft_calibrate` writes one.
    SoftwareMissing {
        /// The path looked at (comedilib's default), if comedilib gave one.
        path: Option<PathBuf>,
    },
}

impl Display for CalibrationStatus {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Hardware { has_caldacs: true } => f.write_str(
                "hardware (calibration DACs: run comedi_calibrate; conversions via comedi_get_hardcal_converter)",
            ),
            Self::Hardware { has_caldacs: false } => {
                f.write_str("none needed or available (conversions via comedi_get_hardcal_converter)")
            }
            Self::SoftwareFile(p) => write!(f, "software, from {}", p.display()),
            Self::SoftwareMissing { path: Some(p) } => write!(
                f,
                "software, but {} is missing or unreadable: run comedi_soft_calibrate (linear ranges until then)",
                p.display()
            ),
            Self::SoftwareMissing { path: None } => f.write_str(
                "software, but comedilib gives no calibration path (linear ranges until comedi_soft_calibrate)",
            ),
        }
    }
}

/// What `selfsense probe` prints: the card's subdevices, channels, ranges and calibration,
/// and a suggested `[backend.comedi]` section.
#[derive(Debug, Clone, PartialEq)]
pub struct ProbeReport {
    /// The device node.
    pub device: PathBuf,
    /// Driver name.
    pub driver: String,
    /// Board name.
    pub board: String,
    /// The Comedi kernel version code.
    pub version_code: u32,
    /// Every subdevice, in index order.
    pub subdevices: Vec<SubdeviceInfo>,
    /// Calibration status.
    pub calibration: CalibrationStatus,
}

impl ProbeReport {
    fn first(&self, kinds: &[SubdeviceKind]) -> Option<&SubdeviceInfo> {
        kinds.iter().find_map(|k| {
            self.subdevices
                .iter()
                .find(|s| s.kind == *k && s.n_channels > 0)
        })
    }

    /// A `[backend.comedi]` section for one actuator on channel 0 of the first AI and AO
    /// subdevices (and the first digital output line, if any), with the widest bipolar
    /// voltage ranges. The HV gain assumes the paper's amplifier (+/-200 V at full scale).
    pub fn suggested_config(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(s, "[backend.comedi]");
        let _ = writeln!(s, "device = \"{}\"", self.device.display());
        let _ = writeln!(
            s,
            "io_error_limit = {}",
            crate::config::DEFAULT_IO_ERROR_LIMIT
        );
        let _ = writeln!(s);
        let _ = writeln!(s, "[[backend.comedi.channel]]");
        let ai = self.first(&[SubdeviceKind::Ai]);
        let ao = self.first(&[SubdeviceKind::Ao]);
        let widest = |sd: &SubdeviceInfo| {
            sd.ranges
                .iter()
                .enumerate()
                .filter(|(_, r)| r.unit == RangeUnit::Volt && r.min < 0.0)
                .max_by(|a, b| (a.1.max - a.1.min).total_cmp(&(b.1.max - b.1.min)))
                .or_else(|| sd.ranges.iter().enumerate().next())
                .map(|(i, r)| (i, *r))
        };
        let ao_range = ao.and_then(widest);
        let gain = match ao_range {
            Some((_, r)) if r.max > 0.0 => 200.0 / r.max,
            _ => 20.0,
        };
        let _ = writeln!(
            s,
            "hv_gain_v_per_v = {gain:?}    # volts at the piezo per volt out of the card: set your amplifier's"
        );
        let _ = writeln!(
            s,
            "uo_sign = 1.0               # -1 if the path to the card inverts U_o"
        );
        let _ = writeln!(s, "uo_offset_v = 0.0           # card volts when U_o = 0");
        for (name, sd) in [("ai", ai), ("ao", ao)] {
            match sd {
                Some(sd) => {
                    let (ri, r) = widest(sd).map_or((0, None), |(i, r)| (i, Some(r)));
                    let aref = sd.arefs().first().copied().unwrap_or("ground");
                    let _ = writeln!(
                        s,
                        "{name} = {{ subdevice = {}, channel = 0, range = {ri}, aref = \"{aref}\" }}    # {}",
                        sd.index,
                        r.map_or_else(|| "no range".to_owned(), |r| r.to_string())
                    );
                }
                None => {
                    let _ = writeln!(
                        s,
                        "# {name} = ...    # this card has no {} subdevice",
                        name.to_uppercase()
                    );
                }
            }
        }
        match self.first(&[SubdeviceKind::Dio, SubdeviceKind::Do]) {
            Some(sd) => {
                let _ = writeln!(
                    s,
                    "# reset_do = {{ subdevice = {}, channel = 0 }}    # the charge amplifier's reset relay, if wired",
                    sd.index
                );
            }
            None => {
                let _ = writeln!(s, "# no digital output: no reset relay line on this card");
            }
        }
        s
    }
}

impl Display for ProbeReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "{}: driver {}, board {}, comedi {}.{}.{}, {} subdevices",
            self.device.display(),
            self.driver,
            self.board,
            self.version_code >> 16,
            (self.version_code >> 8) & 0xff,
            self.version_code & 0xff,
            self.subdevices.len()
        )?;
        for sd in &self.subdevices {
            write!(f, "  subdevice {}: {}", sd.index, sd.kind)?;
            if sd.kind == SubdeviceKind::Unused {
                writeln!(f)?;
                continue;
            }
            write!(
                f,
                ", {} channels, maxdata {}{}",
                sd.n_channels,
                sd.maxdata,
                if sd.maxdata_chan_specific {
                    " (channel 0; differs per channel)"
                } else {
                    ""
                }
            )?;
            let arefs = sd.arefs();
            if !arefs.is_empty() {
                write!(f, ", aref {}", arefs.join("/"))?;
            }
            if sd.soft_calibrated() {
                write!(f, ", software calibrated")?;
            }
            writeln!(f)?;
            if !sd.ranges.is_empty() {
                writeln!(
                    f,
                    "    ranges{}: {}",
                    if sd.range_chan_specific {
                        " (channel 0; differ per channel)"
                    } else {
                        ""
                    },
                    list_ranges(&sd.ranges)
                )?;
            }
        }
        writeln!(f, "  calibration: {}", self.calibration)?;
        writeln!(f)?;
        writeln!(f, "Suggested config section:")?;
        writeln!(f)?;
        f.write_str(&self.suggested_config())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ComediConfig;

    /// comedi_test's layout: AI and AO subdevices of 8 channels, maxdata 65535, ranges
    /// +/-10 V and +/-5 V (what the driver reports; docs/comedi.md has the VM test).
    fn comedi_test_like() -> ProbeReport {
        let ranges = vec![
            RangeInfo {
                min: -10.0,
                max: 10.0,
                unit: RangeUnit::Volt,
            },
            RangeInfo {
                min: -5.0,
                max: 5.0,
                unit: RangeUnit::Volt,
            },
        ];
        let sd = |index, kind| SubdeviceInfo {
            index,
            kind,
            flags: sys::SDF_GROUND | sys::SDF_DIFF,
            n_channels: 8,
            maxdata: 65535,
            maxdata_chan_specific: false,
            ranges: ranges.clone(),
            range_chan_specific: false,
        };
        ProbeReport {
            device: "/dev/comedi0".into(),
            driver: "comedi_test".into(),
            board: "comedi_test".into(),
            version_code: 0x00_07_4c,
            subdevices: vec![sd(0, SubdeviceKind::Ai), sd(1, SubdeviceKind::Ao)],
            calibration: CalibrationStatus::Hardware { has_caldacs: false },
        }
    }

    #[test]
    fn suggested_config_is_a_valid_section() {
        let report = comedi_test_like();
        let text = report.suggested_config();
        #[derive(serde::Deserialize)]
        struct Root {
            backend: Backend,
        }
        #[derive(serde::Deserialize)]
        struct Backend {
            comedi: ComediConfig,
        }
        let root: Root = toml::from_str(&text).unwrap_or_else(|e| panic!("{e}\n{text}"));
        let c = root.backend.comedi;
        c.validate().expect("valid");
        assert_eq!(c.channel.len(), 1);
        assert_eq!(c.channel[0].ai.subdevice, Some(0));
        assert_eq!(c.channel[0].ao.subdevice, Some(1));
        // The widest bipolar range is index 0 ([-10, 10] V), so +/-200 V needs a gain of 20.
        assert_eq!(c.channel[0].ao.range, crate::RangeSpec::Index(0));
        assert_eq!(c.channel[0].hv_gain_v_per_v, 20.0);
        assert!(text.contains("no digital output"), "{text}");
    }

    #[test]
    fn display_lists_subdevices_and_ranges() {
        let text = comedi_test_like().to_string();
        assert!(text.contains("subdevice 0: AI, 8 channels, maxdata 65535, aref ground/diff"));
        assert!(
            text.contains("ranges: 0: [-10, 10] V, 1: [-5, 5] V"),
            "{text}"
        );
        assert!(text.contains("comedi 0.7.76"), "{text}");
        assert!(text.contains("[[backend.comedi.channel]]"));
    }

    #[test]
    fn kinds_round_trip_through_their_codes() {
        for code in 0..=13 {
            assert_eq!(SubdeviceKind::from_code(code).code(), code);
        }
        assert_eq!(SubdeviceKind::from_code(1), SubdeviceKind::Ai);
        assert_eq!(SubdeviceKind::from_code(5), SubdeviceKind::Dio);
    }
}
