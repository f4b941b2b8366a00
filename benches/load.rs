//! Overload test of the real release server on 127.0.0.1 (issue 14, "Overload"): N cells post
//! rendered gauge-block captures (1300 x 1030 PNG pairs of three holes) as fast as they get
//! answers to a service with W measurement workers, for S seconds. A 503 is retried with the
//! same request id after a short pause (50 ms, not the 1 s its `Retry-After` asks for, to keep
//! the pressure on). Meanwhile one thread reads `GET /healthz` and `GET /v1/inspections?limit=10`
//! every 100 ms and another samples the server's VmRSS from `/proc/<pid>/status` every 250 ms.
//!
//! It prints the throughput (stored inspections/s), p50/p99 latency of the 201 and of the 503
//! answers, the share of 503s, p50/p99 of the two reads while the pool is full, peak and final
//! RSS, every other status and connection error (each must be 0), and the machine. At the end it
//! pages through each cell's history and checks that exactly the acknowledged requests are
//! stored, none twice. It exits 1 on a 5xx other than 503, a connection error or a failed check.
//!
//! Not a test, not in CI: `cargo bench --bench load -- [--cells 8] [--seconds 20] [--workers 2]
//! [--retry-ms 50]`. Figures on a shared machine are noisy: run it more than once.

#[path = "../tests/common/http.rs"]
mod http;

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The holes rendered (5, 8 and 12 mm: three different images and measurements).
const FEATURES: [&str; 3] = ["PH001", "PH003", "PH005"];
const POLL_INTERVAL: Duration = Duration::from_millis(100);
const MEMORY_INTERVAL: Duration = Duration::from_millis(250);
const HISTORY_PAGE: usize = 1000;

/// The command line after `--`; unknown flags (cargo's `--bench`) are ignored.
struct Args {
    cells: usize,
    seconds: f64,
    workers: usize,
    retry_ms: u64,
}

impl Args {
    fn parse(args: impl Iterator<Item = String>) -> Args {
        let args: Vec<String> = args.collect();
        let value = |flag: &str| {
            let at = args.iter().position(|a| a == flag)?;
            Some(args.get(at + 1).unwrap_or_else(|| panic!("{flag} needs a value")).as_str())
        };
        Args {
            cells: positive("--cells", value("--cells"), 8),
            seconds: positive("--seconds", value("--seconds"), 20.0),
            workers: positive("--workers", value("--workers"), 2),
            retry_ms: value("--retry-ms").map_or(50, |v| v.parse().unwrap_or_else(|_| panic!("--retry-ms {v}"))),
        }
    }
}

/// A flag's positive number, or its default when the flag is absent.
fn positive<T: std::str::FromStr + PartialOrd + Default>(flag: &str, value: Option<&str>, default: T) -> T {
    let Some(value) = value else { return default };
    value.parse().ok().filter(|n| *n > T::default()).unwrap_or_else(|| panic!("{flag} {value}: not a positive number"))
}

/// One rendered capture: the images as files hold them and the joints they were taken at.
struct Capture {
    feature: String,
    joints: serde_json::Value,
    laser: Vec<u8>,
    led: Vec<u8>,
}

fn render_captures(dir: &Path) -> Vec<Capture> {
    let urdf = std::fs::read_to_string(root().join("calib/robot.urdf")).unwrap();
    let robot =
        holesight::robot::Robot::load(&root().join("calib/robot.urdf"), "base_link", "sensor_optical_frame", "tool0")
            .unwrap();
    let mut plan = holesight::plan::FeaturePlan::load(&root().join("calib/features.toml")).unwrap();
    plan.features.retain(|f| FEATURES.contains(&f.id.as_str()));
    let calib = holesight::calib::SensorCalibration::load(&root().join("calib/sensor.toml")).unwrap();
    let options = holesight::synth::gauge::GaugeOptions { poses_per_hole: 1, ..Default::default() };
    let ds = holesight::synth::gauge::write_gauge_dataset(dir, &calib, &robot, &urdf, &plan, &options).unwrap();
    ds.captures
        .iter()
        .map(|c| Capture {
            feature: c.feature.clone(),
            joints: serde_json::to_value(&c.joints).unwrap(),
            laser: std::fs::read(dir.join(&c.laser_image)).unwrap(),
            led: std::fs::read(dir.join(&c.led_image)).unwrap(),
        })
        .collect()
}

