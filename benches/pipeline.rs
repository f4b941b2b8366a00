//! Benchmarks (not tests, not in CI): the measurement on 1300 x 1030 captures, decode
//! reported apart, on one core: the independent Mitsuba renders of `../shared/datasets/`
//! (what users feed it: noisy, physically based) stage by stage, then this crate's own
//! seeded renders; and forward kinematics. Medians over repeated runs.
//!
//! `cargo bench --bench pipeline` (release profile).

use holesight::calib::SensorCalibration;
use holesight::measure::{MeasureOptions, measure};
use holesight::numeric::median_of;
use holesight::robot::{Robot, RobotPose};
use holesight::synth::seeded_plate_set;
use holesight::vision::{Gray, ImageRole};
use std::path::Path;
use std::time::Instant;

/// Both images of a capture, one after the other on this core.
fn decode_pair(laser_png: &[u8], led_png: &[u8]) -> (Gray, Gray) {
    (
        Gray::decode(laser_png, ImageRole::Laser, 1 << 26).unwrap(),
        Gray::decode(led_png, ImageRole::Led, 1 << 26).unwrap(),
    )
}

/// `f` on one core: in a pool of one thread, where the measurement's halves (rays, rim
/// points, laser lines) run one after the other.
fn on_one_core<T: Send>(f: impl FnOnce() -> T + Send) -> T {
    static POOL: std::sync::OnceLock<rayon::ThreadPool> = std::sync::OnceLock::new();
    POOL.get_or_init(|| rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap()).install(f)
}

fn time<T>(runs: usize, mut f: impl FnMut() -> T) -> (f64, f64) {
    let mut samples = Vec::with_capacity(runs);
    for _ in 0..runs {
        let t = Instant::now();
        std::hint::black_box(f());
        samples.push(t.elapsed().as_secs_f64());
    }
    let p90 = {
        let mut s = samples.clone();
        s.sort_by(f64::total_cmp);
        s[(s.len() * 9 / 10).min(s.len() - 1)]
    };
    (median_of(samples), p90)
}

/// Per capture of a dataset: decode of both PNGs and the measurement with its stages, medians
/// of `RUNS`; then the medians over the captures.
fn mitsuba(dir: &Path) {
    use holesight::dataset::DatasetDir;
    const RUNS: usize = 15;
    let Ok(set) = DatasetDir::open(dir) else {
        println!("(no dataset at {}: skipped)", dir.display());
        return;
    };
    let calib = SensorCalibration::load(&set.path(&set.dataset.sensor)).unwrap();
    println!("{} ({} captures, {RUNS} runs each), ms:", set.dataset.name, set.dataset.captures.len());
    println!("  capture    decode  measure |  laser   hole    rim  plane    fit | 2 threads");
    let mut rows: Vec<[f64; 8]> = Vec::new();
    for c in &set.dataset.captures {
        let (laser_png, led_png) =
            (std::fs::read(set.path(&c.laser_image)).unwrap(), std::fs::read(set.path(&c.led_image)).unwrap());
        let decode = || decode_pair(&laser_png, &led_png);
        if std::env::var_os("STAGES").is_some() {
            let (t, _) = time(RUNS, || holesight::vision::png::decode_gray(&led_png, 1 << 26).unwrap());
            println!("    png fast path, LED image {:.2} ms", t * 1e3);
            let (t, _) = time(RUNS, || holesight::vision::png::decode_gray(&laser_png, 1 << 26).unwrap());
            println!("    png fast path, laser image {:.2} ms", t * 1e3);
            let (t, _) = time(RUNS, || Gray::decode(&laser_png, ImageRole::Laser, 1 << 26).unwrap());
            println!("    Gray::decode, laser image {:.2} ms", t * 1e3);
            let (t, _) = time(RUNS, || image::load_from_memory(&led_png).unwrap());
            println!("    image crate, LED image {:.2} ms", t * 1e3);
        }
        let (decode_s, _) = time(RUNS, decode);
        let (laser, led) = decode();
        let options = MeasureOptions::default();
        let measure_runs = || (0..RUNS).map(|_| measure(&calib, &laser, &led, &options).unwrap().timings).collect();
        let runs: Vec<_> = on_one_core(measure_runs);
        let two_threads: Vec<holesight::measure::Timings> = measure_runs();
        let med = |f: fn(&holesight::measure::Timings) -> f64| median_of(runs.iter().map(f).collect());
        let row = [
            decode_s * 1e3,
            med(|t| t.total_ms),
            med(|t| t.laser_ms),
            med(|t| t.hole_ms),
            med(|t| t.rim_ms),
            med(|t| t.plane_ms),
            med(|t| t.fit_ms),
            median_of(two_threads.iter().map(|t| t.total_ms).collect()),
        ];
        println!(
            "  {:9} {:7.2} {:8.2} | {:6.2} {:6.2} {:6.2} {:6.2} {:6.2} | {:6.2}",
            c.id, row[0], row[1], row[2], row[3], row[4], row[5], row[6], row[7]
        );
        rows.push(row);
        if std::env::var_os("STAGES").is_some() {
            stages(&calib, &laser, &led);
        }
    }
    let m: Vec<f64> = (0..8).map(|k| median_of(rows.iter().map(|r| r[k]).collect())).collect();
    println!(
        "  median    {:7.2} {:8.2} | {:6.2} {:6.2} {:6.2} {:6.2} {:6.2} | {:6.2}",
        m[0], m[1], m[2], m[3], m[4], m[5], m[6], m[7]
    );
}

