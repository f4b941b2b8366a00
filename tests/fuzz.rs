//! Property-based fuzzing of every parser of outside input (issue 14): structure-aware
//! generators and mutations of valid inputs (bit flips, truncations, insertions, deletions,
//! splices, values replaced by extremes such as 1e308, -0, huge integers, empty, unicode and
//! very long strings, deep nesting, forged image headers with their checksums fixed).
//!
//! What is fuzzed, and the property each must keep:
//! - `POST /v1/inspections` through the router (multipart envelope, parts, the `meta` JSON,
//!   the images): never a panic or a 5xx; every refusal a 4xx problem document whose `kind`
//!   is a known name and whose `detail` names the part (`meta: …`, `the led part …`,
//!   `laser image: …`); where the envelope alone decides, the exact kind.
//! - PNG and TIFF decoding as the measurement calls it (`Gray::decode` with `max_pixels`,
//!   dimensions checked before decoding), 8 and 16 bit: `Ok` or a typed error naming the
//!   image, and no allocation beyond what the pixel limit allows (a forged 100000 x 100000
//!   header is refused before any buffer is made).
//! - The readers of the sensor calibration, the URDF (and the robot built from it), the
//!   feature plan, the gauge dataset, the calibration dataset and the settings (file,
//!   environment, flags): no panic; an error names the file and the key or part; what is
//!   accepted is usable (finite numbers, unit vectors, limits in range).
//!
//! Every property runs 256 cases by default (about 15 s for the whole file in the test
//! profile); `PROPTEST_CASES` overrides them all. Each prints its cases, seed and time;
//! `PROPTEST_RNG_SEED` replays a seed. A case still running after 120 s aborts the run,
//! printing the input (an infinite loop). Run:
//!
//! ```sh
//! cargo test --test fuzz                                             # seconds
//! PROPTEST_CASES=20000 cargo test --release --test fuzz -- --nocapture   # the night run
//! ```
//!
//! The bugs the properties found are kept below as plain regression tests.

mod common;

use axum::body::Body;
use axum::http::{Request, StatusCode};
use holesight::app::{Inspector, InspectorParts, Limits};
use holesight::calib::SensorCalibration;
use holesight::calib_dataset::CalibDatasetDir;
use holesight::dataset::DatasetDir;
use holesight::measure::QualityGates;
use holesight::plan::FeaturePlan;
use holesight::robot::{Robot, RobotError, RobotPose, UrdfModel};
use holesight::settings::{Origin, Overrides, Settings, SettingsError};
use holesight::store::sqlite::{OpenMode, SqliteStore};
use holesight::store::{ImageStore, StoredCalibration};
use holesight::vision::{Gray, ImageError, ImageRole};
use http_body_util::BodyExt;
use proptest::prelude::*;
use proptest::sample::Index;
use proptest::test_runner::{Config as ProptestConfig, RngSeed, TestCaseError, TestCaseResult, TestRunner};
use serde_json::{Value, json};
use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Debug;
use std::num::NonZeroUsize;
use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};
use std::time::{Duration, Instant};
use tower::ServiceExt;

/// Counts the live heap bytes of each thread, so that a property can bound what one parse
/// allocates.
mod heap {
    use std::alloc::{GlobalAlloc, Layout, System};
    use std::cell::Cell;

    struct Counting;

    #[global_allocator]
    static COUNTING: Counting = Counting;

    thread_local! {
        static LIVE: Cell<isize> = const { Cell::new(0) };
        static PEAK: Cell<isize> = const { Cell::new(0) };
    }

    fn note(delta: isize) {
        let _ = LIVE.try_with(|live| {
            let now = live.get() + delta;
            live.set(now);
            let _ = PEAK.try_with(|peak| peak.set(peak.get().max(now)));
        });
    }

    // SAFETY: every call is passed on to the system allocator unchanged; only counted.
    unsafe impl GlobalAlloc for Counting {
        unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
            let p = unsafe { System.alloc(layout) };
            if !p.is_null() {
                note(layout.size() as isize);
            }
            p
        }

        unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
            let p = unsafe { System.alloc_zeroed(layout) };
            if !p.is_null() {
                note(layout.size() as isize);
            }
            p
        }

        unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
            unsafe { System.dealloc(ptr, layout) };
            note(-(layout.size() as isize));
        }

        unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
            let p = unsafe { System.realloc(ptr, layout, new_size) };
            if !p.is_null() {
                note(new_size as isize - layout.size() as isize);
            }
            p
        }
    }

    /// `f`'s result and the most heap it held at once on this thread, bytes.
    pub fn peak_during<T>(f: impl FnOnce() -> T) -> (T, usize) {
        let start = LIVE.with(Cell::get);
        PEAK.with(|p| p.set(start));
        let out = f();
        let peak = PEAK.with(Cell::get) - start;
        (out, peak.max(0) as usize)
    }
}

/// Running the properties: the case count, the seed, and a watchdog against endless cases.
mod harness {
    use super::*;
    use std::sync::Mutex;

    /// A case running longer than this is taken for an endless loop.
    const ENDLESS: Duration = Duration::from_secs(120);

    /// The case each property is running: when it started, and its input.
    static RUNNING: Mutex<BTreeMap<&'static str, (Instant, String)>> = Mutex::new(BTreeMap::new());

    /// The case of a property while it runs (also when it panics).
    struct Running(&'static str);

    impl Running {
        fn start(name: &'static str, input: String) -> Self {
            RUNNING.lock().unwrap_or_else(|e| e.into_inner()).insert(name, (Instant::now(), input));
            Self(name)
        }
    }

    impl Drop for Running {
        fn drop(&mut self) {
            RUNNING.lock().unwrap_or_else(|e| e.into_inner()).remove(self.0);
        }
    }

    fn start_watchdog() {
        static STARTED: OnceLock<()> = OnceLock::new();
        STARTED.get_or_init(|| {
            std::thread::spawn(|| {
                loop {
                    std::thread::sleep(Duration::from_secs(1));
                    let running = RUNNING.lock().unwrap_or_else(|e| e.into_inner());
                    if let Some((name, (_, input))) = running.iter().find(|(_, (t, _))| t.elapsed() > ENDLESS) {
                        eprintln!("fuzz {name}: a case has run for over {} s: {input}", ENDLESS.as_secs());
                        std::process::abort();
                    }
                }
            });
        });
    }

    /// The configuration: `PROPTEST_CASES` when set, otherwise `default_cases`; a fixed seed:
    /// `PROPTEST_RNG_SEED` when set, one drawn now (and printed) when `FUZZ_RANDOM_SEED` is set,
    /// otherwise one derived from the property's name, so that `cargo test` runs the same cases
    /// every time; no regression files.
    fn config(name: &str, default_cases: u32) -> ProptestConfig {
        let mut config = ProptestConfig::default();
        if std::env::var_os("PROPTEST_CASES").is_none() {
            config.cases = default_cases;
        }
        config.failure_persistence = None;
        config.max_shrink_iters = 4096;
        config.max_shrink_time = 120_000;
        if config.rng_seed == RngSeed::Random {
            config.rng_seed = RngSeed::Fixed(if std::env::var_os("FUZZ_RANDOM_SEED").is_some() {
                let nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap_or_default();
                nanos.as_nanos() as u64 ^ u64::from(std::process::id())
            } else {
                // FNV-1a of the name: a fixed seed per property.
                name.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| (h ^ u64::from(b)).wrapping_mul(0x100_0000_01b3))
            });
        }
        config
    }

    /// Runs one property and prints what it ran; panics with the smallest failing input.
    pub fn fuzz<S: Strategy>(
        name: &'static str,
        default_cases: u32,
        strategy: S,
        test: impl Fn(S::Value) -> TestCaseResult,
    ) where
        S::Value: Debug,
    {
        start_watchdog();
        let config = config(name, default_cases);
        let (cases, seed) = (config.cases, config.rng_seed);
        let seed = match seed {
            RngSeed::Fixed(s) => s,
            RngSeed::Random => 0,
        };
        let started = Instant::now();
        let result = TestRunner::new(config).run(&strategy, |value| {
            let _running = Running::start(name, format!("{value:?}"));
            test(value)
        });
        let secs = started.elapsed().as_secs_f64();
        eprintln!("fuzz {name}: {cases} cases, {secs:.1} s, PROPTEST_RNG_SEED={seed}");
        if let Err(e) = result {
            panic!("fuzz {name} (PROPTEST_RNG_SEED={seed}): {e}");
        }
    }
}

use harness::fuzz;

/// Mutations of bytes and of text, with the extremes that parsers get wrong.
mod mutate {
    use super::*;

    /// A byte-level mutation; positions scale to the input's length.
    #[derive(Debug, Clone)]
    pub enum ByteOp {
        /// Flip one bit.
        Flip(Index, u8),
        /// Set one byte.
        Set(Index, u8),
        /// Cut the input here.
        Truncate(Index),
        /// Insert a few bytes.
        Insert(Index, Vec<u8>),
        /// Delete up to 64 bytes.
        Delete(Index, usize),
        /// Copy a piece of the input over another place.
        Splice(Index, Index, usize),
        /// Repeat a piece of the input a few times in place.
        Repeat(Index, usize, usize),
    }

    pub fn byte_op() -> impl Strategy<Value = ByteOp> {
        prop_oneof![
            (any::<Index>(), 0u8..8).prop_map(|(i, b)| ByteOp::Flip(i, b)),
            (any::<Index>(), prop_oneof![Just(0u8), Just(0xff), Just(b'"'), Just(b'\n'), any::<u8>()])
                .prop_map(|(i, v)| ByteOp::Set(i, v)),
            any::<Index>().prop_map(ByteOp::Truncate),
            (any::<Index>(), prop::collection::vec(any::<u8>(), 1..8)).prop_map(|(i, b)| ByteOp::Insert(i, b)),
            (any::<Index>(), 1usize..64).prop_map(|(i, n)| ByteOp::Delete(i, n)),
            (any::<Index>(), any::<Index>(), 1usize..256).prop_map(|(a, b, n)| ByteOp::Splice(a, b, n)),
            (any::<Index>(), 1usize..32, 2usize..16).prop_map(|(i, n, k)| ByteOp::Repeat(i, n, k)),
        ]
    }

    fn at(i: &Index, len: usize) -> usize {
        if len == 0 { 0 } else { i.index(len + 1) }
    }

    pub fn apply_bytes(data: &mut Vec<u8>, op: &ByteOp) {
        let len = data.len();
        match op {
            ByteOp::Flip(i, bit) if len > 0 => data[i.index(len)] ^= 1 << bit,
            ByteOp::Set(i, v) if len > 0 => data[i.index(len)] = *v,
            ByteOp::Flip(..) | ByteOp::Set(..) => {}
            ByteOp::Truncate(i) => data.truncate(at(i, len)),
            ByteOp::Insert(i, bytes) => {
                let p = at(i, len);
                data.splice(p..p, bytes.iter().copied());
            }
            ByteOp::Delete(i, n) => {
                let p = at(i, len);
                data.drain(p..(p + n).min(len));
            }
            ByteOp::Splice(from, to, n) => {
                let (f, t) = (at(from, len), at(to, len));
                let piece = data[f..(f + n).min(len)].to_vec();
                let end = (t + piece.len()).min(len);
                data.splice(t..end, piece);
            }
            ByteOp::Repeat(i, n, k) => {
                let p = at(i, len);
                let piece = data[p..(p + n).min(len)].to_vec();
                for _ in 1..*k {
                    data.splice(p..p, piece.iter().copied());
                }
            }
        }
    }

