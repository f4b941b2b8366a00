//! What a calibration is worth where it is used: holes over the working volume (5-16 mm on
//! plates at 90-110 mm, tilted 0-35°, both laser lines across the hole), their rim and laser
//! pixels projected through one calibration, then triangulated, fitted and back-projected
//! through another — the measurement's geometry without its image processing. The centre
//! errors, before and after the best rigid motion of the sensor frame (which a hand-eye
//! calibration absorbs), and their uncertainty propagated from a parameter covariance.

use crate::calib::SensorCalibration;
use crate::geometry::Plane;
use crate::geometry::circle::fit_circle_algebraic;
use crate::geometry::plane::fit_plane_tls;
use nalgebra::{DMatrix, Matrix3, Point2, Point3, Rotation3, Unit, Vector3};

/// A hole of the working volume, sensor frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WorkingHole {
    /// Centre of the top rim, mm.
    pub center: Point3<f64>,
    /// Plate normal, towards the sensor.
    pub normal: Unit<Vector3<f64>>,
    /// Radius, mm.
    pub radius_mm: f64,
}

/// The holes of the working volume for a sensor: at depths 90-110 mm, tilts 0-35° at four
/// azimuths, diameters 5-16 mm, each centred where the sensor's two laser lines cross on the
/// plate (as the robot aims it); those whose rim the camera sees whole ([`pixels_of`]).
pub fn working_volume(calib: &SensorCalibration) -> Vec<WorkingHole> {
    let mut holes = candidate_holes(calib);
    holes.retain(|h| pixels_of(calib, h).is_some());
    holes
}

fn candidate_holes(calib: &SensorCalibration) -> Vec<WorkingHole> {
    let [x, y] = calib.lasers;
    // The line where the two sheets meet.
    let dir = x.normal.cross(&y.normal).normalize();
    let dir = if dir.z < 0.0 { -dir } else { dir };
    let on = point_on_both(&x, &y);
    let mut holes = Vec::new();
    for (i, depth) in [90.0, 95.0, 100.0, 105.0, 110.0].into_iter().enumerate() {
        let at = on + dir * ((depth - on.z) / dir.z);
        for (j, tilt) in [0.0f64, 15.0, 25.0, 35.0].into_iter().enumerate() {
            let azimuths: &[f64] = if tilt == 0.0 { &[0.0] } else { &[45.0, 135.0, 225.0, 315.0] };
            for &azimuth in azimuths {
                let (t, a) = (tilt.to_radians(), azimuth.to_radians());
                let normal = Unit::new_normalize(-Vector3::new(t.sin() * a.cos(), t.sin() * a.sin(), t.cos()));
                let diameter = [5.0, 8.0, 12.0, 16.0][(i + j + (azimuth / 90.0) as usize) % 4];
                holes.push(WorkingHole { center: at, normal, radius_mm: diameter / 2.0 });
            }
        }
    }
    holes
}

/// A point on both planes (the least-norm one).
fn point_on_both(a: &Plane, b: &Plane) -> Point3<f64> {
    let (n1, n2) = (a.normal.into_inner(), b.normal.into_inner());
    let c = n1.dot(&n2);
    let det = 1.0 - c * c;
    let (s, t) = ((a.offset_mm - c * b.offset_mm) / det, (b.offset_mm - c * a.offset_mm) / det);
    Point3::from(n1 * s + n2 * t)
}

/// The pixels a sensor sees of a hole: its rim (72 points) and both laser lines on the plate
/// outside the hole (to 6 mm beyond the rim, as far as the image reaches); `None` when the
/// rim leaves the image or a line keeps fewer than 8 points.
pub fn pixels_of(truth: &SensorCalibration, hole: &WorkingHole) -> Option<HolePixels> {
    let plate = Plane::through(&hole.center, hole.normal);
    let (e1, e2) = plate.basis(&Vector3::x());
    let cam = &truth.camera;
    let see = |p: Point3<f64>| cam.project(&p).filter(|q| cam.contains(*q));
    let rim = (0..72)
        .map(|k| {
            let a = std::f64::consts::TAU * f64::from(k) / 72.0;
            see(hole.center + (e1 * a.cos() + e2 * a.sin()) * hole.radius_mm)
        })
        .collect::<Option<Vec<_>>>()?;
    let mut laser: [Vec<Point2<f64>>; 2] = [Vec::new(), Vec::new()];
    for (k, sheet) in truth.lasers.iter().enumerate() {
        let along = plate.normal.cross(&sheet.normal).normalize();
        let on = point_on_both(&plate, sheet);
        let on = on + along * along.dot(&(hole.center - on));
        for i in 0..=24 {
            let s = hole.radius_mm + 0.3 + 0.25 * f64::from(i);
            laser[k].extend(see(on + along * s));
            laser[k].extend(see(on - along * s));
        }
    }
    (laser[0].len() >= 8 && laser[1].len() >= 8).then_some(HolePixels { rim, laser })
}

