use holesight::calib::SensorCalibration;
use holesight::dataset::DatasetDir;
use holesight::measure::{MeasureOptions, Method, measure};
use holesight::vision::{Gray, ImageRole};
fn main() {
    let dir = std::path::PathBuf::from(std::env::args().nth(1).unwrap());
    let method: Method = std::env::args().nth(2).unwrap_or("robust".into()).parse().unwrap();
    let ds = DatasetDir::open(&dir).unwrap();
    let calib = SensorCalibration::load(&ds.path(&ds.dataset.sensor)).unwrap();
    for c in &ds.dataset.captures {
        let laser = Gray::decode(&std::fs::read(ds.path(&c.laser_image)).unwrap(), ImageRole::Laser, 1 << 24).unwrap();
        let led = Gray::decode(&std::fs::read(ds.path(&c.led_image)).unwrap(), ImageRole::Led, 1 << 24).unwrap();
        let opts = MeasureOptions { method, ..Default::default() };
        match measure(&calib, &laser, &led, &opts) {
            Ok(m) => {
                let t = c.truth.as_ref().unwrap();
                let e = m.hole.center_in_sensor.coords - nalgebra::Vector3::from(t.center_mm);
                let n = nalgebra::Vector3::from(t.normal);
                let ang = m.hole.normal_in_sensor.dot(&n).min(1.0).acos().to_degrees();
                println!(
                    "{} err_um {:7.2} ({:6.2} {:6.2} {:6.2}) dD_um {:7.2} n_deg {:.4} plane_rms {:.2} fit_rms {:.2} used {}/{} cov {:.2} lines {}/{} {}/{} gap {:?} {:?} t {:.1}ms",
                    c.id,
                    e.norm() * 1000.0,
                    e.x * 1e3,
                    e.y * 1e3,
                    e.z * 1e3,
                    (m.hole.diameter_mm - t.diameter_mm) * 1000.0,
                    ang,
                    m.diagnostics.plane_rms_um,
                    m.diagnostics.fit_rms_um,
                    m.diagnostics.rim_points_used,
                    m.diagnostics.rim_points,
                    m.diagnostics.rim_coverage,
                    m.diagnostics.laser_x.points_used,
                    m.diagnostics.laser_x.points_detected,
                    m.diagnostics.laser_y.points_used,
                    m.diagnostics.laser_y.points_detected,
                    m.diagnostics.laser_x.gap_mismatch_px,
                    m.diagnostics.laser_y.gap_mismatch_px,
                    m.timings.total_ms
                );
            }
            Err(e) => println!("{} ERROR {e} {:?}", c.id, e.kind),
        }
    }
}
