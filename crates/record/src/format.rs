//! Cell formatting and parsing shared by the writer and the readers, and UTC timestamps.

use std::time::{SystemTime, UNIX_EPOCH};

/// Appends `x` to `out` in the shortest form that parses back to the same bits (Ryu), with the
/// non-finite values spelled `nan`, `inf` and `-inf`.
///
/// `-0.0` stays `-0.0`; every finite value round-trips exactly through [`parse_f64`].
pub fn push_f64(out: &mut Vec<u8>, x: f64) {
    if x.is_finite() {
        let mut b = ryu::Buffer::new();
        out.extend_from_slice(b.format_finite(x).as_bytes());
    } else if x.is_nan() {
        out.extend_from_slice(b"nan");
    } else if x > 0.0 {
        out.extend_from_slice(b"inf");
    } else {
        out.extend_from_slice(b"-inf");
    }
}

/// Appends an unsigned integer in decimal.
pub fn push_u64(out: &mut Vec<u8>, x: u64) {
    let mut b = itoa::Buffer::new();
    out.extend_from_slice(b.format(x).as_bytes());
}

/// Parses a float cell: Rust's `f64` grammar (decimal or exponent form, `nan`, `NaN`, `inf`,
/// `-inf`, `infinity`), with surrounding spaces ignored. `None` if it is not a number.
pub fn parse_f64(cell: &str) -> Option<f64> {
    cell.trim().parse::<f64>().ok()
}

/// Formats a time as RFC 3339 UTC with milliseconds, e.g. `2026-12-13T17:29:46.123Z`.
pub fn utc_rfc3339(t: SystemTime) -> String {
    let (secs, millis) = match t.duration_since(UNIX_EPOCH) {
        Ok(d) => (d.as_secs() as i64, d.subsec_millis()),
        Err(e) => {
            // Before 1970: count back from the epoch.
            let d = e.duration();
            let mut s = -(d.as_secs() as i64);
            let mut ms = d.subsec_millis();
            if ms > 0 {
                s -= 1;
                ms = 1000 - ms;
            }
            (s, ms)
        }
    };
    let days = secs.div_euclid(86_400);
    let sod = secs.rem_euclid(86_400);
    let (y, m, d) = civil_from_days(days);
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}.{millis:03}Z",
        sod / 3600,
        (sod / 60) % 60,
        sod % 60
    )
}

/// Days since 1970-01-01 to (year, month, day), proleptic Gregorian (H. Hinnant's algorithm).
fn civil_from_days(z: i64) -> (i64, u32, u32) {
    let z = z + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let y = yoe + era * 400;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    (if m <= 2 { y + 1 } else { y }, m, d)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    fn fmt(x: f64) -> String {
        let mut v = Vec::new();
        push_f64(&mut v, x);
        String::from_utf8(v).unwrap()
    }

    #[test]
    fn floats_are_compact_and_round_trip() {
        assert_eq!(fmt(5.123e-6), "5.123e-6");
        assert_eq!(fmt(0.5), "0.5");
        assert_eq!(fmt(-0.0), "-0.0");
        assert_eq!(fmt(f64::NAN), "nan");
        assert_eq!(fmt(f64::NEG_INFINITY), "-inf");
        for x in [
            f64::MIN_POSITIVE,
            5e-324,
            f64::MAX,
            f64::MIN,
            0.1 + 0.2,
            1.0 / 3.0,
            -2.48019e-2,
            f64::EPSILON,
        ] {
            assert_eq!(parse_f64(&fmt(x)).unwrap().to_bits(), x.to_bits(), "{x:e}");
        }
        assert!(parse_f64("nan").unwrap().is_nan());
        assert_eq!(parse_f64("inf"), Some(f64::INFINITY));
        assert_eq!(parse_f64("1,5"), None);
    }

    #[test]
    fn utc_timestamps_match_known_dates() {
        // 2000-03-01T00:00:00Z = 951868800 s (after a leap day of a century leap year).
        let t = UNIX_EPOCH + Duration::from_secs(951_868_800);
        assert_eq!(utc_rfc3339(t), "2000-03-01T00:00:00.000Z");
        // 2026-12-13T17:29:46.250Z = 1797182986 s.
        let t = UNIX_EPOCH + Duration::from_millis(1_797_182_986_250);
        assert_eq!(utc_rfc3339(t), "2026-12-13T17:29:46.250Z");
        assert_eq!(utc_rfc3339(UNIX_EPOCH), "1970-01-01T00:00:00.000Z");
    }
}