/// A hole as pixels.
#[derive(Debug, Clone, PartialEq)]
pub struct HolePixels {
    /// Rim points, px.
    pub rim: Vec<Point2<f64>>,
    /// Laser stripe points of lines x and y, px.
    pub laser: [Vec<Point2<f64>>; 2],
}

/// The centre a calibration gives a hole seen as `pixels`: laser points on its sheets, the
/// plate by total least squares, the rim's rays met with the plate, a circle fitted in it.
pub fn center_through(calib: &SensorCalibration, pixels: &HolePixels) -> Option<Point3<f64>> {
    let cam = &calib.camera;
    let mut points = Vec::new();
    for (k, sheet) in calib.lasers.iter().enumerate() {
        for &px in &pixels.laser[k] {
            points.push(sheet.intersect_ray(&cam.ray_in_sensor(px)?)?);
        }
    }
    let (plate, _) = fit_plane_tls(&points)?;
    let (e1, e2) = plate.basis(&Vector3::x());
    let origin = plate.project(&Point3::origin());
    let in_plane = pixels
        .rim
        .iter()
        .map(|&px| {
            let p = plate.intersect_ray(&cam.ray_in_sensor(px)?)?;
            Some(Point2::new(e1.dot(&(p - origin)), e2.dot(&(p - origin))))
        })
        .collect::<Option<Vec<_>>>()?;
    let circle = fit_circle_algebraic(&in_plane)?;
    Some(origin + e1 * circle.center.x + e2 * circle.center.y)
}

/// The centre errors (µm, sensor frame) of the working volume's holes seen through `truth`
/// and measured through `recovered`: `None` for a hole either cannot handle.
pub fn center_errors_um(truth: &SensorCalibration, recovered: &SensorCalibration) -> Vec<Option<Vector3<f64>>> {
    working_volume(truth)
        .iter()
        .map(|hole| {
            let pixels = pixels_of(truth, hole)?;
            Some((center_through(recovered, &pixels)? - hole.center) * 1000.0)
        })
        .collect()
}

/// RMS of the centre errors (µm), and the same after the best rigid motion of the sensor
/// frame (the motion that carries the measured centres onto the true ones).
pub fn rms_before_and_after_rigid(truth: &SensorCalibration, recovered: &SensorCalibration) -> Option<(f64, f64)> {
    rigid_rms_um(&working_volume(truth), &center_errors_um(truth, recovered))
}

/// RMS of the centre errors of `holes` (µm, from [`center_errors_um`]), and the same after
/// the best rigid motion; `None` when a hole was not measured.
pub fn rigid_rms_um(holes: &[WorkingHole], errors_um: &[Option<Vector3<f64>>]) -> Option<(f64, f64)> {
    let true_centres: Vec<Point3<f64>> = holes.iter().map(|h| h.center).collect();
    let measured: Vec<Point3<f64>> =
        holes.iter().zip(errors_um).map(|(h, e)| e.map(|e| h.center + e / 1000.0)).collect::<Option<_>>()?;
    let before = rms_distance_um(&measured, &true_centres);
    let aligned = rigid_fit(&measured, &true_centres)?;
    let moved: Vec<Point3<f64>> = measured.iter().map(|p| aligned.0 * p + aligned.1).collect();
    Some((before, rms_distance_um(&moved, &true_centres)))
}

fn rms_distance_um(a: &[Point3<f64>], b: &[Point3<f64>]) -> f64 {
    let sum: f64 = a.iter().zip(b).map(|(p, q)| (p - q).norm_squared()).sum();
    1000.0 * (sum / a.len().max(1) as f64).sqrt()
}