    /// Numbers that parsers and validators get wrong (TOML, JSON and XML spellings; the ones a
    /// format does not have are parse errors to be reported, which is fuzzing too).
    pub const NUMBERS: &[&str] = &[
        "1e308",
        "-1e308",
        "1.7976931348623157e308",
        "1e309",
        "-0",
        "-0.0",
        "0",
        "0.0",
        "5e-324",
        "1e-400",
        "9223372036854775807",
        "-9223372036854775808",
        "9223372036854775808",
        "18446744073709551616",
        "340282366920938463463374607431768211456",
        "nan",
        "-nan",
        "inf",
        "-inf",
        "NaN",
        "1_000",
        "0x10",
        "1e",
        ".5",
        "00",
        "4294967296",
        "4294967295",
        "65536",
        "65535",
        "-1",
        "1",
        "2",
        "3",
        "100000",
        "0.999",
        "1.0000001",
        "1e-12",
        "true",
        "\"1\"",
        "[]",
        "{}",
    ];

    /// A string content: weird short ones, or a long run of one character.
    #[derive(Debug, Clone)]
    pub enum Weird {
        /// One of [`STRINGS`].
        Short(Index),
        /// `n` times the character.
        Long(char, usize),
    }

    pub const STRINGS: &[&str] = &[
        "",
        " ",
        "\\u0000",
        "\\ud800",
        "é",
        "𝄞",
        "\u{202e}",
        "\u{feff}",
        "PH001",
        "x",
        "y",
        "base_link",
        "tool0",
        "sensor_optical_frame",
        "world",
        "../../../etc/passwd",
        "/dev/null",
        "/",
        "\\\"",
        "\\n",
        "sensor-calibration/1",
        "feature-plan/1",
        "gauge-dataset/1",
        "calib-dataset/1",
        "checkerboard",
        "revolute",
        "continuous",
        "prismatic",
        "fixed",
        "floating",
        "planar",
        "cell",
        "admin",
        "sqlite::memory:",
        "postgres://u:p@h/db",
        "0.0.0.0:8080",
        "[::1]:0",
        "127.0.0.1:99999",
    ];

    pub fn weird() -> impl Strategy<Value = Weird> {
        prop_oneof![
            4 => any::<Index>().prop_map(Weird::Short),
            1 => (prop_oneof![Just('a'), Just('é'), Just('𝄞'), Just('9'), Just(' ')],
                  prop_oneof![3 => Just(300usize), 3 => Just(70_000), 2 => Just(300_000), 1 => Just(9_000_000)])
                .prop_map(|(c, n)| Weird::Long(c, n)),
        ]
    }

    impl Weird {
        pub fn text(&self) -> String {
            match self {
                Weird::Short(i) => i.get(STRINGS).to_string(),
                Weird::Long(c, n) => std::iter::repeat_n(*c, *n).collect(),
            }
        }
    }

    /// How a format nests (for the deep-nesting mutation) and the lines of its vocabulary.
    #[derive(Debug, Clone, Copy)]
    pub struct Format {
        /// Opening and closing of one level around a value.
        pub open: &'static str,
        pub close: &'static str,
        /// Whole lines of the format's vocabulary, to insert.
        pub lines: &'static [&'static str],
    }

    /// A text mutation.
    #[derive(Debug, Clone)]
    pub enum TextOp {
        /// A byte-level one.
        Bytes(ByteOp),
        /// The k-th number replaced by one of [`NUMBERS`].
        Number(Index, Index),
        /// The k-th string's content replaced.
        Str(Index, Weird),
        /// A line deleted.
        DropLine(Index),
        /// A line repeated.
        DupLine(Index),
        /// Two lines swapped.
        SwapLines(Index, Index),
        /// A line of the format's vocabulary inserted.
        InsertLine(Index, Index),
        /// The k-th number nested this deep.
        Nest(Index, usize),
    }

    pub fn text_op() -> impl Strategy<Value = TextOp> {
        prop_oneof![
            3 => byte_op().prop_map(TextOp::Bytes),
            4 => (any::<Index>(), any::<Index>()).prop_map(|(k, v)| TextOp::Number(k, v)),
            3 => (any::<Index>(), weird()).prop_map(|(k, w)| TextOp::Str(k, w)),
            1 => any::<Index>().prop_map(TextOp::DropLine),
            1 => any::<Index>().prop_map(TextOp::DupLine),
            1 => (any::<Index>(), any::<Index>()).prop_map(|(a, b)| TextOp::SwapLines(a, b)),
            2 => (any::<Index>(), any::<Index>()).prop_map(|(a, b)| TextOp::InsertLine(a, b)),
            1 => (any::<Index>(), prop_oneof![Just(2usize), Just(200), Just(5_000), Just(100_000)])
                .prop_map(|(k, d)| TextOp::Nest(k, d)),
        ]
    }

    /// Mutations of a text: mostly a few, sometimes none (the valid input itself).
    pub fn text_ops() -> impl Strategy<Value = Vec<TextOp>> {
        prop_oneof![1 => Just(Vec::new()), 12 => prop::collection::vec(text_op(), 1..5)]
    }

    /// Byte ranges of the number tokens of a text.
    fn numbers(text: &[u8]) -> Vec<(usize, usize)> {
        let mut out = Vec::new();
        let mut i = 0;
        while i < text.len() {
            let starts =
                text[i].is_ascii_digit() || (text[i] == b'-' && text.get(i + 1).is_some_and(u8::is_ascii_digit));
            let after_word = i > 0 && (text[i - 1].is_ascii_alphanumeric() || text[i - 1] == b'_');
            if starts && !after_word {
                let end = (i + 1..text.len())
                    .find(|&j| !(text[j].is_ascii_digit() || matches!(text[j], b'.' | b'e' | b'E' | b'+' | b'-')))
                    .unwrap_or(text.len());
                out.push((i, end));
                i = end;
            } else {
                i += 1;
            }
        }
        out
    }

    /// Byte ranges of the contents of double-quoted strings.
    fn strings(text: &[u8]) -> Vec<(usize, usize)> {
        let quotes: Vec<usize> = (0..text.len()).filter(|&i| text[i] == b'"').collect();
        quotes.chunks_exact(2).map(|q| (q[0] + 1, q[1])).collect()
    }

    fn replace_nth(text: &mut Vec<u8>, ranges: &[(usize, usize)], k: &Index, with: &[u8]) {
        if !ranges.is_empty() {
            let (a, b) = ranges[k.index(ranges.len())];
            text.splice(a..b, with.iter().copied());
        }
    }

    fn line_op(text: &mut Vec<u8>, op: &TextOp, format: &Format) {
        let mut lines: Vec<Vec<u8>> = text.split(|&b| b == b'\n').map(<[u8]>::to_vec).collect();
        let n = lines.len();
        match op {
            TextOp::DropLine(i) => drop(lines.remove(i.index(n))),
            TextOp::DupLine(i) => {
                let k = i.index(n);
                lines.insert(k, lines[k].clone());
            }
            TextOp::SwapLines(a, b) => lines.swap(a.index(n), b.index(n)),
            TextOp::InsertLine(at, which) if !format.lines.is_empty() => {
                lines.insert(at.index(n + 1), which.get(format.lines).as_bytes().to_vec());
            }
            _ => {}
        }
        *text = lines.join(&b'\n');
    }

    /// The text with the mutations applied in order.
    pub fn apply(seed: &str, ops: &[TextOp], format: &Format) -> Vec<u8> {
        let mut text = seed.as_bytes().to_vec();
        for op in ops {
            match op {
                TextOp::Bytes(b) => apply_bytes(&mut text, b),
                TextOp::Number(k, v) => {
                    let ranges = numbers(&text);
                    replace_nth(&mut text, &ranges, k, v.get(NUMBERS).as_bytes());
                }
                TextOp::Str(k, w) => {
                    let ranges = strings(&text);
                    replace_nth(&mut text, &ranges, k, w.text().as_bytes());
                }
                TextOp::Nest(k, depth) => {
                    let ranges = numbers(&text);
                    if !ranges.is_empty() {
                        let (a, b) = ranges[k.index(ranges.len())];
                        let value = String::from_utf8_lossy(&text[a..b]).into_owned();
                        let nested = format!("{}{value}{}", format.open.repeat(*depth), format.close.repeat(*depth));
                        text.splice(a..b, nested.into_bytes());
                    }
                }
                _ => line_op(&mut text, op, format),
            }
        }
        text
    }

    /// As [`apply`], as text (invalid UTF-8 replaced, as a reader of text would refuse it).
    pub fn apply_text(seed: &str, ops: &[TextOp], format: &Format) -> String {
        String::from_utf8_lossy(&apply(seed, ops, format)).into_owned()
    }

    pub const TOML: Format = Format {
        open: "[",
        close: "]",
        lines: &[
            "[camera]",
            "[[laser]]",
            "[uncertainty]",
            "[gates]",
            "[[feature]]",
            "[[feature.master]]",
            "format = \"sensor-calibration/1\"",
            "format = \"feature-plan/1\"",
            "width = 4294967295",
            "height = 0",
            "name = \"x\"",
            "name = \"y\"",
            "normal = [0.0, 0.0, 1.0]",
            "offset_mm = 1e308",
            "distortion = [1e308, -1e308, 0.0, 0.0, 0.0]",
            "id = \"PH001\"",
            "center_mm = [1e308, 0, 0]",
            "x_axis = [0.0, 0.0, 1.0]",
            "subgroup_size = 18446744073709551615",
            "part_serial = \"\"",
            "tolerance = { position_mm = 0.2, diameter_mm = 0.05, normal_deg = 1.0 }",
            "diameter_mm = -0.0",
            "bind = \"0.0.0.0:8080\"",
            "workers = 0",
            "max_image_pixels = 1",
            "max_body_mib = 9223372036854775807",
            "request_timeout_s = 1e-300",
            "image_retention_days = 36500.0001",
            "tokens = [{ token = \"t\", role = \"cell\" }, { token = \"t\", role = \"admin\" }]",
            "database = \"sqlite:\"",
            "images_dir = \"\"",
            "min_points_per_line = 2",
            "a = { b = { c = { d = 1 } } }",
            "x = 1\nx = 2",
            "\"\" = 1",
            "[a.b.c.d.e.f.g]",
        ],
    };

    pub const JSON: Format = Format {
        open: "[",
        close: "]",
        lines: &[
            "\"format\": \"gauge-dataset/1\",",
            "\"captures\": [],",
            "\"views\": [{\"id\": \"a\", \"led_image\": \"a.png\"}, {\"id\": \"a\", \"led_image\": \"a.png\"}],",
            "{\"id\": \"RH01-01\", \"feature\": \"\", \"laser_image\": \"\", \"led_image\": \"\"},",
            "\"robot\": {\"urdf\": \"/\"},",
            "\"sensor\": \"/dev/null\",",
            "\"nominal\": \"\",",
            "\"inner_corners\": [18446744073709551615, 2],",
            "\"square_mm\": 1e308,",
            "\"laser_surface_offset_mm\": -1e308,",
            "\"truth\": {\"frame\": \"base\", \"center_mm\": [1e308, 0, 0], \"normal\": [0, 0, 0], \"diameter_mm\": -1},",
            "\"flange_pose\": {\"position_mm\": [1e308, 0, 0], \"rotation_vector\": [1e308, 1e308, 0]},",
            "\"joints\": {\"shoulder_pan_joint\": 1e308},",
            "\"joints_deg\": {\"elbow_joint\": -1e308},",
            "\"cell\": \"\",",
            "\"request_id\": \"\",",
            "\"part_serial\": null,",
            "\"extra\": 1,",
            "\"feature\": \"PH009\",",
            "\"a\": {\"a\": {\"a\": {\"a\": {}}}},",
            "}",
            "]",
            ",",
        ],
    };

    pub const XML: Format = Format {
        open: "<a>",
        close: "</a>",
        lines: &[
            "<link name=\"extra\"/>",
            "<link name=\"tool0\"/>",
            "<joint name=\"j\" type=\"revolute\"><parent link=\"tool0\"/><child link=\"extra\"/><axis xyz=\"0 0 1\"/><limit lower=\"-1\" upper=\"1\" effort=\"1\" velocity=\"1\"/></joint>",
            "<joint name=\"loop\" type=\"fixed\"><parent link=\"tool0\"/><child link=\"base_link\"/></joint>",
            "<joint name=\"m\" type=\"continuous\"><parent link=\"tool0\"/><child link=\"extra\"/><axis xyz=\"1e308 1e308 0\"/><mimic joint=\"shoulder_pan_joint\" multiplier=\"1e308\" offset=\"nan\"/></joint>",
            "<origin xyz=\"1e308 0 0\" rpy=\"nan 0 inf\"/>",
            "<origin xyz=\"0 0\"/>",
            "<axis xyz=\"0 0 0\"/>",
            "<axis xyz=\"1e-320 0 0\"/>",
            "<axis xyz=\"1e308 1e308 1e308\"/>",
            "<limit lower=\"nan\" upper=\"inf\" effort=\"1\" velocity=\"1\"/>",
            "<limit lower=\"1\" upper=\"-1\" effort=\"1\" velocity=\"1\"/>",
            "<mimic joint=\"wrist_3_joint\"/>",
            "<!-- <joint> -->",
            "<![CDATA[ <robot> ]]>",
            "<!DOCTYPE robot [<!ENTITY a \"aaaaaaaaaa\"><!ENTITY b \"&a;&a;&a;&a;&a;&a;&a;&a;\">]>",
            "&b;",
            "</robot>",
            "<robot name=\"second\">",
        ],
    };
}

