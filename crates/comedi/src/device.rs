//! The real backend over comedilib (feature `hardware`).

use std::ffi::{c_int, CStr, CString};
use std::os::unix::ffi::OsStrExt;
use std::os::unix::fs::{FileTypeExt, MetadataExt};
use std::path::{Path, PathBuf};
use std::ptr::NonNull;

use selfsense_comedi_sys as sys;
use selfsense_hal::{Daq, ErrorType, Inputs, Outputs, MAX_CHANNELS};

use crate::config::{full_key, AnalogConfig, ComediConfig, ConfigError, RangeSpec};
use crate::convert::{CalibrationSource, ChannelScaling, Conversion, LinearRange, Polynomial};
use crate::error::{ComediError, ErrorCounter, OpenError};
use crate::insn::{InsnPlan, Slot};
use crate::report::{
    list_ranges, CalibrationStatus, ProbeReport, RangeInfo, SubdeviceInfo, SubdeviceKind,
};
use crate::tick::{build_plans, fill_outputs, read_inputs, Relay};

fn comedi_message() -> String {
    // SAFETY: comedi_errno reads comedilib's error state; comedi_strerror returns a pointer
    // to a static string (or NULL for unknown codes), never freed.
    unsafe {
        let e = sys::comedi_errno();
        let p = sys::comedi_strerror(e);
        if p.is_null() {
            format!("comedilib error {e}")
        } else {
            format!("{} (error {e})", CStr::from_ptr(p).to_string_lossy())
        }
    }
}

/// Lists `/dev/comedi*` for an error message.
fn present_devices() -> String {
    let mut found: Vec<String> = std::fs::read_dir("/dev")
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            (name.starts_with("comedi") && !name.contains('_')).then(|| format!("/dev/{name}"))
        })
        .collect();
    found.sort();
    if found.is_empty() {
        "no /dev/comedi* exists: load the board's driver (or `modprobe comedi`)".to_owned()
    } else {
        format!("present: {}", found.join(", "))
    }
}

fn mode_string(path: &Path) -> String {
    match std::fs::metadata(path) {
        Ok(m) => format!(
            "mode {:o}, owner uid {}, group gid {}",
            m.mode() & 0o7777,
            m.uid(),
            m.gid()
        ),
        Err(e) => e.to_string(),
    }
}

/// A comedilib device handle with safe accessors, for diagnostics, tests and the probe.
/// Unlike [`ComediDaq`], opening it writes nothing.
#[derive(Debug)]
pub struct RawDevice {
    dev: NonNull<sys::comedi_t>,
    path: PathBuf,
}

// SAFETY: a comedi_t is a file descriptor and comedilib's cached device description; it has
// no thread affinity, and every use goes through `&self`/`&mut self` of its single owner.
unsafe impl Send for RawDevice {}

