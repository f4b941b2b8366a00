//! End-to-end latency of `POST /v1/inspections` with a 1300 x 1030 PNG pair against the real
//! release server on 127.0.0.1: one client, then four concurrent clients. Not a test, not in
//! CI. `cargo bench --bench service`.

#[path = "../tests/common/http.rs"]
mod http;

use std::path::PathBuf;
use std::time::Instant;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn percentile(v: &mut [f64], p: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() as f64 - 1.0) * p).round() as usize]
}

fn main() {
    holesight::memory::keep_freed_memory();
    let dir = root().join("target/bench-service");
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    // One gauge-block capture of PH003.
    let urdf = std::fs::read_to_string(root().join("calib/robot.urdf")).unwrap();
    let robot =
        holesight::robot::Robot::load(&root().join("calib/robot.urdf"), "base_link", "sensor_optical_frame", "tool0")
            .unwrap();
    let mut plan = holesight::plan::FeaturePlan::load(&root().join("calib/features.toml")).unwrap();
    plan.features.retain(|f| f.id == "PH003");
    let calib = holesight::calib::SensorCalibration::load(&root().join("calib/sensor.toml")).unwrap();
    let options = holesight::synth::gauge::GaugeOptions { poses_per_hole: 1, ..Default::default() };
    let ds =
        holesight::synth::gauge::write_gauge_dataset(&dir.join("ds"), &calib, &robot, &urdf, &plan, &options).unwrap();
    let c = &ds.captures[0];
    let laser = std::fs::read(dir.join("ds").join(&c.laser_image)).unwrap();
    let led = std::fs::read(dir.join("ds").join(&c.led_image)).unwrap();
    let config = http::config_file(&dir, "workers = 4\nmax_body_mib = 32\n");
    let server = http::Server::start(&config, dir.join("bench.db"));
    // The same pair as uncompressed TIFF: nothing to inflate.
    let tiff = |png: &[u8]| {
        let img = image::load_from_memory(png).unwrap();
        let mut out = Vec::new();
        img.write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Tiff).unwrap();
        out
    };
    let (laser_tiff, led_tiff) = (tiff(&laser), tiff(&led));
    let post_pair = |k: usize, laser: &[u8], led: &[u8]| {
        let meta = serde_json::json!({"request_id": format!("bench-{k}"), "cell": "bench", "part_serial": format!("B{k}"), "feature": "PH003", "joints": c.joints}).to_string();
        let (ct, body) = http::multipart(&[("laser", laser), ("led", led), ("meta", meta.as_bytes())]);
        let t = Instant::now();
        let r = server.request("POST", "/v1/inspections", &[("Content-Type", &ct)], &body);
        assert_eq!(r.status, 201, "{}", r.text());
        let elapsed = t.elapsed().as_secs_f64() * 1000.0;
        if std::env::var_os("TIMINGS").is_some() {
            let body: serde_json::Value = serde_json::from_str(&r.text()).unwrap();
            eprintln!("{elapsed:.1} ms: {}", body.pointer("/measurement/timings").unwrap_or(&body["timings"]));
        }
        elapsed
    };
    let post = |k: usize| post_pair(k, &laser, &led);
    // Decoding the pair in this process, one image after the other on one core: the floor of
    // a PNG request's latency.
    let decode = |laser: &[u8], led: &[u8]| {
        let t = Instant::now();
        let _ = holesight::vision::Gray::decode(laser, holesight::vision::ImageRole::Laser, 1 << 26).unwrap();
        let _ = holesight::vision::Gray::decode(led, holesight::vision::ImageRole::Led, 1 << 26).unwrap();
        t.elapsed().as_secs_f64() * 1000.0
    };
    let mut decodes: Vec<f64> = (0..30).map(|_| decode(&laser, &led)).collect();
    println!("decoding the PNG pair on one core: median {:.1} ms", percentile(&mut decodes, 0.5));
    for k in 0..5 {
        post(1_000_000 + k); // warm up
    }
    let mut one: Vec<f64> = (0..100).map(post).collect();
    println!(
        "POST /v1/inspections, 1300 x 1030 PNG pair ({} + {} bytes), one client: median {:.1} ms, p99 {:.1} ms (100 requests)",
        laser.len(),
        led.len(),
        percentile(&mut one, 0.5),
        percentile(&mut one, 0.99)
    );
    let mut tiffs: Vec<f64> = (0..100).map(|k| post_pair(500_000 + k, &laser_tiff, &led_tiff)).collect();
    println!(
        "the same pair as uncompressed TIFF ({} + {} bytes), one client: median {:.1} ms, p99 {:.1} ms (100 requests)",
        laser_tiff.len(),
        led_tiff.len(),
        percentile(&mut tiffs, 0.5),
        percentile(&mut tiffs, 0.99)
    );
    let mut four: Vec<f64> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..4)
            .map(|t| s.spawn(move || (0..50).map(|k| post(10_000 * (t + 1) + k)).collect::<Vec<f64>>()))
            .collect();
        handles.into_iter().flat_map(|h| h.join().unwrap()).collect()
    });
    println!(
        "four concurrent clients: median {:.1} ms, p99 {:.1} ms (200 requests, 4 workers on {} cores)",
        percentile(&mut four, 0.5),
        percentile(&mut four, 0.99),
        std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1)
    );
    server.stop();
}