use mutate::{ByteOp, TextOp};

/// A file of the project or of `../shared`, when present.
fn seed_file(path: &Path) -> Option<String> {
    std::fs::read_to_string(path).ok()
}

/// The seeds of a reader: files under the project root and under `../shared` (when present).
fn seeds(own: &[&str], shared: &[&str]) -> Vec<(String, String)> {
    let root = common::root();
    let mut out: Vec<(String, String)> = own
        .iter()
        .map(|p| (p.to_string(), seed_file(&root.join(p)).unwrap_or_else(|| panic!("{p} missing"))))
        .collect();
    for p in shared {
        if let Some(path) = common::shared(p) {
            out.push((p.to_string(), seed_file(&path).unwrap_or_else(|| panic!("{p} unreadable"))));
        }
    }
    out
}

/// The lines of `text` that are not in `seed` (what the mutations made), for failure messages.
fn changes(seed: &str, text: &str) -> String {
    let old: BTreeSet<&str> = seed.lines().collect();
    let new: Vec<String> =
        text.lines().filter(|l| !old.contains(l)).take(12).map(|l| l.chars().take(160).collect()).collect();
    format!("{} bytes (seed {}), lines not in the seed: {new:?}", text.len(), seed.len())
}

/// A failure with the input that made it.
fn with_input(result: TestCaseResult, seed: &str, text: &str) -> TestCaseResult {
    result.map_err(|e| TestCaseError::fail(format!("{e}\n  input: {}", changes(seed, text))))
}

/// The origin named in messages by the reader properties.
const ORIGIN: &str = "fuzzed/input.file";

// ---------------------------------------------------------------------------------------------
// 1. POST /v1/inspections: the multipart envelope, its parts and the meta JSON.
// ---------------------------------------------------------------------------------------------

/// The body limit of the fuzzed service: above two black 16-bit TIFFs of the sensor's size,
/// below the longest strings.
const BODY_LIMIT: usize = 8 << 20;

/// The images a part may carry.
#[derive(Debug, Clone)]
enum ImageSeed {
    /// A black 1300 x 1030 8-bit PNG: decodes, has the sensor's size, measured and refused
    /// (`laser_image_black`, stored as an error).
    BlackPng,
    /// The same as a 16-bit TIFF.
    BlackTiff16,
    /// A 16 x 12 16-bit PNG (not the sensor's size).
    SmallPng16,
    /// A PNG whose IHDR says 100000 x 100000.
    Forged,
    /// Nothing.
    Empty,
}

struct HttpImages {
    black_png: Vec<u8>,
    black_tiff16: Vec<u8>,
    small_png16: Vec<u8>,
    forged: Vec<u8>,
}

fn http_images() -> &'static HttpImages {
    static IMAGES: OnceLock<HttpImages> = OnceLock::new();
    IMAGES.get_or_init(|| HttpImages {
        black_png: images::encode(image::DynamicImage::new_luma8(1300, 1030), image::ImageFormat::Png),
        black_tiff16: images::encode(image::DynamicImage::new_luma16(1300, 1030), image::ImageFormat::Tiff),
        small_png16: images::seed(images::Kind::Png16),
        forged: images::forge_png(&images::seed(images::Kind::Png8), 100_000, 100_000),
    })
}

impl ImageSeed {
    fn bytes(&self) -> Vec<u8> {
        let i = http_images();
        match self {
            ImageSeed::BlackPng => i.black_png.clone(),
            ImageSeed::BlackTiff16 => i.black_tiff16.clone(),
            ImageSeed::SmallPng16 => i.small_png16.clone(),
            ImageSeed::Forged => i.forged.clone(),
            ImageSeed::Empty => Vec::new(),
        }
    }
}

/// The meta JSON objects of valid requests: each pose form, several request ids.
fn meta_seeds() -> Vec<String> {
    let joints = json!({"shoulder_pan_joint": 0.1, "shoulder_lift_joint": -1.2, "elbow_joint": 1.3,
        "wrist_1_joint": -1.6, "wrist_2_joint": -1.57, "wrist_3_joint": 0.0});
    let joints_deg = json!({"shoulder_pan_joint": 5.0, "shoulder_lift_joint": -70.0, "elbow_joint": 75.0,
        "wrist_1_joint": -90.0, "wrist_2_joint": -90.0, "wrist_3_joint": 0.0});
    let metas = [
        json!({"request_id": "r1", "cell": "c1", "part_serial": "S1", "feature": "PH001", "joints": joints}),
        json!({"request_id": "r2", "cell": "c1", "feature": "PH002", "joints_deg": joints_deg}),
        json!({"request_id": "r3", "cell": "c2", "part_serial": "S2", "feature": "PH003",
            "flange_pose": {"position_mm": [700.0, 0.0, 400.0], "quaternion_wxyz": [0.0, 1.0, 0.0, 0.0]}}),
        json!({"request_id": "r4", "feature": "PH004", "flange_pose": {"frame_link": "base", "flange_link": "tool0",
            "position_mm": [-700.0, 0.0, 400.0], "kuka_abc_deg": [180.0, 0.0, 180.0]}}),
        json!({"request_id": "r5", "cell": "c1", "part_serial": "S3", "feature": "PH005",
            "flange_pose": {"position_mm": [700.0, 100.0, 420.0], "fanuc_wpr_deg": [180.0, 0.0, 0.0]}}),
        json!({"request_id": "r1", "cell": "c3", "feature": "PH006",
            "flange_pose": {"position_mm": [650.0, 90.0, 450.0], "rotation_vector": [std::f64::consts::PI, 0.0, 0.0]}}),
    ];
    metas.iter().map(|m| serde_json::to_string_pretty(m).unwrap()).collect()
}

/// What a part carries.
#[derive(Debug, Clone)]
enum Content {
    /// An image, mutated.
    Image(ImageSeed, Vec<ByteOp>),
    /// A meta seed, mutated.
    Meta(Index, Vec<TextOp>),
}

/// One part of the multipart body.
#[derive(Debug, Clone)]
struct Part {
    name: Option<String>,
    /// Extra header text after the name (`; filename=…`, a `Content-Type` line).
    extra: Option<Index>,
    content: Content,
}

const PART_EXTRAS: &[&str] = &[
    "",
    "; filename=\"a.png\"",
    "\r\nContent-Type: image/png",
    "; filename=\"\"\r\nContent-Type: application/octet-stream",
    "; filename*=UTF-8''%F0%9F%A6%80.tif",
    "\r\nContent-Type: application/json; charset=utf-8",
    "\r\nContent-Transfer-Encoding: base64",
];

const PART_NAMES: &[&str] = &["laser", "led", "meta", "LASER", "Meta", "meta ", "", "images", "led\u{e9}", "me\"ta"];

/// The whole request.
#[derive(Debug, Clone)]
struct Post {
    parts: Vec<Part>,
    /// The Content-Type header: the right one (`None`), or one of [`content_types`], most of
    /// them wrong in some way.
    content_type: Option<Index>,
    /// Byte mutations of the whole body.
    body_ops: Vec<ByteOp>,
}

const BOUNDARY: &str = "fuzz-boundary-8d0c4e";

fn content_types() -> Vec<Option<String>> {
    vec![
        Some(format!("multipart/form-data; boundary={BOUNDARY}")),
        Some(format!("multipart/form-data; boundary=\"{BOUNDARY}\"")),
        Some(format!("MULTIPART/FORM-DATA; BOUNDARY={BOUNDARY}")),
        Some("multipart/form-data".into()),
        Some("multipart/form-data; boundary=other".into()),
        Some(format!("multipart/form-data; boundary={}", "b".repeat(200))),
        Some("application/json".into()),
        Some(String::new()),
        None,
    ]
}