fn main() {
    // As the binary does (src/memory.rs): image buffers are reused, not faulted in anew.
    holesight::memory::keep_freed_memory();
    // `cargo bench --bench pipeline -- mitsuba` (or `synth`, `fk`) runs one section; `profile`
    // (not in the default run) only measures the Mitsuba captures, decoded once, over and over,
    // for a profiler: `perf record -e cpu-clock target/release/deps/pipeline-… profile`.
    let only: Vec<String> = std::env::args().skip(1).filter(|a| !a.starts_with("--")).collect();
    let wanted = |section: &str| (only.is_empty() && section != "profile") || only.iter().any(|o| o == section);
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    if wanted("mitsuba") {
        for set in ["sensor", "robot"] {
            mitsuba(&root.join("../shared/datasets/sample-mitsuba").join(set));
        }
    }
    if wanted("profile") {
        profile(&root.join("../shared/datasets/sample-mitsuba/sensor"));
    }
    if wanted("synth") {
        synth(root);
    }
    if wanted("fk") {
        forward_kinematics(root);
    }
}

/// The measurement alone, over and over (200 times, or `RUNS`) on each capture of a dataset.
fn profile(dir: &Path) {
    let runs = std::env::var("RUNS").ok().and_then(|r| r.parse().ok()).unwrap_or(200);
    use holesight::dataset::DatasetDir;
    let set = DatasetDir::open(dir).unwrap();
    let calib = SensorCalibration::load(&set.path(&set.dataset.sensor)).unwrap();
    for c in &set.dataset.captures {
        let (laser_png, led_png) =
            (std::fs::read(set.path(&c.laser_image)).unwrap(), std::fs::read(set.path(&c.led_image)).unwrap());
        let (laser, led) = decode_pair(&laser_png, &led_png);
        let (t, _) = on_one_core(|| time(runs, || measure(&calib, &laser, &led, &MeasureOptions::default()).unwrap()));
        println!("  {}: measure median {:.2} ms", c.id, t * 1e3);
    }
}

