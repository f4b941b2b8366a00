//! UTC timestamps as RFC 3339 text with millisecond precision (`2026-12-12T08:49:31.123Z`):
//! fixed width, so that text order is time order in the database; parsing accepts any offset.
//!
//! The calendar (days per month, leap years, offsets, the epoch) is `jiff`'s; what is written
//! here is only the strict shape of RFC 3339 (section 5.6) that `jiff`'s more liberal Temporal
//! parser would widen (it also takes `+0100`, `+01`, bracketed time zones, a missing offset).

use jiff::Timestamp;
use jiff::civil::DateTime;
use jiff::tz::Offset;

/// The stored form: four-digit year, milliseconds always, `Z`.
const STORED_FORMAT: &str = "%Y-%m-%dT%H:%M:%S%.3fZ";

/// An instant in UTC with millisecond precision, stored as fixed-width RFC 3339 text
/// (`2026-12-12T08:49:31.123Z`) whose text order is its time order (for years 0000-9999).
#[derive(Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Debug, Hash)]
pub struct UtcTime(Timestamp);

impl UtcTime {
    /// Now, truncated to whole milliseconds (so that `from_stored(to_stored(t)) == t`).
    pub fn now() -> Self {
        Self::from_millis(Timestamp::now().as_millisecond()).unwrap_or(UtcTime(Timestamp::UNIX_EPOCH))
    }

    /// The instant `ms` milliseconds after the Unix epoch; `None` outside `jiff`'s range
    /// (about ±9999 years).
    pub fn from_millis(ms: i64) -> Option<Self> {
        Timestamp::from_millisecond(ms).ok().map(UtcTime)
    }

    /// Parses RFC 3339 with an offset (`Z` or `±HH:MM`), e.g. `2026-12-12T09:49:31.1234+01:00`;
    /// fractional seconds beyond the millisecond are truncated.
    ///
    /// # Errors
    /// A message quoting `text` when it is not an RFC 3339 time with an offset (a date alone,
    /// no offset, `+0100`, an impossible date such as 2100-02-29, …).
    pub fn parse_rfc3339(text: &str) -> Result<Self, String> {
        parse_rfc3339(text)
            .and_then(Self::from_millis)
            .ok_or_else(|| format!("{text:?} is not an RFC 3339 time with an offset"))
    }

    /// The stored form, `2026-12-12T08:49:31.123Z` (fixed width for years 0000-9999).
    pub fn to_stored(&self) -> String {
        self.0.strftime(STORED_FORMAT).to_string()
    }

    /// Reads the stored form back; only exactly what [`UtcTime::to_stored`] writes is accepted.
    ///
    /// # Errors
    /// A message quoting `text` when it is not in the stored form.
    pub fn from_stored(text: &str) -> Result<Self, String> {
        match Self::parse_rfc3339(text) {
            Ok(t) if t.to_stored() == text => Ok(t),
            _ => Err(format!("{text:?} is not a stored time (like 2026-12-12T08:49:31.123Z)")),
        }
    }

    /// Milliseconds since the Unix epoch.
    pub fn as_millis(&self) -> i64 {
        self.0.as_millisecond()
    }

    /// The `jiff` timestamp, for arithmetic.
    pub fn as_timestamp(&self) -> Timestamp {
        self.0
    }
}

impl std::fmt::Display for UtcTime {
    /// The stored form.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.to_stored())
    }
}

/// `2026-12-12T08:49:31.123Z` from milliseconds since the epoch; a value beyond `jiff`'s range
/// (about ±9999 years) is clamped to that range.
#[cfg(test)]
fn format_ms(ms: i64) -> String {
    let instant = Timestamp::from_millisecond(ms).unwrap_or(if ms < 0 { Timestamp::MIN } else { Timestamp::MAX });
    UtcTime(instant).to_stored()
}