impl RawDevice {
    /// Opens `path`; `key` is the config key that named it, for the error messages.
    pub fn open(path: &Path, key: &str) -> Result<Self, OpenError> {
        let meta = match std::fs::metadata(path) {
            Ok(m) => m,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                return Err(OpenError::DeviceMissing {
                    key: key.to_owned(),
                    path: path.to_owned(),
                    present: present_devices(),
                })
            }
            Err(e) => {
                return Err(OpenError::Comedi {
                    call: "stat",
                    path: path.to_owned(),
                    detail: e.to_string(),
                })
            }
        };
        if !meta.file_type().is_char_device() {
            return Err(ConfigError {
                key: key.to_owned(),
                message: format!("{} is not a character device", path.display()),
            }
            .into());
        }
        // Try the open ourselves first: std gives the errno without comedilib's logging.
        if let Err(e) = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .open(path)
        {
            return Err(if e.kind() == std::io::ErrorKind::PermissionDenied {
                OpenError::PermissionDenied {
                    key: key.to_owned(),
                    path: path.to_owned(),
                    mode: mode_string(path),
                }
            } else {
                OpenError::Comedi {
                    call: "open",
                    path: path.to_owned(),
                    detail: e.to_string(),
                }
            });
        }
        let cpath = CString::new(path.as_os_str().as_bytes()).map_err(|_| ConfigError {
            key: key.to_owned(),
            message: "contains a NUL byte".to_owned(),
        })?;
        // SAFETY: cpath is a valid NUL-terminated string for the duration of the call.
        let dev = unsafe { sys::comedi_open(cpath.as_ptr()) };
        match NonNull::new(dev) {
            Some(dev) => Ok(Self {
                dev,
                path: path.to_owned(),
            }),
            None => Err(OpenError::NotAttached {
                key: key.to_owned(),
                path: path.to_owned(),
                detail: comedi_message(),
            }),
        }
    }

    fn raw(&self) -> *mut sys::comedi_t {
        self.dev.as_ptr()
    }

    /// The device node.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn string(p: *const std::os::raw::c_char) -> String {
        if p.is_null() {
            String::new()
        } else {
            // SAFETY: comedilib returns pointers to NUL-terminated strings it owns, valid
            // while the device is open; we copy at once.
            unsafe { CStr::from_ptr(p) }.to_string_lossy().into_owned()
        }
    }

    /// The driver's name.
    pub fn driver_name(&self) -> String {
        // SAFETY: valid open handle.
        Self::string(unsafe { sys::comedi_get_driver_name(self.raw()) })
    }

    /// The board's name.
    pub fn board_name(&self) -> String {
        // SAFETY: valid open handle.
        Self::string(unsafe { sys::comedi_get_board_name(self.raw()) })
    }

    /// The Comedi kernel version code.
    pub fn version_code(&self) -> u32 {
        // SAFETY: valid open handle.
        unsafe { sys::comedi_get_version_code(self.raw()) }.max(0) as u32
    }

    /// Number of subdevices.
    pub fn n_subdevices(&self) -> u32 {
        // SAFETY: valid open handle.
        unsafe { sys::comedi_get_n_subdevices(self.raw()) }.max(0) as u32
    }

    /// The type of subdevice `s`, or `None` if it does not exist.
    pub fn subdevice_kind(&self, s: u32) -> Option<SubdeviceKind> {
        if s >= self.n_subdevices() {
            return None;
        }
        // SAFETY: valid open handle; comedilib checks the index.
        let t = unsafe { sys::comedi_get_subdevice_type(self.raw(), s) };
        (t >= 0).then(|| SubdeviceKind::from_code(t as u32))
    }

    /// `SDF_*` flags of subdevice `s` (0 if it does not exist).
    pub fn flags(&self, s: u32) -> u32 {
        // SAFETY: valid open handle; comedilib checks the index.
        let f = unsafe { sys::comedi_get_subdevice_flags(self.raw(), s) };
        if f < 0 {
            0
        } else {
            f as u32
        }
    }

    /// Number of channels of subdevice `s` (0 if it does not exist).
    pub fn n_channels(&self, s: u32) -> u32 {
        // SAFETY: valid open handle; comedilib checks the index.
        unsafe { sys::comedi_get_n_channels(self.raw(), s) }.max(0) as u32
    }

    /// Largest code of a channel (0 if it does not exist).
    pub fn maxdata(&self, s: u32, c: u32) -> u32 {
        // SAFETY: valid open handle; comedilib checks the indices.
        unsafe { sys::comedi_get_maxdata(self.raw(), s, c) }
    }

    /// Number of ranges of a channel (0 if it does not exist).
    pub fn n_ranges(&self, s: u32, c: u32) -> u32 {
        // SAFETY: valid open handle; comedilib checks the indices.
        unsafe { sys::comedi_get_n_ranges(self.raw(), s, c) }.max(0) as u32
    }

    /// Range `r` of a channel.
    pub fn range(&self, s: u32, c: u32, r: u32) -> Option<RangeInfo> {
        // SAFETY: valid open handle; comedilib checks the indices and returns NULL or a
        // pointer into its cached range table, valid while the device is open.
        let p = unsafe { sys::comedi_get_range(self.raw(), s, c, r) };
        // SAFETY: non-null pointers from comedi_get_range point to a valid comedi_range.
        (!p.is_null()).then(|| RangeInfo::from_sys(unsafe { &*p }))
    }

    /// Every range of a channel.
    pub fn ranges(&self, s: u32, c: u32) -> Vec<RangeInfo> {
        (0..self.n_ranges(s, c))
            .filter_map(|r| self.range(s, c, r))
            .collect()
    }

    /// `comedi_find_range` in volts: the narrowest range containing `[min, max]`.
    pub fn find_range_volts(&self, s: u32, c: u32, min: f64, max: f64) -> Option<u32> {
        // SAFETY: valid open handle; comedilib checks the indices.
        let r = unsafe { sys::comedi_find_range(self.raw(), s, c, sys::UNIT_volt, min, max) };
        (r >= 0).then_some(r as u32)
    }

    /// `comedi_get_hardcal_converter`.
    pub fn hardcal_converter(
        &self,
        s: u32,
        c: u32,
        r: u32,
        to_physical: bool,
    ) -> Option<Polynomial> {
        get_converter(to_physical, |dir, p| {
            // SAFETY: valid open handle; `p` is a valid out-pointer for the call.
            unsafe { sys::comedi_get_hardcal_converter(self.raw(), s, c, r, dir, p) }
        })
    }

    /// `comedi_data_read` of one sample.
    pub fn data_read(&mut self, s: u32, c: u32, r: u32, aref: u32) -> std::io::Result<u32> {
        let mut d = 0;
        // SAFETY: valid open handle; `d` is a valid out-pointer.
        let rc = unsafe { sys::comedi_data_read(self.raw(), s, c, r, aref, &mut d) };
        if rc < 0 {
            Err(std::io::Error::other(comedi_message()))
        } else {
            Ok(d)
        }
    }

    /// `comedi_data_write` of one sample.
    pub fn data_write(
        &mut self,
        s: u32,
        c: u32,
        r: u32,
        aref: u32,
        code: u32,
    ) -> std::io::Result<()> {
        // SAFETY: valid open handle.
        let rc = unsafe { sys::comedi_data_write(self.raw(), s, c, r, aref, code) };
        if rc < 0 {
            Err(std::io::Error::other(comedi_message()))
        } else {
            Ok(())
        }
    }

    /// `comedi_lock`: reserves subdevice `s` for this handle; instructions on it from other
    /// handles then fail (the VM test uses it to make a tick's I/O fail for real).
    pub fn lock(&mut self, s: u32) -> std::io::Result<()> {
        // SAFETY: valid open handle; comedilib checks the index.
        if unsafe { sys::comedi_lock(self.raw(), s) } < 0 {
            Err(std::io::Error::other(comedi_message()))
        } else {
            Ok(())
        }
    }

    /// `comedi_unlock`.
    pub fn unlock(&mut self, s: u32) -> std::io::Result<()> {
        // SAFETY: valid open handle; comedilib checks the index.
        if unsafe { sys::comedi_unlock(self.raw(), s) } < 0 {
            Err(std::io::Error::other(comedi_message()))
        } else {
            Ok(())
        }
    }

    fn first_of(&self, kind: SubdeviceKind) -> Option<u32> {
        (0..self.n_subdevices()).find(|&s| self.subdevice_kind(s) == Some(kind))
    }

    fn describe_subdevices(&self) -> String {
        (0..self.n_subdevices())
            .map(|s| match self.subdevice_kind(s) {
                Some(k) => format!("{s}: {k} ({} channels)", self.n_channels(s)),
                None => format!("{s}: ?"),
            })
            .collect::<Vec<_>>()
            .join(", ")
    }

    fn default_calibration_path(&self) -> Option<PathBuf> {
        // SAFETY: valid open handle; the result is NULL or a malloc'ed string we own.
        let p = unsafe { sys::comedi_get_default_calibration_path(self.raw()) };
        if p.is_null() {
            return None;
        }
        // SAFETY: non-null, NUL-terminated, from comedilib.
        let s = unsafe { CStr::from_ptr(p) }.to_string_lossy().into_owned();
        // SAFETY: comedilib allocated it with malloc (strdup) and hands ownership to us.
        unsafe { libc::free(p.cast()) };
        Some(PathBuf::from(s))
    }
}