/// The multipart body of one inspection request (content type, body); resent unchanged on a 503.
fn inspection_body(capture: &Capture, cell: &str, request_id: &str) -> (String, Vec<u8>) {
    let meta = serde_json::json!({
        "request_id": request_id, "cell": cell, "part_serial": format!("{request_id}-part"),
        "feature": capture.feature, "joints": capture.joints,
    })
    .to_string();
    http::multipart(&[("laser", &capture.laser), ("led", &capture.led), ("meta", meta.as_bytes())])
}

/// A request; `Err` when no HTTP answer came (`Server::request` panics then: caught here).
fn send(
    server: &http::Server,
    method: &str,
    path: &str,
    headers: &[(&str, &str)],
    body: &[u8],
) -> Result<http::Response, String> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| server.request(method, path, headers, body)))
        .map_err(|e| e.downcast_ref::<String>().cloned().unwrap_or_else(|| "connection error".into()))
}

/// The panics of `http.rs` (a request without an answer) become one line; others stay as they are.
fn quiet_connection_panics() {
    let default_hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| match info.location() {
        Some(at) if at.file().ends_with("http.rs") => {
            let payload = info.payload();
            let message =
                payload.downcast_ref::<String>().map(String::as_str).or(payload.downcast_ref::<&str>().copied());
            eprintln!("connection error: {}", message.unwrap_or("?"));
        }
        _ => default_hook(info),
    }));
}

fn elapsed_ms(since: Instant) -> f64 {
    since.elapsed().as_secs_f64() * 1000.0
}

/// What one cell saw.
#[derive(Default)]
struct CellReport {
    created_latency_ms: Vec<f64>,
    unavailable_latency_ms: Vec<f64>,
    /// The `kind` of each 503 (`busy`, `timeout`) and its `Retry-After` (`-` when missing).
    unavailable_kinds: BTreeMap<String, usize>,
    retry_after: BTreeMap<String, usize>,
    other_statuses: BTreeMap<u16, usize>,
    connection_errors: usize,
    /// Requests still refused with 503 when the time was up (never acknowledged).
    given_up: usize,
    /// (request id, inspection id) of every answer that names a stored inspection (201, 422).
    acknowledged: Vec<(String, i64)>,
}

/// When the cells stop and how long they pause after a 503 or a connection error.
struct Run {
    deadline: Instant,
    retry_pause: Duration,
}

fn run_cell(server: &http::Server, captures: &[Capture], cell: &str, run: &Run) -> CellReport {
    let mut report = CellReport::default();
    let mut k = 0;
    while Instant::now() < run.deadline {
        let request_id = format!("{cell}-r{k}");
        let (content_type, body) = inspection_body(&captures[k % captures.len()], cell, &request_id);
        post_until_answered(server, (&content_type, &body), &request_id, run, &mut report);
        k += 1;
    }
    report
}

/// Posts one request until it gets an answer other than 503 (or the time is up).
fn post_until_answered(
    server: &http::Server,
    (content_type, body): (&str, &[u8]),
    request_id: &str,
    run: &Run,
    report: &mut CellReport,
) {
    loop {
        let started = Instant::now();
        let answer = send(server, "POST", "/v1/inspections", &[("Content-Type", content_type)], body);
        let latency_ms = elapsed_ms(started);
        match answer {
            Ok(r) if r.status == 201 => {
                report.created_latency_ms.push(latency_ms);
                report.acknowledged.push((request_id.to_string(), r.json()["id"].as_i64().unwrap_or(-1)));
                return;
            }
            Ok(r) if r.status == 503 => {
                report.unavailable_latency_ms.push(latency_ms);
                let kind = r.json()["kind"].as_str().unwrap_or("?").to_string();
                *report.unavailable_kinds.entry(kind).or_default() += 1;
                *report.retry_after.entry(r.header("retry-after").unwrap_or("-").to_string()).or_default() += 1;
            }
            Ok(r) => {
                *report.other_statuses.entry(r.status).or_default() += 1;
                if let Some(id) = r.json()["inspection_id"].as_i64().filter(|_| r.status == 422) {
                    report.acknowledged.push((request_id.to_string(), id));
                }
                eprintln!("{request_id}: {} {}", r.status, r.text());
                return;
            }
            Err(_) => report.connection_errors += 1,
        }
        if Instant::now() >= run.deadline {
            report.given_up += 1;
            return;
        }
        std::thread::sleep(run.retry_pause);
    }
}