/// Milliseconds since the epoch from RFC 3339 with an offset (`Z` or `±HH:MM`); `None` when
/// the text is not such a timestamp.
///
/// The date and time separator may be `T`, `t` or a space, the zone `Z` or `z`, and the
/// fraction has any number of digits (truncated to milliseconds). A leap second (`:60`) is
/// taken as the first second of the next minute.
fn parse_rfc3339(text: &str) -> Option<i64> {
    let b = text.as_bytes();
    // `d` is a digit, anything else must be that byte (or, at 10, a separator).
    const SHAPE: &[u8; 19] = b"dddd-dd-ddTdd:dd:dd";
    let shape_ok = b.len() >= 20
        && SHAPE.iter().zip(b).enumerate().all(|(i, (&want, &got))| match want {
            b'd' => got.is_ascii_digit(),
            b'T' if i == 10 => matches!(got, b'T' | b't' | b' '),
            _ => got == want,
        });
    if !shape_ok {
        return None;
    }
    // All fields are ASCII digits of a fixed width, so they fit their types.
    let num = |r: std::ops::Range<usize>| text[r].parse::<i16>().ok();
    let (year, month, day) = (num(0..4)?, num(5..7)?, num(8..10)?);
    let (hour, minute, second) = (num(11..13)?, num(14..16)?, num(17..19)?);
    let mut i = 19;
    let mut millis = 0i64;
    if b.get(i) == Some(&b'.') {
        let start = i + 1;
        i = start;
        while b.get(i).is_some_and(u8::is_ascii_digit) {
            i += 1;
        }
        if i == start {
            return None;
        }
        let digits = &text[start..i.min(start + 3)];
        millis = digits.parse::<i64>().ok()? * 10i64.pow(3 - digits.len() as u32);
    }
    let offset_s = match &b[i..] {
        [b'Z' | b'z'] => 0,
        [sign @ (b'+' | b'-'), h1, h2, b':', m1, m2] if [h1, h2, m1, m2].iter().all(|c| c.is_ascii_digit()) => {
            let (oh, om) = (num(i + 1..i + 3)?, num(i + 4..i + 6)?);
            if oh > 23 || om > 59 {
                return None;
            }
            let s = i32::from(oh) * 3600 + i32::from(om) * 60;
            if *sign == b'-' { -s } else { s }
        }
        _ => return None,
    };
    let (second, leap_ms) = if second == 60 { (59, 1000) } else { (second, 0) };
    let civil = DateTime::new(year, month as i8, day as i8, hour as i8, minute as i8, second as i8, 0).ok()?;
    let instant = Offset::from_seconds(offset_s).ok()?.to_timestamp(civil).ok()?;
    Some(instant.as_millisecond() + millis + leap_ms)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The stored form of an RFC 3339 time with any offset (what the history compares with).
    fn stored(text: &str) -> Result<String, String> {
        UtcTime::parse_rfc3339(text).map(|t| t.to_stored())
    }

    #[test]
    fn formats_and_parses_hand_checked_instants() {
        // 2026-12-12T08:49:31.123Z = 1_797_065_371_123 ms (date -u -d @1797065371).
        assert_eq!(format_ms(1_797_065_371_123), "2026-12-12T08:49:31.123Z");
        assert_eq!(parse_rfc3339("2026-12-12T08:49:31.123Z"), Some(1_797_065_371_123));
        assert_eq!(parse_rfc3339("2026-12-12T09:49:31.123+01:00"), Some(1_797_065_371_123));
        assert_eq!(parse_rfc3339("2026-12-12T03:19:31.123456-05:30"), Some(1_797_065_371_123));
        assert_eq!(format_ms(0), "1970-01-01T00:00:00.000Z");
        assert_eq!(stored("2026-12-12T09:49:31.123+01:00"), Ok("2026-12-12T08:49:31.123Z".into()));
        assert_eq!(stored("now"), Err("\"now\" is not an RFC 3339 time with an offset".into()));
        assert_eq!(format_ms(951_782_400_000), "2000-02-29T00:00:00.000Z");
        // Before the epoch and early years keep the fixed width.
        assert_eq!(format_ms(-1), "1969-12-31T23:59:59.999Z");
        assert_eq!(format_ms(-62_135_596_800_000), "0001-01-01T00:00:00.000Z");
        assert_eq!(parse_rfc3339("0001-01-01T00:00:00Z"), Some(-62_135_596_800_000));
        for bad in
            ["2026-12-12", "2026-12-12T08:49:31", "2026-13-12T08:49:31Z", "yesterday", "2026-12-12T08:49:31+0100"]
        {
            assert_eq!(parse_rfc3339(bad), None, "{bad}");
        }
    }

    #[test]
    fn leap_years_follow_the_gregorian_rules() {
        // 2000 is a leap year (divisible by 400), 2100 is not (divisible by 100), 2024 is.
        assert_eq!(parse_rfc3339("2000-02-29T00:00:00Z"), Some(951_782_400_000));
        assert_eq!(parse_rfc3339("2000-03-01T00:00:00Z"), Some(951_782_400_000 + 86_400_000));
        assert_eq!(parse_rfc3339("2100-02-29T00:00:00Z"), None);
        assert_eq!(parse_rfc3339("2023-02-29T00:00:00Z"), None);
        assert!(parse_rfc3339("2024-02-29T12:00:00Z").is_some());
        // 2100-03-01 is 2100-02-28 plus one day: there is no 29th in between.
        let feb28 = parse_rfc3339("2100-02-28T00:00:00Z").unwrap();
        assert_eq!(format_ms(feb28 + 86_400_000), "2100-03-01T00:00:00.000Z");
        assert!(UtcTime::parse_rfc3339("2100-02-29T00:00:00Z").is_err());
    }

    #[test]
    fn offsets_at_the_ends_of_the_range_are_applied() {
        // +14:00 (Kiribati) and -12:00 (Baker Island) are the extreme offsets in use.
        assert_eq!(stored("2026-12-13T00:00:00+14:00"), Ok("2026-12-12T10:00:00.000Z".into()));
        assert_eq!(stored("2026-12-12T00:00:00-12:00"), Ok("2026-12-12T12:00:00.000Z".into()));
        assert_eq!(parse_rfc3339("2026-12-12T08:49:31.123-00:00"), parse_rfc3339("2026-12-12T08:49:31.123Z"));
        // Across a year boundary.
        assert_eq!(stored("2027-01-01T05:00:00+14:00"), Ok("2026-12-31T15:00:00.000Z".into()));
        for bad in [
            "2026-12-12T08:49:31+24:00",
            "2026-12-12T08:49:31+01:60",
            "2026-12-12T08:49:31+01",
            "2026-12-12T08:49:31+01:00:00",
        ] {
            assert_eq!(parse_rfc3339(bad), None, "{bad}");
        }
    }

    #[test]
    fn fractional_seconds_beyond_the_millisecond_are_truncated() {
        let base = parse_rfc3339("2026-12-12T08:49:31Z").unwrap();
        assert_eq!(parse_rfc3339("2026-12-12T08:49:31.1Z"), Some(base + 100));
        assert_eq!(parse_rfc3339("2026-12-12T08:49:31.12Z"), Some(base + 120));
        assert_eq!(parse_rfc3339("2026-12-12T08:49:31.1239Z"), Some(base + 123));
        assert_eq!(parse_rfc3339("2026-12-12T08:49:31.999999999999Z"), Some(base + 999));
        assert_eq!(parse_rfc3339("2026-12-12T08:49:31.Z"), None);
    }

    #[test]
    fn only_rfc3339_with_an_offset_is_accepted() {
        for good in
            ["2026-12-12T08:49:31Z", "2026-12-12t08:49:31z", "2026-12-12 08:49:31Z", "2026-12-12T08:49:31.5+05:30"]
        {
            assert!(parse_rfc3339(good).is_some(), "{good}");
        }
        for bad in [
            "",
            "2026-12-12",
            "2026-12-12T08:49:31",
            "2026-12-12T08:49:31.123",
            "2026-12-12T08:49Z",
            "2026-12-12T08:49:31+0100",
            "2026-12-12T08:49:31Z[Europe/Berlin]",
            "2026-12-12T08:49:31ZZ",
            "2026-12-12T24:00:00Z",
            "2026-12-12T08:60:00Z",
            "2026-12-32T08:49:31Z",
            "2026-00-12T08:49:31Z",
            "+2026-12-12T08:49:31Z",
            "20261212T084931Z",
            "2026-12-12T08:49:31 Z",
            "2026-12-12T08:49:31.12a3Z",
        ] {
            assert_eq!(parse_rfc3339(bad), None, "{bad}");
            assert!(UtcTime::parse_rfc3339(bad).is_err(), "{bad}");
        }
        // A leap second is the first second of the next minute, as before.
        assert_eq!(stored("2016-12-31T23:59:60Z"), Ok("2017-01-01T00:00:00.000Z".into()));
    }

    #[test]
    fn thousands_of_random_instants_round_trip_through_the_text() {
        // 1970-01-01 to 2200-01-01 in ms.
        const END_MS: u64 = 7_258_118_400_000;
        let mut rng = crate::numeric::rng::SplitMix64::new(20261212);
        let mut previous: Option<(i64, String)> = None;
        for _ in 0..5000 {
            let ms = (rng.next_u64() % END_MS) as i64;
            let text = format_ms(ms);
            assert_eq!(text.len(), 24, "{text}");
            assert_eq!(parse_rfc3339(&text), Some(ms), "{text}");
            let t = UtcTime::from_stored(&text).unwrap();
            assert_eq!((t.as_millis(), t.to_string()), (ms, text.clone()));
            if let Some((p_ms, p_text)) = previous {
                assert_eq!(p_ms.cmp(&ms), p_text.cmp(&text), "text order is time order");
                assert_eq!(UtcTime::from_millis(p_ms).unwrap().cmp(&t), p_ms.cmp(&ms));
            }
            previous = Some((ms, text));
        }
    }

    #[test]
    fn utc_time_reads_any_offset_and_stores_one_form() {
        let t = UtcTime::parse_rfc3339("2026-12-12T09:49:31.123987+01:00").unwrap();
        assert_eq!(t.to_stored(), "2026-12-12T08:49:31.123Z");
        assert_eq!(t.as_millis(), 1_797_065_371_123);
        assert_eq!(UtcTime::from_stored("2026-12-12T08:49:31.123Z"), Ok(t));
        for not_stored in ["2026-12-12T09:49:31.123+01:00", "2026-12-12T08:49:31Z", "2026-12-12T08:49:31.1230Z"] {
            assert!(UtcTime::from_stored(not_stored).is_err(), "{not_stored}");
        }
        assert_eq!(
            UtcTime::parse_rfc3339("2026-12-12"),
            Err("\"2026-12-12\" is not an RFC 3339 time with an offset".into())
        );
        let now = UtcTime::now();
        assert_eq!(UtcTime::from_stored(&now.to_stored()), Ok(now));
        assert!((now.as_millis() - Timestamp::now().as_millisecond()).abs() < 60_000);
    }
}