fn image_seed() -> impl Strategy<Value = ImageSeed> {
    prop_oneof![
        6 => Just(ImageSeed::BlackPng),
        2 => Just(ImageSeed::BlackTiff16),
        2 => Just(ImageSeed::SmallPng16),
        1 => Just(ImageSeed::Forged),
        1 => Just(ImageSeed::Empty),
    ]
}

fn image_content() -> impl Strategy<Value = Content> {
    let ops = prop_oneof![3 => Just(Vec::new()), 1 => prop::collection::vec(mutate::byte_op(), 1..4)];
    (image_seed(), ops).prop_map(|(s, o)| Content::Image(s, o))
}

fn meta_content() -> impl Strategy<Value = Content> {
    let ops = prop_oneof![
        2 => Just(Vec::new()),
        3 => mutate::text_op().prop_map(|op| vec![op]),
        1 => prop::collection::vec(mutate::text_op(), 2..5),
    ];
    (any::<Index>(), ops).prop_map(|(i, o)| Content::Meta(i, o))
}

fn part(name: &'static str, content: impl Strategy<Value = Content>) -> impl Strategy<Value = Part> {
    let extra = prop_oneof![3 => Just(None), 1 => any::<Index>().prop_map(Some)];
    (content, extra).prop_map(move |(content, extra)| Part { name: Some(name.into()), extra, content })
}

/// Part-level changes of the canonical `laser, led, meta`.
#[derive(Debug, Clone)]
enum PartOp {
    Drop(Index),
    Dup(Index),
    Rename(Index, Option<Index>),
    Swap(Index, Index),
}

fn part_op() -> impl Strategy<Value = PartOp> {
    prop_oneof![
        any::<Index>().prop_map(PartOp::Drop),
        any::<Index>().prop_map(PartOp::Dup),
        (any::<Index>(), prop::option::weighted(0.9, any::<Index>())).prop_map(|(i, n)| PartOp::Rename(i, n)),
        (any::<Index>(), any::<Index>()).prop_map(|(a, b)| PartOp::Swap(a, b)),
    ]
}

fn apply_part_op(parts: &mut Vec<Part>, op: &PartOp) {
    if parts.is_empty() {
        return;
    }
    let n = parts.len();
    match op {
        PartOp::Drop(i) => drop(parts.remove(i.index(n))),
        PartOp::Dup(i) => parts.push(parts[i.index(n)].clone()),
        PartOp::Rename(i, name) => parts[i.index(n)].name = name.as_ref().map(|k| k.get(PART_NAMES).to_string()),
        PartOp::Swap(a, b) => parts.swap(a.index(n), b.index(n)),
    }
}

fn post() -> impl Strategy<Value = Post> {
    let canonical = (part("laser", image_content()), part("led", image_content()), part("meta", meta_content()));
    let part_ops = prop_oneof![3 => Just(Vec::new()), 1 => prop::collection::vec(part_op(), 1..3)];
    let content_type = prop::option::weighted(0.15, any::<Index>());
    let body_ops = prop_oneof![5 => Just(Vec::new()), 1 => prop::collection::vec(mutate::byte_op(), 1..4)];
    (canonical, part_ops, content_type, body_ops).prop_map(|((laser, led, meta), ops, content_type, body_ops)| {
        let mut parts = vec![laser, led, meta];
        ops.iter().for_each(|op| apply_part_op(&mut parts, op));
        Post { parts, content_type, body_ops }
    })
}

impl Post {
    fn body(&self) -> Vec<u8> {
        let metas = meta_seeds();
        let mut body = Vec::new();
        for p in &self.parts {
            let disposition = match &p.name {
                Some(n) => format!("form-data; name=\"{n}\""),
                None => "form-data".into(),
            };
            let head = format!(
                "--{BOUNDARY}\r\nContent-Disposition: {disposition}{}\r\n\r\n",
                p.extra.map_or("", |e| *e.get(PART_EXTRAS))
            );
            body.extend_from_slice(head.as_bytes());
            body.extend(match &p.content {
                Content::Image(seed, ops) => {
                    let mut bytes = seed.bytes();
                    ops.iter().for_each(|op| mutate::apply_bytes(&mut bytes, op));
                    bytes
                }
                Content::Meta(i, ops) => mutate::apply(i.get::<String>(&metas), ops, &mutate::JSON),
            });
            body.extend_from_slice(b"\r\n");
        }
        body.extend_from_slice(format!("--{BOUNDARY}--\r\n").as_bytes());
        self.body_ops.iter().for_each(|op| mutate::apply_bytes(&mut body, op));
        body
    }

    fn request(&self, body: Vec<u8>) -> Request<Body> {
        let mut r = Request::post("/v1/inspections");
        let content_type = match self.content_type {
            None => Some(format!("multipart/form-data; boundary={BOUNDARY}")),
            Some(i) => i.get(&content_types()).clone(),
        };
        if let Some(ct) = content_type {
            r = r.header("content-type", ct);
        }
        r.body(Body::from(body)).unwrap()
    }

    /// The kind the envelope alone decides (parts in order: an unknown or repeated name
    /// first, then a missing one), when the envelope is intact.
    fn expected_kind(&self, body_len: usize) -> Option<&'static str> {
        let envelope_intact = self.content_type.is_none_or(|i| i.index(content_types().len()) <= 2);
        if !self.body_ops.is_empty() || !envelope_intact || body_len > BODY_LIMIT {
            return None;
        }
        let mut seen = BTreeSet::new();
        for p in &self.parts {
            let name = p.name.as_deref()?;
            if !name.chars().all(|c| c.is_ascii_alphanumeric() || c == ' ') {
                return None;
            }
            if !["laser", "led", "meta"].contains(&name) {
                return Some("unknown_part");
            }
            if !seen.insert(name) {
                return Some("duplicate_part");
            }
        }
        (seen.len() < 3).then_some("missing_part")
    }
}

/// The service as `serve` builds it, on a fresh SQLite file, without tokens.
async fn fuzz_app(name: &str) -> axum::Router {
    let root = common::root();
    let dir = common::temp_dir(&format!("fuzz-{name}"));
    let store = Arc::new(SqliteStore::open(&dir.join("h.db"), OpenMode::Migrate).await.unwrap());
    let calibration = StoredCalibration {
        sensor_toml: std::fs::read_to_string(root.join("calib/sensor.toml")).unwrap(),
        urdf: std::fs::read_to_string(root.join("calib/robot.urdf")).unwrap(),
    };
    holesight::store::InspectionStore::put_calibration(&*store, "cal", &calibration).await.unwrap();
    let parts = InspectorParts {
        calib: common::calib("sensor.toml"),
        robot: Robot::load(&root.join("calib/robot.urdf"), "base_link", "sensor_optical_frame", "tool0").unwrap(),
        plan: FeaturePlan::load(&root.join("calib/features.toml")).unwrap(),
        calibration_hash: "cal".into(),
        store,
        images: holesight::store::Images::Folder(ImageStore::open(&dir.join("images")).unwrap()),
        limits: Limits {
            workers: NonZeroUsize::new(2).unwrap(),
            request_timeout: Duration::from_secs(60),
            max_image_pixels: holesight::settings::DEFAULT_MAX_IMAGE_PIXELS as u64,
        },
        gates: QualityGates::default(),
    };
    let state = holesight::api::AppState {
        inspector: Arc::new(Inspector::new(parts)),
        tokens: Vec::new(),
        max_body_bytes: BODY_LIMIT,
        metrics: Default::default(),
    };
    holesight::api::router(Arc::new(state))
}

/// Status, content type and body of a request to the router.
async fn call(router: &axum::Router, request: Request<Body>) -> (StatusCode, String, Vec<u8>) {
    let response = router.clone().oneshot(request).await.unwrap();
    let status = response.status();
    let content_type =
        response.headers().get("content-type").map(|v| v.to_str().unwrap_or("?").to_string()).unwrap_or_default();
    let body = response.into_body().collect().await.unwrap().to_bytes().to_vec();
    (status, content_type, body)
}

/// What the `detail` of a refusal of this kind must start with or contain: the part.
fn names_its_part(kind: &str, detail: &str) -> bool {
    let image = detail.starts_with("laser image: ") || detail.starts_with("LED image: ");
    match kind {
        "multipart" => detail.contains("multipart/form-data"),
        "missing_part" | "duplicate_part" => {
            ["laser", "led", "meta"].iter().any(|p| detail.contains(&format!("the {p} part")))
        }
        "unknown_part" => detail.starts_with("unknown part ") && detail.contains("(laser, led, meta)"),
        "bad_json" | "bad_pose" | "unknown_feature" => detail.starts_with("meta: "),
        "image_decode" | "image_too_large" => image,
        "conflict" => detail.starts_with("request_id "),
        "too_large" => detail.starts_with("request body larger than allowed"),
        _ => false,
    }
}

/// The property of one answer: never 5xx; a refusal is a problem document naming its part.
fn check_answer(
    post: &Post,
    body_len: usize,
    (status, content_type, body): (StatusCode, String, Vec<u8>),
) -> TestCaseResult {
    let text = String::from_utf8_lossy(&body);
    prop_assert!(!status.is_server_error(), "{status}: {text}");
    let json: Value =
        serde_json::from_slice(&body).map_err(|e| TestCaseError::fail(format!("{status} {e}: {text}")))?;
    if status == StatusCode::CREATED {
        prop_assert!(json["id"].is_i64() && json["verdict"].is_string(), "201 without id or verdict: {text}");
        return Ok(());
    }
    prop_assert!(content_type == "application/problem+json", "{status} as {content_type}: {text}");
    prop_assert!(json["status"] == status.as_u16(), "status field differs: {text}");
    let kind = json["kind"].as_str().unwrap_or("");
    if status == StatusCode::UNPROCESSABLE_ENTITY {
        prop_assert!(
            json["stage"].is_string() && !kind.is_empty() && json["inspection_id"].is_i64(),
            "422 without stage: {text}"
        );
        return Ok(());
    }
    let detail = json["detail"].as_str().unwrap_or("");
    prop_assert!(names_its_part(kind, detail), "{status} kind {kind:?} does not name its part: {detail:?}");
    let expected_status = match kind {
        "conflict" => StatusCode::CONFLICT,
        "too_large" => StatusCode::PAYLOAD_TOO_LARGE,
        _ => StatusCode::BAD_REQUEST,
    };
    prop_assert!(status == expected_status, "kind {kind} answered {status}");
    if let Some(expected) = post.expected_kind(body_len) {
        prop_assert!(kind == expected, "expected {expected}, got {kind}: {detail}");
    }
    Ok(())
}

#[test]
fn post_inspections_never_answers_5xx_and_names_the_part() {
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap();
    let router = rt.block_on(fuzz_app("post"));
    let outcomes = std::sync::Mutex::new(BTreeMap::<String, usize>::new());
    fuzz("post_inspections", 256, post(), |post| {
        let body = post.body();
        let len = body.len();
        let answer = rt.block_on(call(&router, post.request(body)));
        let kind = serde_json::from_slice::<Value>(&answer.2).ok().and_then(|v| v["kind"].as_str().map(String::from));
        *outcomes.lock().unwrap().entry(format!("{} {}", answer.0.as_u16(), kind.unwrap_or_default())).or_default() +=
            1;
        check_answer(&post, len, answer)
    });
    eprintln!("fuzz post_inspections: answers {:?}", outcomes.lock().unwrap());
}