/// The reads that must keep answering while the measurement pool is full.
#[derive(Default)]
struct ReadReport {
    healthz_latency_ms: Vec<f64>,
    history_latency_ms: Vec<f64>,
    /// Answers other than 200, by path and status; connection errors as status 0.
    failures: BTreeMap<(String, u16), usize>,
}

fn poll_reads(server: &http::Server, stop: &AtomicBool) -> ReadReport {
    let mut report = ReadReport::default();
    let started = Instant::now();
    let mut tick = 0;
    while !stop.load(Ordering::Relaxed) {
        for path in ["/healthz", "/v1/inspections?limit=10"] {
            let t = Instant::now();
            let status = send(server, "GET", path, &[], &[]).map_or(0, |r| r.status);
            let latency_ms = elapsed_ms(t);
            match (status, path) {
                (200, "/healthz") => report.healthz_latency_ms.push(latency_ms),
                (200, _) => report.history_latency_ms.push(latency_ms),
                _ => *report.failures.entry((path.to_string(), status)).or_default() += 1,
            }
        }
        tick += 1;
        sleep_until(started + POLL_INTERVAL * tick);
    }
    report
}

fn sleep_until(at: Instant) {
    std::thread::sleep(at.saturating_duration_since(Instant::now()));
}

/// A field of `/proc/<pid>/status` given in kB (`VmRSS`, `VmHWM`), in MiB.
fn proc_status_mib(pid: u32, field: &str) -> Option<f64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = status.lines().find(|l| l.starts_with(field) && l[field.len()..].starts_with(':'))?;
    let kib: f64 = line[field.len() + 1..].trim().trim_end_matches("kB").trim().parse().ok()?;
    Some(kib / 1024.0)
}

/// (seconds since start, VmRSS in MiB) every 250 ms until `stop`.
fn sample_rss(pid: u32, stop: &AtomicBool) -> Vec<(f64, f64)> {
    let started = Instant::now();
    let mut samples = Vec::new();
    let mut tick = 0;
    while !stop.load(Ordering::Relaxed) {
        if let Some(rss_mib) = proc_status_mib(pid, "VmRSS") {
            samples.push((started.elapsed().as_secs_f64(), rss_mib));
        }
        tick += 1;
        sleep_until(started + MEMORY_INTERVAL * tick);
    }
    samples
}

/// Everything the load phase measured.
struct LoadReport {
    cells: Vec<(String, CellReport)>,
    reads: ReadReport,
    rss_samples: Vec<(f64, f64)>,
    load_s: f64,
}

fn run_load(server: &http::Server, captures: &[Capture], args: &Args) -> LoadReport {
    let started = Instant::now();
    let run = Run {
        deadline: started + Duration::from_secs_f64(args.seconds),
        retry_pause: Duration::from_millis(args.retry_ms),
    };
    let stop = AtomicBool::new(false);
    let pid = server.pid();
    std::thread::scope(|s| {
        let reads = s.spawn(|| poll_reads(server, &stop));
        let memory = s.spawn(|| sample_rss(pid, &stop));
        let cells: Vec<_> = (0..args.cells)
            .map(|i| {
                let (run, name) = (&run, format!("load-cell-{i}"));
                s.spawn(move || {
                    let report = run_cell(server, captures, &name, run);
                    (name, report)
                })
            })
            .collect();
        let cells: Vec<_> = cells.into_iter().map(|h| h.join().unwrap()).collect();
        let load_s = started.elapsed().as_secs_f64();
        stop.store(true, Ordering::Relaxed);
        LoadReport { cells, reads: reads.join().unwrap(), rss_samples: memory.join().unwrap(), load_s }
    })
}

