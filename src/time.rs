//! UTC timestamps as RFC 3339 text with millisecond precision (`2026-12-12T08:49:31.123Z`):
//! fixed width, so that text order is time order in the database; parsing accepts any offset.

use std::time::{SystemTime, UNIX_EPOCH};

/// Milliseconds since the Unix epoch, now.
pub fn now_ms() -> i64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_millis() as i64).unwrap_or(0)
}

/// Days since 1970-01-01 to (year, month, day), proleptic Gregorian (H. Hinnant's algorithm).
fn civil_from_days(z: i64) -> (i64, u32, u32) {
    let z = z + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    (yoe + era * 400 + i64::from(m <= 2), m, d)
}

fn days_from_civil(y: i64, m: u32, d: u32) -> i64 {
    let y = if m <= 2 { y - 1 } else { y };
    let era = y.div_euclid(400);
    let yoe = y.rem_euclid(400);
    let mp = (i64::from(m) + 9) % 12;
    let doy = (153 * mp + 2) / 5 + i64::from(d) - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    era * 146_097 + doe - 719_468
}

/// `2026-12-12T08:49:31.123Z` from milliseconds since the epoch.
pub fn format_ms(ms: i64) -> String {
    let (days, rem) = (ms.div_euclid(86_400_000), ms.rem_euclid(86_400_000));
    let (y, m, d) = civil_from_days(days);
    let (h, mi, s, milli) = (rem / 3_600_000, rem / 60_000 % 60, rem / 1000 % 60, rem % 1000);
    format!("{y:04}-{m:02}-{d:02}T{h:02}:{mi:02}:{s:02}.{milli:03}Z")
}

/// Milliseconds since the epoch from RFC 3339 with an offset (`Z` or `±HH:MM`); `None` when
/// the text is not such a timestamp.
pub fn parse_rfc3339(text: &str) -> Option<i64> {
    let b = text.as_bytes();
    if b.len() < 20
        || b[4] != b'-'
        || b[7] != b'-'
        || !(b[10] == b'T' || b[10] == b't' || b[10] == b' ')
        || b[13] != b':'
        || b[16] != b':'
    {
        return None;
    }
    let num = |r: std::ops::Range<usize>| text.get(r)?.parse::<i64>().ok();
    let (y, mo, d, h, mi, s) = (num(0..4)?, num(5..7)?, num(8..10)?, num(11..13)?, num(14..16)?, num(17..19)?);
    if !(1..=12).contains(&mo) || !(1..=31).contains(&d) || h > 23 || mi > 59 || s > 60 {
        return None;
    }
    let mut i = 19;
    let mut frac_ms = 0i64;
    if b.get(i) == Some(&b'.') {
        let start = i + 1;
        i = start;
        while i < b.len() && b[i].is_ascii_digit() {
            i += 1;
        }
        if i == start {
            return None;
        }
        let digits = &text[start..i.min(start + 3)];
        frac_ms = digits.parse::<i64>().ok()? * 10i64.pow(3 - digits.len() as u32);
    }
    let offset_min = match b.get(i)? {
        b'Z' | b'z' if i + 1 == b.len() => 0,
        sign @ (b'+' | b'-') if i + 6 == b.len() && b[i + 3] == b':' => {
            let oh = num(i + 1..i + 3)?;
            let om = num(i + 4..i + 6)?;
            let o = oh * 60 + om;
            if *sign == b'-' { -o } else { o }
        }
        _ => return None,
    };
    let days = days_from_civil(y, mo as u32, d as u32);
    Some(((days * 24 + h) * 60 + mi - offset_min) * 60_000 + s * 1000 + frac_ms)
}

/// The canonical stored form (`format_ms`) of an RFC 3339 time with any offset: the form that
/// compares as text with what the database holds. `Err` carries a sentence naming `name`.
///
/// # Errors
/// A message when `text` is not an RFC 3339 time with an offset.
pub fn canonical(name: &str, text: Option<&str>) -> Result<Option<String>, String> {
    text.map(|t| {
        parse_rfc3339(t).map(format_ms).ok_or_else(|| format!("{name} {t:?} is not an RFC 3339 time with an offset"))
    })
    .transpose()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn formats_and_parses_hand_checked_instants() {
        // 2026-12-12T08:49:31.123Z = 1_797_065_371_123 ms (date -u -d @1797065371).
        assert_eq!(format_ms(1_797_065_371_123), "2026-12-12T08:49:31.123Z");
        assert_eq!(parse_rfc3339("2026-12-12T08:49:31.123Z"), Some(1_797_065_371_123));
        assert_eq!(parse_rfc3339("2026-12-12T09:49:31.123+01:00"), Some(1_797_065_371_123));
        assert_eq!(parse_rfc3339("2026-12-12T03:19:31.123456-05:30"), Some(1_797_065_371_123));
        assert_eq!(format_ms(0), "1970-01-01T00:00:00.000Z");
        assert_eq!(
            canonical("since", Some("2026-12-12T09:49:31.123+01:00")),
            Ok(Some("2026-12-12T08:49:31.123Z".into()))
        );
        assert_eq!(canonical("since", None), Ok(None));
        assert_eq!(canonical("since", Some("now")), Err("since \"now\" is not an RFC 3339 time with an offset".into()));
        assert_eq!(format_ms(951_782_400_000), "2000-02-29T00:00:00.000Z");
        for bad in
            ["2026-12-12", "2026-12-12T08:49:31", "2026-13-12T08:49:31Z", "yesterday", "2026-12-12T08:49:31+0100"]
        {
            assert_eq!(parse_rfc3339(bad), None, "{bad}");
        }
    }
}