// ---------------------------------------------------------------------------------------------
// 2. PNG and TIFF decoding as the measurement calls it.
// ---------------------------------------------------------------------------------------------

/// Valid small images, and structure-aware forgeries of them.
mod images {
    use super::*;
    use image::{DynamicImage, ImageBuffer, ImageFormat, Luma, Rgb, Rgba};

    #[derive(Debug, Clone, Copy)]
    pub enum Kind {
        Png8,
        Png16,
        PngRgb8,
        Tiff8,
        Tiff16,
        TiffRgba16,
    }

    pub fn encode(img: DynamicImage, format: ImageFormat) -> Vec<u8> {
        let mut out = std::io::Cursor::new(Vec::new());
        img.write_to(&mut out, format).expect("encoding to memory");
        out.into_inner()
    }

    /// A 16 x 12 image of a gradient and a bright spot.
    pub fn seed(kind: Kind) -> Vec<u8> {
        let (w, h) = (16, 12);
        let v = |x: u32, y: u32| ((x * 37 + y * 11) % 251 + if (x, y) == (5, 6) { 4 } else { 0 }) as u16;
        let grey16 = ImageBuffer::from_fn(w, h, |x, y| Luma([v(x, y) * 257]));
        let grey8 = ImageBuffer::from_fn(w, h, |x, y| Luma([v(x, y) as u8]));
        match kind {
            Kind::Png8 => encode(DynamicImage::ImageLuma8(grey8), ImageFormat::Png),
            Kind::Png16 => encode(DynamicImage::ImageLuma16(grey16), ImageFormat::Png),
            Kind::PngRgb8 => {
                let rgb = ImageBuffer::from_fn(w, h, |x, y| Rgb([v(x, y) as u8, 3, (255 - v(x, y)) as u8]));
                encode(DynamicImage::ImageRgb8(rgb), ImageFormat::Png)
            }
            Kind::Tiff8 => encode(DynamicImage::ImageLuma8(grey8), ImageFormat::Tiff),
            Kind::Tiff16 => encode(DynamicImage::ImageLuma16(grey16), ImageFormat::Tiff),
            Kind::TiffRgba16 => {
                let rgba = ImageBuffer::from_fn(w, h, |x, y| Rgba([v(x, y) * 257, 7, 9, 65535]));
                encode(DynamicImage::ImageRgba16(rgba), ImageFormat::Tiff)
            }
        }
    }

    /// CRC-32 of PNG chunks.
    pub fn crc32(bytes: &[u8]) -> u32 {
        let mut crc = !0u32;
        for &b in bytes {
            crc ^= u32::from(b);
            for _ in 0..8 {
                crc = if crc & 1 == 1 { (crc >> 1) ^ 0xEDB8_8320 } else { crc >> 1 };
            }
        }
        !crc
    }

    /// The chunks of a PNG: (start of the length field, data length).
    pub fn png_chunks(png: &[u8]) -> Vec<(usize, usize)> {
        let mut out = Vec::new();
        let mut at = 8;
        while at + 12 <= png.len() {
            let len = u32::from_be_bytes(png[at..at + 4].try_into().unwrap()) as usize;
            if at + 12 + len > png.len() {
                break;
            }
            out.push((at, len));
            at += 12 + len;
        }
        out
    }

    /// Recomputes the CRC of the chunk at `at` (the decoder then looks past the checksum).
    pub fn fix_crc(png: &mut [u8], at: usize, len: usize) {
        let crc = crc32(&png[at + 4..at + 8 + len]);
        png[at + 8 + len..at + 12 + len].copy_from_slice(&crc.to_be_bytes());
    }

    /// The PNG with its IHDR saying `width x height`, CRC fixed.
    pub fn forge_png(png: &[u8], width: u32, height: u32) -> Vec<u8> {
        let mut out = png.to_vec();
        out[16..20].copy_from_slice(&width.to_be_bytes());
        out[20..24].copy_from_slice(&height.to_be_bytes());
        fix_crc(&mut out, 8, 13);
        out
    }

    /// A zlib stream that inflates to 16 MiB of zeros (the pixel data of a black PNG).
    pub fn zlib_bomb() -> &'static [u8] {
        static BOMB: OnceLock<Vec<u8>> = OnceLock::new();
        BOMB.get_or_init(|| {
            let png = encode(DynamicImage::new_luma8(4096, 4096), ImageFormat::Png);
            let idat = png_chunks(&png).into_iter().filter(|&(at, _)| &png[at + 4..at + 8] == b"IDAT");
            idat.flat_map(|(at, len)| png[at + 8..at + 8 + len].to_vec()).collect()
        })
    }

    /// The IFD entries of a little-endian TIFF: offsets of each 12-byte entry.
    pub fn tiff_entries(tiff: &[u8]) -> Vec<usize> {
        let word = |at: usize| tiff.get(at..at + 4).map(|b| u32::from_le_bytes(b.try_into().unwrap()) as usize);
        let Some(ifd) = word(4) else { return Vec::new() };
        let Some(n) = tiff.get(ifd..ifd + 2).map(|b| u16::from_le_bytes([b[0], b[1]]) as usize) else {
            return Vec::new();
        };
        (0..n).map(|i| ifd + 2 + 12 * i).filter(|&e| e + 12 <= tiff.len()).collect()
    }

    /// Sets a TIFF entry of this tag to one LONG value.
    pub fn set_tiff_tag(tiff: &mut [u8], tag: u16, value: u32) {
        for e in tiff_entries(tiff) {
            if u16::from_le_bytes([tiff[e], tiff[e + 1]]) == tag {
                tiff[e + 2..e + 4].copy_from_slice(&4u16.to_le_bytes());
                tiff[e + 4..e + 8].copy_from_slice(&1u32.to_le_bytes());
                tiff[e + 8..e + 12].copy_from_slice(&value.to_le_bytes());
            }
        }
    }
}

/// A structure-aware mutation of a PNG or TIFF file.
#[derive(Debug, Clone)]
enum ImageOp {
    /// Bytes anywhere.
    Bytes(ByteOp),
    /// New dimensions in the header (IHDR with its CRC, or the TIFF width and length tags).
    Dims(u32, u32),
    /// PNG: one IHDR byte (bit depth, colour type, compression, filter, interlace) set, CRC fixed.
    Ihdr(Index, u8),
    /// PNG: bytes of a chunk's data mutated, its CRC fixed.
    ChunkData(Index, ByteOp),
    /// PNG: a chunk's length field set (not covered by the CRC).
    ChunkLength(Index, u32),
    /// PNG: a chunk removed or doubled.
    DropChunk(Index),
    DupChunk(Index),
    /// TIFF: one field of one IFD entry (type, count or value) set.
    TiffEntry(Index, Index, u32),
    /// TIFF: the offset of the next IFD set (0 ends the list; others loop or point off).
    NextIfd(u32),
    /// PNG: a compressed chunk (`iCCP`, `zTXt`, `iTXt`) that inflates to 16 MiB, before the
    /// pixels (a decompression bomb in the header).
    Bomb(usize),
}

fn extreme_u32() -> impl Strategy<Value = u32> {
    prop_oneof![
        prop::sample::select(vec![
            0u32,
            1,
            2,
            3,
            4,
            8,
            16,
            17,
            32,
            64,
            255,
            256,
            65535,
            65536,
            100_000,
            1 << 31,
            u32::MAX
        ]),
        any::<u32>(),
    ]
}

fn image_op() -> impl Strategy<Value = ImageOp> {
    prop_oneof![
        3 => mutate::byte_op().prop_map(ImageOp::Bytes),
        2 => (extreme_u32(), extreme_u32()).prop_map(|(w, h)| ImageOp::Dims(w, h)),
        1 => (any::<Index>(), prop::sample::select(vec![0u8, 1, 2, 3, 4, 6, 7, 8, 16, 32, 255])).prop_map(|(i, v)| ImageOp::Ihdr(i, v)),
        3 => (any::<Index>(), mutate::byte_op()).prop_map(|(i, op)| ImageOp::ChunkData(i, op)),
        1 => (any::<Index>(), extreme_u32()).prop_map(|(i, v)| ImageOp::ChunkLength(i, v)),
        1 => any::<Index>().prop_map(ImageOp::DropChunk),
        1 => any::<Index>().prop_map(ImageOp::DupChunk),
        3 => (any::<Index>(), any::<Index>(), extreme_u32()).prop_map(|(e, f, v)| ImageOp::TiffEntry(e, f, v)),
        1 => extreme_u32().prop_map(ImageOp::NextIfd),
        1 => (0usize..3).prop_map(ImageOp::Bomb),
    ]
}

fn apply_png_op(png: &mut Vec<u8>, op: &ImageOp) {
    let chunks = images::png_chunks(png);
    if chunks.is_empty() {
        return;
    }
    let pick = |i: &Index| chunks[i.index(chunks.len())];
    match op {
        ImageOp::Dims(w, h) if png.len() >= 33 => *png = images::forge_png(png, *w, *h),
        ImageOp::Ihdr(i, v) if png.len() >= 33 => {
            png[24 + i.index(5)] = *v;
            images::fix_crc(png, 8, 13);
        }
        ImageOp::ChunkData(i, byte_op) => {
            let (at, len) = pick(i);
            let mut data = png[at + 8..at + 8 + len].to_vec();
            mutate::apply_bytes(&mut data, byte_op);
            let mut chunk = (data.len() as u32).to_be_bytes().to_vec();
            chunk.extend_from_slice(&png[at + 4..at + 8]);
            chunk.extend_from_slice(&data);
            chunk.extend_from_slice(&images::crc32(&chunk[4..]).to_be_bytes());
            png.splice(at..at + 12 + len, chunk);
        }
        ImageOp::ChunkLength(i, v) => png[pick(i).0..pick(i).0 + 4].copy_from_slice(&v.to_be_bytes()),
        ImageOp::DropChunk(i) => {
            let (at, len) = pick(i);
            png.drain(at..at + 12 + len);
        }
        ImageOp::DupChunk(i) => {
            let (at, len) = pick(i);
            let chunk = png[at..at + 12 + len].to_vec();
            png.splice(at..at, chunk);
        }
        ImageOp::Bomb(kind) if png.len() >= 33 => {
            let (name, head): (&[u8; 4], &[u8]) =
                [(b"iCCP", &b"icc\0\0"[..]), (b"zTXt", &b"Comment\0\0"[..]), (b"iTXt", &b"Comment\0\x01\0\0\0"[..])]
                    [*kind % 3];
            let data = [head, images::zlib_bomb()].concat();
            let mut chunk = (data.len() as u32).to_be_bytes().to_vec();
            chunk.extend_from_slice(name);
            chunk.extend_from_slice(&data);
            chunk.extend_from_slice(&images::crc32(&chunk[4..]).to_be_bytes());
            png.splice(33..33, chunk);
        }
        _ => {}
    }
}