/// Every stored inspection of a cell, newest first: (inspection id, request id), by keyset pages.
fn stored_of_cell(server: &http::Server, cell: &str) -> Vec<(i64, String)> {
    let mut stored = Vec::new();
    let mut cursor = String::new();
    loop {
        let page =
            server.request("GET", &format!("/v1/inspections?cell={cell}&limit={HISTORY_PAGE}{cursor}"), &[], &[]);
        assert_eq!(page.status, 200, "{}", page.text());
        let page = page.json();
        for item in page["items"].as_array().unwrap() {
            stored.push((item["id"].as_i64().unwrap(), item["request_id"].as_str().unwrap().to_string()));
        }
        match page["next_cursor"].as_i64() {
            Some(next) => cursor = format!("&cursor={next}"),
            None => return stored,
        }
    }
}

/// What is wrong with the stored history of the cells: empty when each acknowledged request is
/// stored exactly once under the id it was acknowledged with, and nothing else is.
fn check_stored(server: &http::Server, cells: &[(String, CellReport)]) -> (usize, Vec<String>) {
    let mut problems = Vec::new();
    let mut total = 0;
    for (cell, report) in cells {
        let stored = stored_of_cell(server, cell);
        total += stored.len();
        let mut seen = BTreeSet::new();
        for (_, request_id) in &stored {
            if !seen.insert(request_id) {
                problems.push(format!("{cell}: request id {request_id} stored twice"));
            }
        }
        let acknowledged: BTreeSet<_> = report.acknowledged.iter().map(|(r, id)| (*id, r.clone())).collect();
        let stored: BTreeSet<_> = stored.into_iter().collect();
        for (id, request_id) in acknowledged.difference(&stored) {
            problems.push(format!("{cell}: {request_id} acknowledged as inspection {id} but not stored so"));
        }
        for (id, request_id) in stored.difference(&acknowledged) {
            problems.push(format!("{cell}: inspection {id} ({request_id}) stored but never acknowledged"));
        }
    }
    (total, problems)
}

/// Nearest-rank percentile (p in 0..=1) of unsorted values; NaN for none.
fn percentile(values: &[f64], p: f64) -> f64 {
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    if sorted.is_empty() { f64::NAN } else { sorted[((sorted.len() as f64 - 1.0) * p).round() as usize] }
}

fn p50_p99(latency_ms: &[f64]) -> String {
    format!(
        "p50 {:.1} ms, p99 {:.1} ms, max {:.1} ms (n = {})",
        percentile(latency_ms, 0.5),
        percentile(latency_ms, 0.99),
        percentile(latency_ms, 1.0),
        latency_ms.len()
    )
}

/// The values of all cells' reports, one field of each.
fn gather<T: Clone>(cells: &[(String, CellReport)], field: impl Fn(&CellReport) -> &[T]) -> Vec<T> {
    cells.iter().flat_map(|(_, r)| field(r).to_vec()).collect()
}

fn merge_counts<K: Ord + Clone>(maps: impl Iterator<Item = BTreeMap<K, usize>>) -> BTreeMap<K, usize> {
    let mut all = BTreeMap::new();
    for map in maps {
        for (k, n) in map {
            *all.entry(k).or_default() += n;
        }
    }
    all
}

fn machine() -> String {
    let cores = std::thread::available_parallelism().map_or(0, |n| n.get());
    let uname = std::process::Command::new("uname")
        .arg("-r")
        .output()
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string());
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    format!(
        "{cores} cores, Linux {}, load average {}",
        uname.unwrap_or_default(),
        load.split_whitespace().take(3).collect::<Vec<_>>().join(" ")
    )
}

fn print_posts(load: &LoadReport, args: &Args) {
    let created = gather(&load.cells, |r| &r.created_latency_ms);
    let unavailable = gather(&load.cells, |r| &r.unavailable_latency_ms);
    let answers = created.len() + unavailable.len();
    println!(
        "throughput: {:.2} stored inspections/s ({} in {:.1} s)",
        created.len() as f64 / load.load_s,
        created.len(),
        load.load_s
    );
    println!("201 latency: {}", p50_p99(&created));
    println!(
        "503 share: {:.1} % of {answers} POST answers; 503s retried after {} ms instead of the Retry-After they carry",
        100.0 * unavailable.len() as f64 / answers.max(1) as f64,
        args.retry_ms
    );
    println!("503 latency: {}", p50_p99(&unavailable));
    println!(
        "503 kinds: {:?}, Retry-After values: {:?}",
        merge_counts(load.cells.iter().map(|(_, r)| r.unavailable_kinds.clone())),
        merge_counts(load.cells.iter().map(|(_, r)| r.retry_after.clone()))
    );
    let given_up: usize = load.cells.iter().map(|(_, r)| r.given_up).sum();
    println!("requests still refused with 503 when the time was up (not stored): {given_up}");
}