impl Drop for RawDevice {
    fn drop(&mut self) {
        // SAFETY: the handle is valid and closed exactly once, here.
        unsafe { sys::comedi_close(self.raw()) };
    }
}

/// Runs one of comedilib's `comedi_get_*_converter` calls (`get(direction, out)`) into a
/// zeroed polynomial: the polynomial when it returns 0.
fn get_converter(
    to_physical: bool,
    get: impl FnOnce(sys::comedi_conversion_direction, *mut sys::comedi_polynomial_t) -> c_int,
) -> Option<Polynomial> {
    let mut p = sys::comedi_polynomial_t {
        coefficients: [0.0; 4],
        expansion_origin: 0.0,
        order: 0,
    };
    let dir = if to_physical {
        sys::COMEDI_TO_PHYSICAL
    } else {
        sys::COMEDI_FROM_PHYSICAL
    };
    (get(dir, &mut p) == 0).then(|| from_sys_poly(&p))
}

fn from_sys_poly(p: &sys::comedi_polynomial_t) -> Polynomial {
    Polynomial {
        coefficients: p.coefficients,
        expansion_origin: p.expansion_origin,
        order: p.order,
    }
}

fn to_sys_poly(p: &Polynomial) -> sys::comedi_polynomial_t {
    sys::comedi_polynomial_t {
        coefficients: p.coefficients,
        expansion_origin: p.expansion_origin,
        order: p.order,
    }
}

/// A parsed software-calibration file, freed on drop.
struct SoftCal(NonNull<sys::comedi_calibration_t>);

impl SoftCal {
    fn parse(path: &Path) -> Option<Self> {
        let c = CString::new(path.as_os_str().as_bytes()).ok()?;
        if !path.exists() {
            return None;
        }
        // SAFETY: valid C string; the result is NULL or a calibration we own.
        NonNull::new(unsafe { sys::comedi_parse_calibration_file(c.as_ptr()) }).map(Self)
    }

    fn converter(&self, s: u32, c: u32, r: u32, to_physical: bool) -> Option<Polynomial> {
        get_converter(to_physical, |dir, p| {
            // SAFETY: the calibration is valid until drop; `p` is a valid out-pointer.
            unsafe { sys::comedi_get_softcal_converter(s, c, r, dir, self.0.as_ptr(), p) }
        })
    }
}

impl Drop for SoftCal {
    fn drop(&mut self) {
        // SAFETY: parsed by comedi_parse_calibration_file, released once, here.
        unsafe { sys::comedi_cleanup_calibration(self.0.as_ptr()) };
    }
}

/// Everything resolved about one analog channel.
struct Resolved {
    subdevice: u32,
    channel: u32,
    range: u32,
    aref: u32,
    maxdata: u32,
    info: RangeInfo,
}