fn apply_tiff_op(tiff: &mut [u8], op: &ImageOp) {
    let entries = images::tiff_entries(tiff);
    match op {
        ImageOp::Dims(w, h) => {
            images::set_tiff_tag(tiff, 256, *w);
            images::set_tiff_tag(tiff, 257, *h);
        }
        ImageOp::TiffEntry(e, field, v) if !entries.is_empty() => {
            let at = entries[e.index(entries.len())];
            match field.index(3) {
                0 => tiff[at + 2..at + 4].copy_from_slice(&(*v as u16).to_le_bytes()),
                1 => tiff[at + 4..at + 8].copy_from_slice(&v.to_le_bytes()),
                _ => tiff[at + 8..at + 12].copy_from_slice(&v.to_le_bytes()),
            }
        }
        ImageOp::NextIfd(v) => {
            if let Some(&last) = entries.last() {
                if last + 16 <= tiff.len() {
                    tiff[last + 12..last + 16].copy_from_slice(&v.to_le_bytes());
                }
            }
        }
        _ => {}
    }
}

/// An image file to decode: a seed and its mutations.
#[derive(Debug, Clone)]
struct ImageCase {
    kind: images::Kind,
    ops: Vec<ImageOp>,
    max_pixels: u64,
    role: ImageRole,
}

impl ImageCase {
    fn bytes(&self) -> Vec<u8> {
        let mut bytes = images::seed(self.kind);
        let png = bytes.starts_with(b"\x89PNG");
        for op in &self.ops {
            match op {
                ImageOp::Bytes(b) => mutate::apply_bytes(&mut bytes, b),
                _ if png => apply_png_op(&mut bytes, op),
                _ => apply_tiff_op(&mut bytes, op),
            }
        }
        bytes
    }
}

fn image_case() -> impl Strategy<Value = ImageCase> {
    use images::Kind;
    let kind =
        prop::sample::select(vec![Kind::Png8, Kind::Png16, Kind::PngRgb8, Kind::Tiff8, Kind::Tiff16, Kind::TiffRgba16]);
    let ops = prop_oneof![1 => Just(Vec::new()), 12 => prop::collection::vec(image_op(), 1..4)];
    let max_pixels =
        prop::sample::select(vec![100u64, 4096, 1 << 16, holesight::settings::DEFAULT_MAX_IMAGE_PIXELS as u64]);
    let role = prop_oneof![Just(ImageRole::Laser), Just(ImageRole::Led)];
    (kind, ops, max_pixels, role).prop_map(|(kind, ops, max_pixels, role)| ImageCase { kind, ops, max_pixels, role })
}

/// The most heap a decode under `max_pixels` may hold: the decoder's allocation limit
/// (`16 * max_pixels`, at least 1 MiB), the grey levels (`f32` per pixel, and the 16-bit
/// luma they come from), the input itself, and 1 MiB for the decoders' own state.
fn decode_heap_bound(max_pixels: u64, input: usize) -> usize {
    let limit = (max_pixels.saturating_mul(16)).max(1 << 20) as usize;
    limit + 6 * max_pixels as usize + 2 * input + (1 << 20)
}

fn check_decoded(case: &ImageCase, input: usize, (result, peak): (Result<Gray, ImageError>, usize)) -> TestCaseResult {
    let bound = decode_heap_bound(case.max_pixels, input);
    prop_assert!(peak <= bound, "decoding held {peak} bytes, more than {bound}");
    match result {
        Ok(g) => {
            prop_assert!((g.width * g.height) as u64 <= case.max_pixels, "{} x {} over the limit", g.width, g.height);
            prop_assert!(
                g.data.len() == g.width * g.height && g.width > 0 && g.height > 0,
                "{} x {} with {} values",
                g.width,
                g.height,
                g.data.len()
            );
            prop_assert!(g.full_scale == 255.0 || g.full_scale == 65535.0, "full scale {}", g.full_scale);
            prop_assert!(g.data.iter().all(|v| (0.0..=g.full_scale).contains(v)), "grey levels out of range");
        }
        Err(e) => {
            let role = case.role.to_string();
            prop_assert!(e.to_string().starts_with(&format!("{role}: ")), "error does not name the image: {e}");
            if let ImageError::TooLarge { width, height, max_pixels, .. } = e {
                prop_assert!(
                    u64::from(width) * u64::from(height) > max_pixels,
                    "{width} x {height} refused under {max_pixels}"
                );
            }
            prop_assert!(!matches!(e, ImageError::SizeMismatch { .. }), "decode does not compare sizes: {e}");
        }
    }
    Ok(())
}

#[test]
fn decoding_is_ok_or_a_typed_error_and_stays_within_the_pixel_limit() {
    fuzz("image_decode", 256, image_case(), |case| {
        let bytes = case.bytes();
        let decoded = heap::peak_during(|| Gray::decode(&bytes, case.role, case.max_pixels));
        if case.ops.is_empty() {
            prop_assert!(decoded.0.is_ok() || case.max_pixels < 16 * 12, "a valid image refused: {:?}", decoded.0);
        }
        check_decoded(&case, bytes.len(), decoded)
    });
}

// ---------------------------------------------------------------------------------------------
// 3. The readers of files.
// ---------------------------------------------------------------------------------------------

/// A text case: which seed, and its mutations.
fn text_case(n_seeds: usize) -> impl Strategy<Value = (usize, Vec<TextOp>)> {
    (0..n_seeds, mutate::text_ops())
}

fn all_finite(values: &[f64]) -> bool {
    values.iter().all(|v| v.is_finite())
}

fn check_calibration(result: Result<SensorCalibration, holesight::calib::CalibError>) -> TestCaseResult {
    match result {
        Ok(c) => {
            let cam = &c.camera;
            prop_assert!(cam.width > 0 && cam.height > 0, "empty image size");
            prop_assert!(all_finite(&[cam.fx, cam.fy, cam.cx, cam.cy]) && all_finite(&cam.distortion), "{cam:?}");
            for plane in &c.lasers {
                prop_assert!((plane.normal.norm() - 1.0).abs() < 1e-9 && plane.offset_mm.is_finite(), "{plane:?}");
            }
            prop_assert!(c.to_toml().is_ok(), "an accepted calibration cannot be written: {:?}", c.to_toml());
            if let Some(cov) = &c.covariance {
                let n = cov.parameters.len();
                prop_assert!(
                    cov.covariance.shape() == (n, n),
                    "{n} parameters, covariance {:?}",
                    cov.covariance.shape()
                );
                prop_assert!(cov.covariance.iter().all(|v| v.is_finite()), "a non-finite covariance accepted");
                prop_assert!((0..n).all(|i| cov.covariance[(i, i)] >= 0.0), "a negative variance accepted");
            }
        }
        Err(e) => {
            let text = e.to_string();
            prop_assert!(text.starts_with(&format!("sensor calibration {ORIGIN}: ")), "does not name the file: {text}");
        }
    }
    Ok(())
}

#[test]
fn the_sensor_calibration_reader_refuses_naming_the_file() {
    let seeds = seeds(
        &["calib/sensor.toml", "calib/sensor-wd150.toml", "tests/data/sensor-calibrated.toml"],
        &["datasets/sample-mitsuba/sensor/sensor.toml", "datasets/sample-mitsuba/calib/sensor-nominal.toml"],
    );
    fuzz("sensor_calibration", 256, text_case(seeds.len()), |(i, ops)| {
        let text = mutate::apply_text(&seeds[i].1, &ops, &mutate::TOML);
        let result = SensorCalibration::from_toml(&text, ORIGIN);
        if ops.is_empty() {
            prop_assert!(result.is_ok(), "{} refused: {:?}", seeds[i].0, result.err());
        }
        with_input(check_calibration(result), &seeds[i].1, &text)
    });
}

/// Joint positions within each joint's limits (0 when allowed).
fn joints_within_limits(robot: &Robot) -> BTreeMap<String, f64> {
    robot
        .base_from_sensor_chain
        .input_joints()
        .map(|j| {
            let q = if j.lower <= 0.0 && 0.0 <= j.upper { 0.0 } else { 0.5 * j.lower + 0.5 * j.upper };
            (j.name.clone(), q)
        })
        .collect()
}

fn check_robot(text: &str) -> TestCaseResult {
    let model = match UrdfModel::from_str(text, ORIGIN) {
        Ok(m) => m,
        Err(e) => {
            prop_assert!(e.to_string().starts_with(&format!("URDF {ORIGIN}: ")), "does not name the file: {e}");
            return Ok(());
        }
    };
    let robot = match Robot::from_model(model, "base_link", "sensor_optical_frame", "tool0") {
        Ok(r) => r,
        Err(e) => {
            prop_assert!(e.to_string().starts_with(&format!("URDF {ORIGIN}: ")), "does not name the file: {e}");
            return Ok(());
        }
    };
    for j in &robot.base_from_sensor_chain.joints {
        prop_assert!((j.axis.norm() - 1.0).abs() < 1e-9, "joint {:?} axis {:?} is not a unit vector", j.name, j.axis);
        prop_assert!(!j.lower.is_nan() && !j.upper.is_nan(), "joint {:?} limits [{}, {}]", j.name, j.lower, j.upper);
    }
    match robot.frames(&RobotPose::Joints(joints_within_limits(&robot))) {
        Ok(f) => prop_assert!(f.base_from_sensor.translation.vector.iter().all(|v| v.is_finite()), "{f:?}"),
        Err(RobotError::OutOfLimits { lower, upper, .. }) => {
            prop_assert!(lower > upper, "a position within [{lower}, {upper}] refused")
        }
        Err(RobotError::OutOfReach { distance_mm, .. }) => {
            prop_assert!(distance_mm.is_finite(), "an accepted URDF gives a sensor pose that is not finite")
        }
        Err(e) => return Err(TestCaseError::fail(format!("a pose within the limits refused: {e}"))),
    }
    Ok(())
}

#[test]
fn the_urdf_reader_refuses_naming_the_file_and_what_it_accepts_moves() {
    let seeds = seeds(&["calib/robot.urdf"], &["robots/abb-irb2400/robot.urdf", "robots/fanuc-m10ia/robot.urdf"]);
    fuzz("urdf", 256, text_case(seeds.len()), |(i, ops)| {
        let text = mutate::apply_text(&seeds[i].1, &ops, &mutate::XML);
        if ops.is_empty() {
            let robot = UrdfModel::from_str(&text, ORIGIN)
                .and_then(|m| Robot::from_model(m, "base_link", "sensor_optical_frame", "tool0"));
            prop_assert!(robot.is_ok(), "{} refused: {:?}", seeds[i].0, robot.err());
        }
        with_input(check_robot(&text), &seeds[i].1, &text)
    });
}