fn print_reads_and_memory(load: &LoadReport, pid: u32, rss_idle_mib: f64) {
    println!("GET /healthz while loaded: {}", p50_p99(&load.reads.healthz_latency_ms));
    println!("GET /v1/inspections?limit=10 while loaded: {}", p50_p99(&load.reads.history_latency_ms));
    let rss_mib: Vec<f64> = load.rss_samples.iter().map(|(_, m)| *m).collect();
    let peak_mib = rss_mib.iter().copied().fold(f64::NAN, f64::max);
    let final_mib = proc_status_mib(pid, "VmRSS").unwrap_or(f64::NAN);
    let hwm_mib = proc_status_mib(pid, "VmHWM").unwrap_or(f64::NAN);
    println!(
        "server RSS: idle before the load {rss_idle_mib:.1} MiB, peak sampled {peak_mib:.1} MiB, final {final_mib:.1} MiB, VmHWM {hwm_mib:.1} MiB ({} samples)",
        rss_mib.len()
    );
    let every_5_s: Vec<String> = load.rss_samples.iter().step_by(20).map(|(t, m)| format!("{t:.0} s {m:.0}")).collect();
    println!("RSS over time (MiB): {}", every_5_s.join(", "));
}

/// Prints every status that must not happen; true when one is a failure of the service (a 5xx
/// other than 503, a connection error).
fn print_failures(load: &LoadReport) -> bool {
    let other = merge_counts(load.cells.iter().map(|(_, r)| r.other_statuses.clone()));
    let connection_errors: usize = load.cells.iter().map(|(_, r)| r.connection_errors).sum();
    println!("POST answers other than 201/503: {other:?} (must be none); connection errors: {connection_errors}");
    println!("read answers other than 200 (status 0: no answer): {:?} (must be none)", load.reads.failures);
    let read_failed = load.reads.failures.keys().any(|(_, status)| *status == 0 || *status >= 500);
    connection_errors > 0 || read_failed || other.keys().any(|s| *s >= 500)
}

fn warm_up(server: &http::Server, captures: &[Capture]) {
    for (k, capture) in captures.iter().enumerate() {
        let (content_type, body) = inspection_body(capture, "warm-up", &format!("warm-up-{k}"));
        let r = server.request("POST", "/v1/inspections", &[("Content-Type", &content_type)], &body);
        assert_eq!(r.status, 201, "warm-up {}: {}", capture.feature, r.text());
    }
}

fn main() {
    let args = Args::parse(std::env::args().skip(1));
    quiet_connection_panics();
    let dir = root().join("target/bench-load");
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let captures = render_captures(&dir.join("ds"));
    let body_mib = inspection_body(&captures[0], "c", "r").1.len() as f64 / (1024.0 * 1024.0);
    let config = http::config_file(&dir, &format!("workers = {}\nmax_body_mib = 64\n", args.workers));
    let server = http::Server::start(&config, dir.join("load.db"));
    warm_up(&server, &captures);
    let rss_idle_mib = proc_status_mib(server.pid(), "VmRSS").unwrap_or(f64::NAN);
    println!("machine: {}", machine());
    println!(
        "{} cells, {} workers, {} s; captures {:?}, bodies about {body_mib:.1} MiB",
        args.cells, args.workers, args.seconds, FEATURES
    );
    let load = run_load(&server, &captures, &args);
    print_posts(&load, &args);
    print_reads_and_memory(&load, server.pid(), rss_idle_mib);
    let service_failed = print_failures(&load);
    let (stored, problems) = check_stored(&server, &load.cells);
    let acknowledged: usize = load.cells.iter().map(|(_, r)| r.acknowledged.len()).sum();
    println!("stored inspections of the cells: {stored}, acknowledged: {acknowledged}, problems: {}", problems.len());
    problems.iter().take(20).for_each(|p| println!("  {p}"));
    println!("machine at the end: {}", machine());
    server.stop();
    if service_failed || !problems.is_empty() {
        std::process::exit(1);
    }
}