/// The error of a `<key>.subdevice` left out on a card with no subdevice of the `kind` named.
fn no_subdevice(dev: &RawDevice, key: &str, kind: &str) -> ConfigError {
    ConfigError::new(
        format!("{key}.subdevice"),
        format!(
            "the card has no {kind} subdevice; its subdevices: {}",
            dev.describe_subdevices()
        ),
    )
}

/// Checks that `<key>.channel` names one of subdevice `s`'s channels (a DIO subdevice's
/// `noun` is "line"; `what` follows the subdevice's number in the message); returns the
/// subdevice's channel count.
fn check_channel(
    dev: &RawDevice,
    key: &str,
    s: u32,
    channel: u32,
    noun: &str,
    what: &str,
) -> Result<u32, ConfigError> {
    let n = dev.n_channels(s);
    if channel >= n {
        return Err(ConfigError::new(
            format!("{key}.channel"),
            format!(
                "{noun} {channel} does not exist: subdevice {s}{what} has {noun}s 0 to {}",
                n.saturating_sub(1)
            ),
        ));
    }
    Ok(n)
}

fn resolve_analog(
    dev: &RawDevice,
    a: &AnalogConfig,
    kind: SubdeviceKind,
    key: &str,
) -> Result<Resolved, ConfigError> {
    let subdevice = match a.subdevice {
        Some(s) => {
            match dev.subdevice_kind(s) {
                Some(k) if k == kind => {}
                Some(k) => {
                    return Err(ConfigError::new(
                        format!("{key}.subdevice"),
                        format!(
                            "subdevice {s} is {k}, not {kind}; the card's subdevices: {}",
                            dev.describe_subdevices()
                        ),
                    ))
                }
                None => {
                    return Err(ConfigError::new(
                        format!("{key}.subdevice"),
                        format!(
                            "subdevice {s} does not exist; the card's subdevices: {}",
                            dev.describe_subdevices()
                        ),
                    ))
                }
            }
            s
        }
        None => dev
            .first_of(kind)
            .ok_or_else(|| no_subdevice(dev, key, &kind.to_string()))?,
    };
    let n = check_channel(
        dev,
        key,
        subdevice,
        a.channel,
        "channel",
        &format!(" ({kind})"),
    )?;
    let ranges = dev.ranges(subdevice, a.channel);
    let range = match a.range {
        RangeSpec::Index(r) => {
            if r as usize >= ranges.len() {
                return Err(ConfigError::new(
                    format!("{key}.range"),
                    format!(
                        "range {r} does not exist: channel {} of subdevice {subdevice} offers {}",
                        a.channel,
                        list_ranges(&ranges)
                    ),
                ));
            }
            r
        }
        RangeSpec::Volts { min_v, max_v } => dev
            .find_range_volts(subdevice, a.channel, min_v, max_v)
            .ok_or_else(|| {
                ConfigError::new(
                    format!("{key}.range"),
                    format!(
                        "no range contains [{min_v}, {max_v}] V: channel {} of subdevice {subdevice} offers {}",
                        a.channel,
                        list_ranges(&ranges)
                    ),
                )
            })?,
    };
    let info = ranges[range as usize];
    if info.unit != crate::report::RangeUnit::Volt {
        return Err(ConfigError::new(
            format!("{key}.range"),
            format!(
                "range {range} is {info}, not volts; the channel offers {}",
                list_ranges(&ranges)
            ),
        ));
    }
    let flags = dev.flags(subdevice);
    let aref_bit = [
        sys::SDF_GROUND,
        sys::SDF_COMMON,
        sys::SDF_DIFF,
        sys::SDF_OTHER,
    ][a.aref.code() as usize];
    if flags & aref_bit == 0 {
        let offered = SubdeviceInfo {
            index: subdevice,
            kind,
            flags,
            n_channels: n,
            maxdata: 0,
            maxdata_chan_specific: false,
            ranges: Vec::new(),
            range_chan_specific: false,
        };
        return Err(ConfigError::new(
            format!("{key}.aref"),
            format!(
                "aref \"{}\" is not supported by subdevice {subdevice}, which offers {:?}",
                a.aref.name(),
                offered.arefs()
            ),
        ));
    }
    Ok(Resolved {
        subdevice,
        channel: a.channel,
        range,
        aref: a.aref.code(),
        maxdata: dev.maxdata(subdevice, a.channel),
        info,
    })
}

fn conversion(
    dev: &RawDevice,
    softcal: Option<&SoftCal>,
    r: &Resolved,
    to_physical: bool,
) -> (Conversion, CalibrationSource) {
    let soft = dev.flags(r.subdevice) & sys::SDF_SOFT_CALIBRATED != 0;
    let poly = if soft {
        softcal
            .and_then(|c| c.converter(r.subdevice, r.channel, r.range, to_physical))
            .map(|p| (p, CalibrationSource::Software))
    } else {
        dev.hardcal_converter(r.subdevice, r.channel, r.range, to_physical)
            .map(|p| (p, CalibrationSource::Hardware))
    };
    match poly {
        Some((p, src)) => (Conversion::Polynomial(p), src),
        None => (
            Conversion::Linear(LinearRange {
                min: r.info.min,
                max: r.info.max,
                maxdata: r.maxdata,
            }),
            CalibrationSource::LinearRange,
        ),
    }
}