/// This crate's own seeded renders.
fn synth(root: &Path) {
    let calib = SensorCalibration::load(&root.join("calib/sensor.toml")).unwrap();
    let cases = seeded_plate_set(&calib, 8, 7);
    println!("measurement of 1300 x 1030 captures, one core ({} captures, 30 runs each):", cases.len());
    let mut all_measure = Vec::new();
    let mut all_decode = Vec::new();
    for case in &cases {
        let r = case.render(&calib);
        let (laser_png, led_png) = (r.laser.to_png_8bit(), r.led.to_png_8bit());
        let (decode, _) = time(30, || decode_pair(&laser_png, &led_png));
        let options = MeasureOptions::default();
        let (m, p90) = on_one_core(|| time(30, || measure(&calib, &r.laser, &r.led, &options).unwrap()));
        println!(
            "  {}: measure median {:6.2} ms (p90 {:6.2} ms), decode of both PNGs {:6.2} ms",
            case.id,
            m * 1e3,
            p90 * 1e3,
            decode * 1e3
        );
        if case.id == "P001" {
            println!("    stages: {:?}", measure(&calib, &r.laser, &r.led, &options).unwrap().timings);
            stages(&calib, &r.laser, &r.led);
        }
        all_measure.push(m);
        all_decode.push(decode);
    }
    println!(
        "median over captures: measure {:.2} ms, decode {:.2} ms",
        median_of(all_measure) * 1e3,
        median_of(all_decode) * 1e3
    );
}

/// Forward kinematics of the crate's robot, bare and with the joint-name lookup.
fn forward_kinematics(root: &Path) {
    let robot = Robot::load(&root.join("calib/robot.urdf"), "base_link", "sensor_optical_frame", "tool0").unwrap();
    let chain = &robot.base_from_sensor_chain;
    let q = vec![0.1, -1.4, 1.6, -1.77, -1.57, 0.2];
    const N: usize = 1_000_000;
    let (t, _) = time(9, || {
        let mut acc = 0.0;
        for i in 0..N {
            let mut qi = q.clone();
            qi[0] += i as f64 * 1e-9;
            acc += chain.forward_with(std::hint::black_box(&qi)).translation.vector.x;
        }
        acc
    });
    println!(
        "forward kinematics base_link -> sensor_optical_frame (6 joints + mount): {:.1} ns per pose (median of 9 x {N})",
        t / N as f64 * 1e9
    );
    let joints = RobotPose::Joints(chain.joints.iter().zip(&q).map(|(j, v)| (j.name.clone(), *v)).collect());
    let (t, _) = time(9, || {
        let mut acc = 0.0;
        for _ in 0..100_000 {
            acc += robot.frames(std::hint::black_box(&joints)).unwrap().base_from_sensor.translation.vector.x;
        }
        acc
    });
    println!("  with joint-name lookup and limit checks: {:.1} ns per pose", t / 100_000.0 * 1e9);
}

#[allow(dead_code)]
fn stages(calib: &SensorCalibration, laser: &Gray, led: &Gray) {
    use holesight::vision::{hole, laser as stripe};
    let (t, _) = time(20, || stripe::background_level(laser));
    println!("    background_level {:.2} ms", t * 1e3);
    let bg = stripe::background_level(laser);
    let options = stripe::StripeOptions::default();
    let (t, _) = time(20, || stripe::scan_stripes(laser, &bg, &options));
    println!("    scan_stripes (both directions) {:.2} ms", t * 1e3);
    let scan = stripe::scan_stripes(laser, &bg, &options);
    for id in holesight::calib::LaserId::BOTH {
        let run = holesight::measure::line_run(calib, id);
        let raw = scan.of(run).to_vec();
        let (t, _) = time(20, || stripe::keep_continuous(raw.clone(), run, options.continuity_px));
        println!("    keep_continuous {id} ({} points) {:.2} ms", raw.len(), t * 1e3);
    }
    let (t, _) = time(20, || hole::find_dark_blobs(led, 1000.0));
    println!("    find_dark_blobs {:.2} ms", t * 1e3);
    let measure_options = MeasureOptions::default();
    let lines = holesight::measure::laser_stage::find_laser_lines(calib, laser, &options).unwrap();
    let first = holesight::measure::plane_stage::fit_first_plane(&lines).unwrap();
    let expected = nalgebra::Point2::new(calib.camera.cx, calib.camera.cy);
    let hole =
        holesight::measure::hole_stage::locate_hole(calib, led, &first.plane, expected, &measure_options).unwrap();
    let rim = || holesight::vision::rim::trace_rim(led, &hole.search, &measure_options.rim);
    let (one, _) = on_one_core(|| time(20, rim));
    let (two, _) = time(20, rim);
    println!("    trace_rim one core {:.2} ms, two threads {:.2} ms", one * 1e3, two * 1e3);
}