/// The rotation and translation that carry `from` onto `to` in least squares (Kabsch).
pub fn rigid_fit(from: &[Point3<f64>], to: &[Point3<f64>]) -> Option<(Rotation3<f64>, Vector3<f64>)> {
    let n = from.len() as f64;
    if from.len() < 3 || from.len() != to.len() {
        return None;
    }
    let ca = from.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / n;
    let cb = to.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / n;
    let h =
        from.iter().zip(to).fold(Matrix3::zeros(), |acc, (p, q)| acc + (p.coords - ca) * (q.coords - cb).transpose());
    let svd = h.svd(true, true);
    let (u, vt) = (svd.u?, svd.v_t?);
    let mut d = Matrix3::identity();
    if (vt.transpose() * u.transpose()).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    let r = Rotation3::from_matrix_unchecked(vt.transpose() * d * u.transpose());
    Some((r, cb - r * ca))
}

/// The calibration moved by a flat vector of increments, in the bundle's order for the camera
/// and the sheets (the free intrinsics, then `[a, b, c]` per sheet); `None` when the step
/// leaves no valid camera.
pub type Stepper<'a> = &'a dyn Fn(&[f64]) -> Option<SensorCalibration>;

/// The standard uncertainty (µm: the square root of the summed variances of the three axes)
/// of each hole's centre measured through `calib`, from the covariance `cov` of the
/// parameter increments that `step` applies: the Jacobian of the centres by central
/// differences. `None` for a hole `calib` does not see whole, or when a step leaves no camera.
pub fn center_sigmas_um(
    calib: &SensorCalibration,
    holes: &[WorkingHole],
    cov: &DMatrix<f64>,
    steps: &[f64],
    step: Stepper,
) -> Vec<Option<f64>> {
    let pixels: Vec<Option<HolePixels>> = holes.iter().map(|h| pixels_of(calib, h)).collect();
    let n = steps.len();
    // Centres at every plus and minus step of every parameter.
    let mut columns: Vec<Vec<Option<Vector3<f64>>>> = Vec::with_capacity(n);
    for (i, &h) in steps.iter().enumerate() {
        let mut delta = vec![0.0; n];
        delta[i] = h;
        let plus = step(&delta);
        delta[i] = -h;
        let minus = step(&delta);
        columns.push(
            pixels
                .iter()
                .map(|px| {
                    let (px, plus, minus) = (px.as_ref()?, plus.as_ref()?, minus.as_ref()?);
                    Some((center_through(plus, px)? - center_through(minus, px)?) / (2.0 * h))
                })
                .collect(),
        );
    }
    (0..holes.len())
        .map(|k| {
            let mut jac = DMatrix::<f64>::zeros(3, n);
            for (i, column) in columns.iter().enumerate() {
                let d = column[k]?;
                jac.set_column(i, &d);
            }
            let sigma = &jac * cov * jac.transpose();
            Some(1000.0 * sigma.trace().max(0.0).sqrt())
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn design() -> SensorCalibration {
        SensorCalibration::load(&std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("calib/sensor.toml")).unwrap()
    }

    /// Through the calibration that made the pixels, every hole comes back where it is; a
    /// principal point 5 px off errs by about a tenth of a millimetre, most of it a rigid
    /// motion.
    #[test]
    fn the_working_volume_measures_exactly_through_its_own_calibration() {
        let calib = design();
        let holes = working_volume(&calib);
        assert!(holes.len() >= 50 && holes.len() <= 65, "{} holes", holes.len());
        for d in [5.0, 8.0, 12.0, 16.0] {
            assert!(holes.iter().any(|h| h.radius_mm * 2.0 == d), "no {d} mm hole");
        }
        let errors = center_errors_um(&calib, &calib);
        assert!(errors.iter().all(|e| e.is_some_and(|e| e.norm() < 1e-6)), "{errors:?}");
        let mut off = calib.clone();
        off.camera.cx += 5.0;
        let (before, after) = rms_before_and_after_rigid(&calib, &off).unwrap();
        assert!(before > 100.0 && after < 0.5 * before, "{before} {after}");
    }

    #[test]
    fn the_rigid_fit_undoes_a_known_motion() {
        let from: Vec<Point3<f64>> =
            [[0.0, 0.0, 100.0], [10.0, 0.0, 95.0], [0.0, 8.0, 105.0], [-5.0, -3.0, 110.0]].map(Point3::from).to_vec();
        let r = Rotation3::from_euler_angles(0.01, -0.02, 0.03);
        let t = Vector3::new(0.1, -0.2, 0.3);
        let to: Vec<Point3<f64>> = from.iter().map(|p| r * p + t).collect();
        let (rr, tt) = rigid_fit(&from, &to).unwrap();
        assert!((rr.matrix() - r.matrix()).norm() < 1e-10 && (tt - t).norm() < 1e-8);
    }
}