/// The Comedi backend: a [`selfsense_hal::Daq`] over one comedilib device.
///
/// Everything is resolved by [`ComediDaq::open`]: subdevices, channels, ranges, references,
/// calibration polynomials, the code of 0 V, and the instruction lists of a tick and of the
/// safe state. [`Daq::exchange`] then fills the AO words, makes one `comedi_do_insnlist`
/// call (reads first, then writes) and converts the AI words: no allocation, no lookup.
///
/// Dropping it (stop, or a panic unwinding through its owner) writes the safe state: the
/// code of 0 V at the piezo on every AO channel, every reset relay open.
pub struct ComediDaq {
    dev: RawDevice,
    plan: InsnPlan,
    safe: InsnPlan,
    scaling: Box<[ChannelScaling]>,
    sources: Box<[(CalibrationSource, CalibrationSource)]>,
    relays: Box<[Relay]>,
    errors: ErrorCounter,
    saturated: u8,
    calibration: CalibrationStatus,
}

impl core::fmt::Debug for ComediDaq {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("ComediDaq")
            .field("device", &self.dev.path)
            .field("scaling", &self.scaling)
            .field("sources", &self.sources)
            .field("plan", &self.plan)
            .finish()
    }
}

impl ComediDaq {
    /// Opens the device of `config`, checks every channel against the card, computes the
    /// conversions, prepares the instruction lists and writes the safe state once.
    ///
    /// `u_max_v` is the actuator's limit of |U| at the piezo (`limits.u_max_v`): the AO
    /// ranges must reach `+/-u_max_v / |hv_gain_v_per_v|`, and every output is clamped to
    /// it before conversion. RT-safe: no.
    pub fn open(config: &ComediConfig, u_max_v: f64) -> Result<Self, OpenError> {
        config.validate()?;
        if !(u_max_v.is_finite() && u_max_v >= 0.0) {
            return Err(ConfigError {
                key: "limits.u_max_v".to_owned(),
                message: format!("{u_max_v} is not a voltage limit"),
            }
            .into());
        }
        let dev = RawDevice::open(&config.device, &full_key("device"))?;

        let mut ai = Vec::with_capacity(config.channel.len());
        let mut ao = Vec::with_capacity(config.channel.len());
        let mut dos = Vec::new();
        for (i, ch) in config.channel.iter().enumerate() {
            ai.push(resolve_analog(
                &dev,
                &ch.ai,
                SubdeviceKind::Ai,
                &format!("channel[{i}].ai"),
            )?);
            let o = resolve_analog(&dev, &ch.ao, SubdeviceKind::Ao, &format!("channel[{i}].ao"))?;
            let need = u_max_v / ch.hv_gain_v_per_v.abs();
            if o.info.min > -need || o.info.max < need {
                return Err(ConfigError::new(
                    format!("channel[{i}].ao.range"),
                    format!(
                        "{} at the card is [{}, {}] V at the piezo (hv_gain_v_per_v = {}), but \
                         limits.u_max_v = {u_max_v} V needs [{}, {need}] V at the card; the channel offers {}",
                        o.info,
                        o.info.min * ch.hv_gain_v_per_v,
                        o.info.max * ch.hv_gain_v_per_v,
                        ch.hv_gain_v_per_v,
                        -need,
                        list_ranges(&dev.ranges(o.subdevice, o.channel))
                    ),
                )
                .into());
            }
            ao.push(o);
            if let Some(d) = &ch.reset_do {
                let key = format!("channel[{i}].reset_do");
                let s = match d.subdevice {
                    Some(s) => match dev.subdevice_kind(s) {
                        Some(SubdeviceKind::Dio | SubdeviceKind::Do) => s,
                        other => {
                            return Err(ConfigError::new(
                                format!("{key}.subdevice"),
                                format!(
                                    "subdevice {s} is {}, not DIO or DO; the card's subdevices: {}",
                                    other.map_or_else(|| "missing".to_owned(), |k| k.to_string()),
                                    dev.describe_subdevices()
                                ),
                            )
                            .into())
                        }
                    },
                    None => dev
                        .first_of(SubdeviceKind::Dio)
                        .or_else(|| dev.first_of(SubdeviceKind::Do))
                        .ok_or_else(|| no_subdevice(&dev, &key, "DIO or DO"))?,
                };
                check_channel(&dev, &key, s, d.channel, "line", "")?;
                if dev.subdevice_kind(s) == Some(SubdeviceKind::Dio) {
                    // SAFETY: valid open handle; indices checked above.
                    let rc = unsafe {
                        sys::comedi_dio_config(dev.raw(), s, d.channel, sys::COMEDI_OUTPUT)
                    };
                    if rc < 0 {
                        return Err(OpenError::Comedi {
                            call: "comedi_dio_config (reset relay as output)",
                            path: config.device.clone(),
                            detail: comedi_message(),
                        });
                    }
                }
                dos.push((s, d.channel, i as u8, d.active_low));
            }
        }

        // Calibration: software-calibrated subdevices need the board's file.
        let any_soft = ai
            .iter()
            .chain(&ao)
            .any(|r| dev.flags(r.subdevice) & sys::SDF_SOFT_CALIBRATED != 0);
        let (softcal, calibration) = if any_soft {
            let path = config
                .calibration_file
                .clone()
                .or_else(|| dev.default_calibration_path());
            match path.as_deref().and_then(SoftCal::parse) {
                Some(c) => (
                    Some(c),
                    CalibrationStatus::SoftwareFile(path.unwrap_or_default()),
                ),
                None => (None, CalibrationStatus::SoftwareMissing { path }),
            }
        } else {
            (
                None,
                CalibrationStatus::Hardware {
                    has_caldacs: dev.first_of(SubdeviceKind::Calib).is_some(),
                },
            )
        };

        let mut scaling = Vec::with_capacity(ai.len());
        let mut sources = Vec::with_capacity(ai.len());
        for (i, ch) in config.channel.iter().enumerate() {
            let (ai_conv, ai_src) = conversion(&dev, softcal.as_ref(), &ai[i], true);
            let (ao_conv, ao_src) = conversion(&dev, softcal.as_ref(), &ao[i], false);
            scaling.push(ChannelScaling::new(
                (ai_conv, ai[i].maxdata),
                (ao_conv, ao[i].maxdata),
                ch.hv_gain_v_per_v,
                ch.uo_sign,
                ch.uo_offset_v,
                u_max_v,
            ));
            sources.push((ai_src, ao_src));
        }
        drop(softcal);

        let reads: Vec<Slot> = ai
            .iter()
            .map(|r| Slot::read(r.subdevice, r.channel, r.range, r.aref))
            .collect();
        let writes: Vec<Slot> = ao
            .iter()
            .map(|r| Slot::write(r.subdevice, r.channel, r.range, r.aref))
            .collect();
        let relays: Box<[Relay]> = dos
            .iter()
            .map(|&(s, c, channel, active_low)| Relay {
                slot: Slot::write(s, c, 0, 0),
                channel,
                active_low,
            })
            .collect();
        let (plan, safe) = build_plans(&reads, &writes, &relays, &scaling);

        let mut daq = Self {
            dev,
            plan,
            safe,
            scaling: scaling.into_boxed_slice(),
            sources: sources.into_boxed_slice(),
            relays,
            errors: ErrorCounter::new(config.io_error_limit),
            saturated: 0,
            calibration,
        };
        daq.write_safe().map_err(|_| OpenError::Comedi {
            call: "comedi_do_insnlist (initial safe state)",
            path: config.device.clone(),
            detail: comedi_message(),
        })?;
        Ok(daq)
    }