fn check_plan(result: Result<FeaturePlan, holesight::plan::PlanError>) -> TestCaseResult {
    match result {
        Ok(plan) => {
            for f in &plan.features {
                let t = f.tolerance.clone();
                let numbers =
                    [&f.center_mm[..], &f.normal[..], &f.x_axis[..], &[f.diameter_mm, f.thickness_mm][..]].concat();
                prop_assert!(all_finite(&numbers), "feature {:?} accepted with a non-finite number: {f:?}", f.id);
                let tol =
                    t.map(|t| vec![t.position_mm, t.diameter_mm, t.normal_deg, t.surface_offset_mm.unwrap_or(1.0)]);
                prop_assert!(
                    all_finite(&tol.unwrap_or_default()),
                    "feature {:?} accepted with a non-finite tolerance",
                    f.id
                );
                let masters =
                    f.masters.iter().flat_map(|m| m.center_mm.unwrap_or_default().into_iter().chain(m.diameter_mm));
                prop_assert!(all_finite(&masters.collect::<Vec<_>>()), "feature {:?}: a master is not finite", f.id);
                let far = |c: &[f64; 3]| c.iter().map(|v| v * v).sum::<f64>().sqrt() > holesight::plan::MAX_PLAN_MM;
                let masters_far = f.masters.iter().any(|m| m.center_mm.is_some_and(|c| far(&c)));
                prop_assert!(!far(&f.center_mm) && !masters_far, "feature {:?} accepted beyond reach", f.id);
                let lengths = [f.diameter_mm, f.thickness_mm];
                prop_assert!(lengths.iter().all(|&l| l > 0.0 && l <= 50_000.0), "feature {:?}: {lengths:?}", f.id);
                let offset = f.tolerance.as_ref().and_then(|t| t.surface_offset_mm);
                prop_assert!(offset.is_none_or(|o| o > 0.0), "feature {:?}: surface offset {offset:?}", f.id);
                let (x, y) = f.in_plane_axes();
                prop_assert!(all_finite(&[x.norm(), y.norm()]), "feature {:?}: in-plane axes {x:?} {y:?}", f.id);
            }
        }
        Err(e) => {
            let text = e.to_string();
            prop_assert!(text.starts_with(&format!("feature plan {ORIGIN}: ")), "does not name the file: {text}");
            if let holesight::plan::PlanError::Feature { id, .. } = &e {
                prop_assert!(text.contains(&format!("feature {id:?}: ")), "does not name the feature: {text}");
            }
        }
    }
    Ok(())
}

#[test]
fn the_feature_plan_reader_refuses_naming_the_file_and_feature() {
    let seeds = seeds(&["calib/features.toml"], &[]);
    fuzz("feature_plan", 256, text_case(seeds.len()), |(i, ops)| {
        let text = mutate::apply_text(&seeds[i].1, &ops, &mutate::TOML);
        let result = FeaturePlan::from_toml(&text, ORIGIN);
        if ops.is_empty() {
            prop_assert!(result.is_ok(), "{} refused: {:?}", seeds[i].0, result.err());
        }
        with_input(check_plan(result), &seeds[i].1, &text)
    });
}

/// A folder with the files a dataset names beside its `dataset.json`.
fn dataset_dir(name: &str, files: &[(&str, &str)]) -> PathBuf {
    let dir = common::temp_dir(name);
    for (to, from) in files {
        let from = common::shared(from).unwrap_or_else(|| common::root().join("calib/sensor.toml"));
        std::fs::copy(from, dir.join(to)).unwrap();
    }
    dir
}

/// The message of a dataset error must start with the `dataset.json` path, and a field
/// error name the field.
fn check_dataset_error(dir: &Path, e: &holesight::dataset::DatasetError) -> TestCaseResult {
    let text = e.to_string();
    let path = dir.join("dataset.json").display().to_string();
    prop_assert!(text.starts_with(&format!("{path}: ")), "does not name the file: {text}");
    if let holesight::dataset::DatasetError::Field { field, .. } = e {
        prop_assert!(
            !field.is_empty() && text.contains(&format!("field {field}: ")),
            "does not name the field: {text}"
        );
    }
    Ok(())
}

/// The dataset seeds: `dataset.json` of the shared samples, or one written here.
fn dataset_seeds(sub: &[&str], fallback: Value) -> Vec<String> {
    let found: Vec<String> = sub.iter().filter_map(|s| common::shared(s)).filter_map(|p| seed_file(&p)).collect();
    if found.is_empty() { vec![serde_json::to_string_pretty(&fallback).unwrap()] } else { found }
}

#[test]
fn the_dataset_reader_refuses_naming_the_file_and_field() {
    let dir = dataset_dir(
        "fuzz-dataset",
        &[("sensor.toml", "datasets/sample-mitsuba/robot/sensor.toml"), ("robot.urdf", "robots/ur10e/robot.urdf")],
    );
    let fallback = json!({"format": "gauge-dataset/1", "name": "n", "sensor": "sensor.toml", "captures": [
        {"id": "a", "feature": "PH001", "laser_image": "a.png", "led_image": "b.png"}]});
    let seeds = dataset_seeds(
        &["datasets/sample-mitsuba/sensor/dataset.json", "datasets/sample-mitsuba/robot/dataset.json"],
        fallback,
    );
    fuzz("gauge_dataset", 256, text_case(seeds.len()), |(i, ops)| {
        let text = mutate::apply(&seeds[i], &ops, &mutate::JSON);
        std::fs::write(dir.join("dataset.json"), &text).unwrap();
        let check = || {
            match DatasetDir::open(&dir) {
                Ok(ds) => {
                    prop_assert!(ds.dataset.format == "gauge-dataset/1", "format {:?} accepted", ds.dataset.format);
                    let ids: BTreeSet<&str> = ds.dataset.captures.iter().map(|c| c.id.as_str()).collect();
                    prop_assert!(ids.len() == ds.dataset.captures.len(), "capture ids repeat");
                }
                Err(e) => {
                    prop_assert!(!ops.is_empty(), "the seed is refused: {e}");
                    check_dataset_error(&dir, &e)?;
                }
            }
            Ok(())
        };
        with_input(check(), &seeds[i], &String::from_utf8_lossy(&text))
    });
}

#[test]
fn the_calibration_dataset_reader_refuses_naming_the_file_and_field() {
    let dir = dataset_dir(
        "fuzz-calib-dataset",
        &[("sensor-nominal.toml", "datasets/sample-mitsuba/calib/sensor-nominal.toml")],
    );
    let fallback = json!({"format": "calib-dataset/1", "name": "n", "nominal": "sensor-nominal.toml",
        "target": {"kind": "checkerboard", "inner_corners": [9, 7], "square_mm": 2.0},
        "views": [{"id": "a", "led_image": "a.png", "laser_image": "b.png", "laser_surface_offset_mm": 0.5}]});
    let seeds = dataset_seeds(&["datasets/sample-mitsuba/calib/dataset.json"], fallback);
    fuzz("calib_dataset", 256, text_case(seeds.len()), |(i, ops)| {
        let text = mutate::apply(&seeds[i], &ops, &mutate::JSON);
        std::fs::write(dir.join("dataset.json"), &text).unwrap();
        let check = || {
            match CalibDatasetDir::open(&dir) {
                Ok(ds) => {
                    let t = &ds.dataset.target;
                    prop_assert!(t.kind == "checkerboard" && t.inner_corners.iter().all(|&n| n >= 3), "{t:?} accepted");
                    prop_assert!(t.square_mm.is_finite() && t.square_mm > 0.0, "{t:?} accepted");
                    let offsets: Vec<f64> = ds.dataset.views.iter().filter_map(|v| v.laser_surface_offset_mm).collect();
                    prop_assert!(all_finite(&offsets), "a non-finite offset accepted");
                }
                Err(e) => {
                    prop_assert!(!ops.is_empty(), "the seed is refused: {e}");
                    check_dataset_error(&dir, &e)?;
                }
            }
            Ok(())
        };
        with_input(check(), &seeds[i], &String::from_utf8_lossy(&text))
    });
}

/// The settings example of the README (the block after "Settings (`holesight.toml`").
fn readme_settings() -> String {
    let readme = std::fs::read_to_string(common::root().join("README.md")).unwrap();
    let start = readme.find("```toml\nbind =").expect("the settings example in the README") + "```toml\n".len();
    let end = start + readme[start..].find("```").unwrap();
    readme[start..end].to_string()
}

/// The environment and flags of a settings case, each set or not.
#[derive(Debug, Clone)]
struct SettingsCase {
    seed: usize,
    ops: Vec<TextOp>,
    env: [Option<mutate::Weird>; 4],
    flags: [Option<mutate::Weird>; 2],
}

const ENV: [&str; 4] = ["HOLESIGHT_BIND", "HOLESIGHT_DATABASE", "HOLESIGHT_IMAGES", "HOLESIGHT_WORKERS"];

fn settings_case(n_seeds: usize) -> impl Strategy<Value = SettingsCase> {
    let var = || prop::option::weighted(0.1, mutate::weird());
    (text_case(n_seeds), [var(), var(), var(), var()], [var(), var()])
        .prop_map(|((seed, ops), env, flags)| SettingsCase { seed, ops, env, flags })
}

/// A settings error must name its setting and where its value came from.
fn check_settings_error(e: &SettingsError) -> TestCaseResult {
    let text = e.to_string();
    let origin_named = |origin: &Origin| match origin {
        Origin::File(name) => name == ORIGIN && text.contains(&format!("in {ORIGIN}")),
        Origin::Env(var) => ENV.contains(var) && text.contains(&format!("from {var}")),
        Origin::Flag(flag) => text.contains(&format!("from {flag}")),
        Origin::Default => text.contains("(the default)"),
    };
    match e {
        SettingsError::Parse { origin, .. } => {
            prop_assert!(origin == ORIGIN && text.starts_with(&format!("settings file {ORIGIN}: ")), "{text}")
        }
        SettingsError::Invalid { setting, origin, .. } => {
            prop_assert!(text.starts_with(&format!("{setting} = ")) && origin_named(origin), "{text}")
        }
        SettingsError::DuplicateToken { origin, .. } => {
            prop_assert!(text.starts_with("tokens[") && origin_named(origin), "{text}")
        }
        SettingsError::OpenOnNonLoopback { origin, .. } => {
            prop_assert!(text.starts_with("bind = ") && origin_named(origin), "{text}")
        }
        other => return Err(TestCaseError::fail(format!("from_sources gave {other:?}"))),
    }
    Ok(())
}