    /// The conversions of actuator channel `i`.
    pub fn scaling(&self, i: usize) -> Option<&ChannelScaling> {
        self.scaling.get(i)
    }

    /// Where channel `i`'s (AI, AO) conversions came from.
    pub fn calibration_source(&self, i: usize) -> Option<(CalibrationSource, CalibrationSource)> {
        self.sources.get(i).copied()
    }

    /// The board's calibration status as found at open.
    pub fn calibration(&self) -> &CalibrationStatus {
        &self.calibration
    }

    /// The tick's instruction list (for inspection and tests).
    pub fn plan(&self) -> &InsnPlan {
        &self.plan
    }

    /// AI code of channel `i` read by the last successful exchange.
    pub fn last_ai_code(&self, i: usize) -> Option<u32> {
        (i < self.scaling.len()).then(|| self.plan.word(i))
    }

    /// AO code of channel `i` written by the last exchange.
    pub fn last_ao_code(&self, i: usize) -> Option<u32> {
        (i < self.scaling.len()).then(|| self.plan.word(self.scaling.len() + i))
    }

    /// Bit `i` set: channel `i`'s AI code was at a rail (0 or maxdata) in the last exchange.
    pub fn saturated(&self) -> u8 {
        self.saturated
    }

    /// Failed exchanges since open.
    pub fn io_errors_total(&self) -> u64 {
        self.errors.total()
    }

    /// The device node.
    pub fn device(&self) -> &Path {
        self.dev.path()
    }

    fn write_safe(&mut self) -> Result<(), i32> {
        let mut list = self.safe.as_insnlist();
        // SAFETY: valid handle; `list` points into `self.safe`, alive and not otherwise
        // borrowed during the call; every instruction has n = 1 and its own data word.
        let rc = unsafe { sys::comedi_do_insnlist(self.dev.raw(), &mut list) };
        if rc == self.safe.len() as i32 {
            return Ok(());
        }
        // SAFETY: reads comedilib's error state.
        let errno = unsafe { sys::comedi_errno() };
        // The list stops at the first failure: try every write on its own.
        for i in 0..self.safe.len() {
            let mut insn = self.safe.insns()[i];
            // SAFETY: as above, for one instruction of the safe plan.
            unsafe { sys::comedi_do_insn(self.dev.raw(), &mut insn) };
        }
        Err(errno)
    }
}

// SAFETY: see RawDevice and InsnPlan: single owner, no thread affinity.
unsafe impl Send for ComediDaq {}

impl ErrorType for ComediDaq {
    type Error = ComediError;
}

impl Daq for ComediDaq {
    fn channels(&self) -> usize {
        self.scaling.len()
    }

    fn exchange(&mut self, outputs: &Outputs, inputs: &mut Inputs) -> Result<(), ComediError> {
        let n = self.scaling.len();
        fill_outputs(&mut self.plan, &self.scaling, &self.relays, outputs);
        let mut list = self.plan.as_insnlist();
        // SAFETY: valid handle; `list` points into `self.plan`, alive and not otherwise
        // borrowed during the call; each instruction has n = 1 and its own data word.
        let rc = unsafe { sys::comedi_do_insnlist(self.dev.raw(), &mut list) };
        if rc == self.plan.len() as i32 {
            self.saturated = read_inputs(&self.plan, &self.scaling, inputs);
            self.errors.success();
            Ok(())
        } else {
            // SAFETY: reads comedilib's error state.
            let errno = unsafe { sys::comedi_errno() };
            let e = self.errors.failure(rc, n, errno);
            if e.is_fatal() {
                let _ = self.write_safe();
            }
            Err(e)
        }
    }

    fn safe_state(&mut self) -> Result<(), ComediError> {
        self.write_safe().map_err(|errno| {
            let mut e = self.errors.failure(-1, 0, errno);
            e.kind = selfsense_hal::ErrorKind::Write;
            e
        })
    }
}

impl Drop for ComediDaq {
    fn drop(&mut self) {
        let _ = self.write_safe();
    }
}

const _: () = assert!(MAX_CHANNELS <= 8, "reset_relays is a u8");

/// Opens `config`'s device only to write the safe state (0 V at every piezo, relays open),
/// e.g. from a systemd `ExecStopPost=` after a crash. RT-safe: no.
pub fn write_safe_outputs(config: &ComediConfig) -> Result<(), OpenError> {
    // u_max_v = 0 checks only that 0 V is in range; open writes the safe state, drop again.
    ComediDaq::open(config, 0.0).map(drop)
}

/// Reads what the card offers. `device` defaults to `/dev/comedi0` at the caller.
pub fn probe(device: &Path) -> Result<ProbeReport, OpenError> {
    let dev = RawDevice::open(device, "device")?;
    let mut subdevices = Vec::new();
    for s in 0..dev.n_subdevices() {
        let kind = dev
            .subdevice_kind(s)
            .unwrap_or(SubdeviceKind::Other(u32::MAX));
        // SAFETY: valid open handle; index < n_subdevices.
        let (maxdata_cs, range_cs) = unsafe {
            (
                sys::comedi_maxdata_is_chan_specific(dev.raw(), s) > 0,
                sys::comedi_range_is_chan_specific(dev.raw(), s) > 0,
            )
        };
        subdevices.push(SubdeviceInfo {
            index: s,
            kind,
            flags: dev.flags(s),
            n_channels: dev.n_channels(s),
            maxdata: dev.maxdata(s, 0),
            maxdata_chan_specific: maxdata_cs,
            ranges: if kind == SubdeviceKind::Unused {
                Vec::new()
            } else {
                dev.ranges(s, 0)
            },
            range_chan_specific: range_cs,
        });
    }
    let calibration = if subdevices.iter().any(|s| s.soft_calibrated()) {
        let path = dev.default_calibration_path();
        match path.as_deref().and_then(SoftCal::parse) {
            Some(_) => CalibrationStatus::SoftwareFile(path.unwrap_or_default()),
            None => CalibrationStatus::SoftwareMissing { path },
        }
    } else {
        CalibrationStatus::Hardware {
            has_caldacs: subdevices.iter().any(|s| s.kind == SubdeviceKind::Calib),
        }
    };
    Ok(ProbeReport {
        device: device.to_owned(),
        driver: dev.driver_name(),
        board: dev.board_name(),
        version_code: dev.version_code(),
        subdevices,
        calibration,
    })
}

/// comedilib's own conversion functions, safely wrapped: the reference the tests and the
/// VM test compare [`Conversion`] with.
pub mod reference {
    use super::*;

    /// `comedi_to_phys` with `COMEDI_OOR_NUMBER` behaviour (no NaN at the rails; this sets
    /// comedilib's global out-of-range behaviour).
    pub fn to_phys(code: u32, range: &LinearRange) -> f64 {
        let mut r = sys::comedi_range {
            min: range.min,
            max: range.max,
            unit: sys::UNIT_volt,
        };
        // SAFETY: pure functions on a struct we own.
        unsafe {
            sys::comedi_set_global_oor_behavior(sys::COMEDI_OOR_NUMBER);
            sys::comedi_to_phys(code, &mut r, range.maxdata)
        }
    }