fn check_settings(s: &Settings) -> TestCaseResult {
    let secs = |d: Duration| d.as_secs_f64();
    prop_assert!(secs(s.request_timeout) > 0.0 && secs(s.request_timeout) <= 86_400.0, "{:?}", s.request_timeout);
    prop_assert!(secs(s.prune_interval) > 0.0 && secs(s.image_retention) > 0.0, "{s:?}");
    prop_assert!(s.workers.get() <= 1024 && (1 << 20..=1 << 30).contains(&s.max_body_bytes), "{s:?}");
    prop_assert!(s.max_image_pixels >= 1, "{s:?}");
    prop_assert!(!s.tokens.is_empty() || s.bind.ip().is_loopback(), "open on {}", s.bind);
    let g = &s.gates;
    let fractions = [g.min_rim_coverage, g.max_rim_clipped_fraction, g.min_rim_contrast_fraction];
    prop_assert!(fractions.iter().all(|f| (0.0..=1.0).contains(f)) && g.max_plane_rms_um.is_finite(), "{g:?}");
    // The later checks take any settings.
    let _ = s.check_against(1300, 1030);
    let _ = s.check_links(&|l| l == "base_link");
    Ok(())
}

#[test]
fn the_settings_reader_refuses_naming_the_setting_and_its_origin() {
    let seeds = [readme_settings(), "[gates]\nmin_points_per_line = 30\n".to_string(), String::new()];
    fuzz("settings", 256, settings_case(seeds.len()), |case| {
        let text = mutate::apply_text(&seeds[case.seed], &case.ops, &mutate::TOML);
        let env: BTreeMap<&str, String> =
            ENV.iter().zip(&case.env).filter_map(|(k, v)| v.as_ref().map(|w| (*k, w.text()))).collect();
        let [bind, database] = case.flags.clone().map(|f| f.map(|w| w.text()));
        let overrides = Overrides { bind, database };
        let lookup = |var: &str| env.get(var).cloned();
        let untouched = case.ops.is_empty() && env.is_empty() && overrides == Overrides::default();
        let checked = match Settings::from_sources(Some((ORIGIN, &text)), &lookup, &overrides) {
            Ok(s) => check_settings(&s),
            Err(e) if untouched => Err(TestCaseError::fail(format!("the seed is refused: {e}"))),
            Err(e) => check_settings_error(&e),
        };
        let flags = || format!("\n  env {env:?}, flags {overrides:?}");
        with_input(checked, &seeds[case.seed], &text).map_err(|e| TestCaseError::fail(format!("{e}{}", flags())))
    });
}

// ---------------------------------------------------------------------------------------------
// Plain tests: the forged header, as wired, and the regressions the properties found.
// ---------------------------------------------------------------------------------------------

#[test]
fn a_forged_100000_by_100000_header_is_refused_before_anything_is_allocated() {
    let png = images::forge_png(&images::seed(images::Kind::Png8), 100_000, 100_000);
    let max = holesight::settings::DEFAULT_MAX_IMAGE_PIXELS as u64;
    let (result, peak) = heap::peak_during(|| Gray::decode(&png, ImageRole::Led, max));
    assert!(matches!(result, Err(ImageError::TooLarge { width: 100_000, height: 100_000, .. })), "{result:?}");
    assert!(peak < 1 << 20, "{peak} bytes held to refuse it");
    let mut tiff = images::seed(images::Kind::Tiff16);
    // Width, length, and one strip of all rows (so that the strip table stays consistent).
    for (tag, value) in [(256, 100_000), (257, 100_000), (278, 100_000)] {
        images::set_tiff_tag(&mut tiff, tag, value);
    }
    let (result, peak) = heap::peak_during(|| Gray::decode(&tiff, ImageRole::Laser, max));
    assert!(matches!(result, Err(ImageError::TooLarge { width: 100_000, height: 100_000, .. })), "{result:?}");
    assert!(peak < 1 << 20, "{peak} bytes held to refuse it");
    // As the measurement calls it, and as the service answers it.
    let calib = common::calib("sensor.toml");
    let options = holesight::measure::MeasureOptions::default();
    let err = holesight::measure::record::measure_capture(&calib, None, &png, &png, &options, max).unwrap_err();
    assert_eq!(
        (err.stage, err.kind),
        (holesight::measure::Stage::Decode, holesight::measure::ErrorKind::ImageTooLarge)
    );
    assert!(err.message.starts_with("laser image: declared size 100000 x 100000 px"), "{}", err.message);
}

/// A project file with its first `from` replaced by `to` (the minimal input of a finding).
fn edited(path: &str, from: &str, to: &str) -> String {
    let text = std::fs::read_to_string(common::root().join(path)).unwrap();
    assert!(text.contains(from), "{path} has no {from:?}");
    text.replacen(from, to, 1)
}

#[test]
fn regression_a_urdf_number_that_is_not_finite_is_refused_naming_the_file_and_joint() {
    // Found: `rpy="nan …"` gave a robot whose every pose was NaN (refused as "beyond reach"),
    // a `nan` limit let every position through, and 1e308 m is no finite length in mm.
    let cases = [
        (
            "<origin rpy=\"0 0 3.141592653589793\" xyz=\"0 0 0\" />",
            "<origin rpy=\"nan 0 3.141592653589793\" xyz=\"0 0 0\" />",
            "joint \"base_link-base_link_inertia\": origin rpy [NaN, 0.0, 3.141592653589793] must be finite numbers",
        ),
        (
            "lower=\"-3.141592653589793\"",
            "lower=\"nan\"",
            "joint \"elbow_joint\": limit lower, upper [NaN, 3.141592653589793]",
        ),
        (
            "xyz=\"-0.6127 0 0\"",
            "xyz=\"1e308 0 0\"",
            "joint \"elbow_joint\": origin xyz [1e308, 0.0, 0.0] must be finite",
        ),
        ("upper=\"3.141592653589793\"", "upper=\"inf\"", "joint \"elbow_joint\": limit lower, upper"),
    ];
    for (from, to, expected) in cases {
        let text = edited("calib/robot.urdf", from, to);
        let err = UrdfModel::from_str(&text, "r.urdf").unwrap_err();
        assert!(matches!(err, RobotError::Parse { .. }), "{err:?}");
        assert!(err.to_string().starts_with(&format!("URDF r.urdf: {expected}")), "{to}: {err}");
    }
}

#[test]
fn regression_an_axis_of_huge_components_is_still_a_unit_axis() {
    // Found: `<axis xyz="1e308 0 1"/>` has an infinite norm, and was normalised to a zero axis.
    let text = edited("calib/robot.urdf", "<axis xyz=\"0 0 1\" />", "<axis xyz=\"1e308 0 1\" />");
    let robot =
        Robot::from_model(UrdfModel::from_str(&text, "r.urdf").unwrap(), "base_link", "sensor_optical_frame", "tool0")
            .unwrap();
    let pan = robot.base_from_sensor_chain.joints.iter().find(|j| j.name == "shoulder_pan_joint").unwrap();
    let axis = pan.axis.into_inner();
    assert!((axis - nalgebra::Vector3::x()).norm() < 1e-12, "{axis:?}");
}

#[test]
fn regression_a_feature_plan_number_that_is_not_finite_or_absurd_is_refused() {
    // Found: `x_axis = [nan, 0.0, 0.0]` was accepted (every deviation NaN); the same check
    // missed infinite and 1e308 mm lengths and a negative surface offset.
    let cases = [
        ("x_axis = [1.0, 0.0, 0.0]", "x_axis = [nan, 0.0, 0.0]", "x_axis [NaN, 0.0, 0.0] must be a finite vector"),
        (
            "center_mm = [680.000",
            "center_mm = [1e308",
            "center_mm [1e308, -120.0, 180.0] must be finite and within 50000 mm of the base",
        ),
        ("diameter_mm = 5.0", "diameter_mm = inf", "diameter_mm and thickness_mm must be at most 50000 mm"),
        ("position_mm = 0.2", "position_mm = inf", "tolerances must be finite"),
        ("surface_offset_mm = 0.3", "surface_offset_mm = -0.3", "tolerances must be positive"),
    ];
    for (from, to, expected) in cases {
        let text = edited("calib/features.toml", from, to);
        let err = FeaturePlan::from_toml(&text, "f.toml").unwrap_err().to_string();
        assert_eq!(err, format!("feature plan f.toml: feature \"PH001\": {expected}"), "{to}");
    }
}

#[test]
fn regression_a_time_below_a_nanosecond_is_refused_not_made_zero() {
    // Found: `request_timeout_s = 1e-300` became a zero timeout (every request 503); a zero
    // `prune_interval_s` makes tokio's interval panic in the service.
    for key in ["request_timeout_s", "prune_interval_s", "image_retention_days"] {
        let text = format!("{key} = 1e-300\n");
        let err = Settings::from_sources(Some(("h.toml", &text)), &|_| None, &Overrides::default()).unwrap_err();
        assert!(matches!(&err, SettingsError::Invalid { setting, .. } if setting == key), "{err:?}");
        assert!(err.to_string().starts_with(&format!("{key} = 0.")), "{err}");
        assert!(err.to_string().contains("in h.toml: must be at least a nanosecond"), "{err}");
    }
}

#[test]
fn regression_a_laser_offset_that_overflows_when_normalised_is_refused() {
    // Found: the largest finite offset, divided by a normal's norm just below 1, was an
    // infinite laser sheet offset.
    let text = edited("calib/sensor.toml", "offset_mm = 44.721359549995796", "offset_mm = 1.7976931348623157e308");
    let err = SensorCalibration::from_toml(&text, "s.toml").unwrap_err().to_string();
    assert_eq!(err, "sensor calibration s.toml: laser \"x\": offset_mm = 1.7976931348623157e308 is too large");
}

#[test]
fn regression_a_compressed_png_header_chunk_cannot_inflate_past_the_budget() {
    // Found: an `iCCP`/`zTXt`/`iTXt` chunk inflating to 16 MiB held 17 MB while reading the
    // header of a 16 x 12 image allowed 100 pixels (the header was read without limits).
    for kind in 0..3 {
        let case = ImageCase { kind: images::Kind::Png8, ops: Vec::new(), max_pixels: 100, role: ImageRole::Led };
        let mut png = case.bytes();
        apply_png_op(&mut png, &ImageOp::Bomb(kind));
        let (result, peak) = heap::peak_during(|| Gray::decode(&png, ImageRole::Led, 100));
        assert!(peak <= decode_heap_bound(100, png.len()), "kind {kind}: {peak} bytes: {result:?}");
    }
}

#[test]
fn regression_a_tiff_tag_declaring_millions_of_values_is_refused_before_the_decoder_reserves_them() {
    // Found: a 16 x 12 TIFF whose width tag declares 100000 values held 3.2 MB to read the
    // header; 8 million values made the decoder reserve 256 MiB, whatever the pixel limit.
    for count in [100_000u32, 8_000_000] {
        let mut tiff = images::seed(images::Kind::Tiff8);
        let first = images::tiff_entries(&tiff)[0];
        tiff[first + 4..first + 8].copy_from_slice(&count.to_le_bytes());
        let (result, peak) = heap::peak_during(|| Gray::decode(&tiff, ImageRole::Laser, 100));
        let message = result.unwrap_err().to_string();
        assert!(
            message.starts_with(&format!("laser image: cannot decode: TIFF tag 256 declares {count} values")),
            "{message}"
        );
        assert!(peak < 64 << 10, "{peak} bytes held to refuse it");
    }
}