    /// `comedi_from_phys` (rounds half up, clamps to `[0, maxdata]`).
    pub fn from_phys(volts: f64, range: &LinearRange) -> u32 {
        let mut r = sys::comedi_range {
            min: range.min,
            max: range.max,
            unit: sys::UNIT_volt,
        };
        // SAFETY: pure function on a struct we own.
        unsafe { sys::comedi_from_phys(volts, &mut r, range.maxdata) }
    }

    /// `comedi_to_physical`.
    pub fn to_physical(code: u32, p: &Polynomial) -> f64 {
        let p = to_sys_poly(p);
        // SAFETY: pure function on a struct we own.
        unsafe { sys::comedi_to_physical(code, &p) }
    }

    /// `comedi_from_physical` (rounds half to even; does not clamp).
    pub fn from_physical(volts: f64, p: &Polynomial) -> u32 {
        let p = to_sys_poly(p);
        // SAFETY: pure function on a struct we own.
        unsafe { sys::comedi_from_physical(volts, &p) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A software-calibration file in comedilib's format (as `comedi_soft_calibrate` writes
    /// it): subdevice 0 has a linear `to_phys` only (comedilib derives `from_phys`), subdevice
    /// 1 a quadratic `from_phys` and a linear `to_phys`, both for channel 0 and range 0 only.
    const CAL_FILE: &str = r#"{
        driver_name => "comedi_test",
        board_name => "comedi_test",
        calibrations => [
            {
                subdevice => 0,
                channels => [0],
                ranges => [0],
                arefs => [],
                caldacs => [],
                softcal_to_phys => { expansion_origin => 32767.5, coefficients => [0.0021, 3.05e-4] }
            },
            {
                subdevice => 1,
                channels => [0],
                ranges => [0],
                arefs => [],
                caldacs => [],
                softcal_to_phys => { expansion_origin => 32768, coefficients => [-0.002, 3.0518e-4] },
                softcal_from_phys => { expansion_origin => 0.001, coefficients => [32767.9, 3276.1, -0.75] }
            }
        ]
    }
    "#;

    #[test]
    fn softcal_converters_come_from_comedilibs_parser() {
        let path =
            std::env::temp_dir().join(format!("selfsense-softcal-{}.txt", std::process::id()));
        std::fs::write(&path, CAL_FILE).expect("write calibration file");
        let cal = SoftCal::parse(&path);
        let _ = std::fs::remove_file(&path);
        let cal = cal.expect("comedilib parses the file");

        let ai = cal
            .converter(0, 0, 0, true)
            .expect("to_phys of subdevice 0");
        assert_eq!(ai.order, 1);
        assert_eq!(ai.expansion_origin, 32767.5);
        assert_eq!(&ai.coefficients[..2], &[0.0021, 3.05e-4]);
        // comedilib inverts a linear to_phys itself: x = origin + (y - c0) / c1.
        let ai_inv = cal.converter(0, 0, 0, false).expect("derived from_phys");
        assert_eq!(ai_inv.order, 1);
        assert_eq!(ai_inv.expansion_origin, 0.0021);
        assert_eq!(ai_inv.coefficients[0], 32767.5);
        assert_eq!(ai_inv.coefficients[1], 1.0 / 3.05e-4);

        let ao = cal
            .converter(1, 0, 0, false)
            .expect("from_phys of subdevice 1");
        assert_eq!(ao.order, 2);
        assert_eq!(ao.expansion_origin, 0.001);
        assert_eq!(&ao.coefficients[..3], &[32767.9, 3276.1, -0.75]);

        // Not in the file: no converter, so open falls back to the linear range.
        assert!(cal.converter(0, 1, 0, true).is_none());
        assert!(cal.converter(0, 0, 1, true).is_none());
        assert!(cal.converter(2, 0, 0, true).is_none());

        // And the tick evaluates them as comedilib does.
        for code in (0..=65535).step_by(257) {
            let ours = Conversion::Polynomial(ai).to_volts(code);
            assert_eq!(ours.to_bits(), reference::to_physical(code, &ai).to_bits());
        }
        for k in -100..=100 {
            let v = f64::from(k) * 0.099;
            assert_eq!(
                Conversion::Polynomial(ao).from_volts(v, 65535, 0),
                reference::from_physical(v, &ao),
                "{v} V"
            );
        }
    }

    #[test]
    fn an_unreadable_calibration_file_gives_none() {
        assert!(SoftCal::parse(Path::new("/nonexistent/selfsense.cal")).is_none());
        let path =
            std::env::temp_dir().join(format!("selfsense-badcal-{}.txt", std::process::id()));
        std::fs::write(&path, "{ this is not a calibration }").expect("write");
        let cal = SoftCal::parse(&path);
        let _ = std::fs::remove_file(&path);
        assert!(cal.is_none());
    }
}
