//! Sensor-calibration views with known truth: a checkerboard target printed on a plate,
//! seeded sets of good calibration poses, a "true" sensor perturbed from its design, and the
//! writer of `calib-dataset/1` folders (`shared/spec/calib-dataset.md`) with a `truth.json`
//! in the shape of the independent sample's (`shared/datasets/sample-mitsuba/calib`).
//!
//! Frames. The target frame is the spec's: origin at inner corner 0, x along a row of `cols`
//! corners, y along a column of `rows` corners, z = x cross y into the plate (away from the
//! camera); corner k lies at `(s (k mod cols), s (k div cols), 0)`. A view's pose is
//! `camera_from_target`, which maps target coordinates into the camera (= sensor) frame. The
//! renderer's plate frame has its z out of the material, so the board's plate is placed by
//! `sensor_from_plate = camera_from_target * target_from_plate`, with `plate_from_target` a
//! half turn about x ([`Checkerboard::plate_from_target`], origin at corner 0).
//!
//! Poses. A view is drawn as a tilt of the target's z away from the optical axis (the tilt,
//! towards an azimuth in the image), an in-plane rotation about the target's z, and the
//! board centre placed at a depth on (nearly) the optical axis; it is kept when every inner
//! corner projects at least [`CORNER_MARGIN_PX`] inside the image, the whole board covers at
//! least [`MIN_BOARD_FILL`] of the image, and, for a plane view, both laser lines cross at
//! least [`MIN_LASER_VISIBLE`] of its height.

use crate::calib::{CameraFile, LaserFile, LaserId, SensorCalibration};
use crate::calib_dataset::{CALIB_DATASET_FORMAT, CalibDataset, CalibView, TargetSpec};
use crate::geometry::{Camera, Plane};
use crate::numeric::rng::SplitMix64;
use crate::synth::plate::{Checkerboard, PlateScene, RenderOptions, render_laser, render_led};
use crate::vision::Gray;
use nalgebra::{Isometry3, Point2, Point3, Translation3, Unit, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// The least distance of an inner corner from the image border in a generated view, px.
pub const CORNER_MARGIN_PX: f64 = 6.0;
/// The least fraction of the image the whole board (outer squares included) covers in a
/// generated view. The sample's views cover 0.48 to 0.69.
pub const MIN_BOARD_FILL: f64 = 0.45;
/// The least length of each laser line inside the image in a generated plane view, as a
/// fraction of the image height (the sample's lines cross 1.0-1.3 heights).
pub const MIN_LASER_VISIBLE: f64 = 0.7;
/// Diffuse reflectance of the black squares (the sample's).
pub const BLACK_ALBEDO: f64 = 0.04;
/// Diffuse reflectance of the white squares and of the plate around the board (the sample's).
pub const WHITE_ALBEDO: f64 = 0.8;
/// Draws per view before [`seeded_board_views`] gives up on it.
const MAX_ATTEMPTS: usize = 100_000;

/// A planar checkerboard target: `(cols + 1) x (rows + 1)` squares for `inner_corners =
/// [cols, rows]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoardTarget {
    /// Inner corners `[cols, rows]`.
    pub inner_corners: [usize; 2],
    /// Side of a square, mm.
    pub square_mm: f64,
}

impl Default for BoardTarget {
    /// The sample's board: 9 x 7 inner corners of 2 mm squares.
    fn default() -> Self {
        Self { inner_corners: [9, 7], square_mm: 2.0 }
    }
}

impl BoardTarget {
    /// The inner corners in the target frame, mm, in OpenCV's object-point order.
    pub fn corners_in_target(&self) -> Vec<Point3<f64>> {
        let [cols, rows] = self.inner_corners;
        (0..cols * rows)
            .map(|k| Point3::new(self.square_mm * (k % cols) as f64, self.square_mm * (k / cols) as f64, 0.0))
            .collect()
    }

    /// The centre of the corner grid (and of the board) in the target frame, mm.
    pub fn center_in_target(&self) -> Point3<f64> {
        let [cols, rows] = self.inner_corners;
        Point3::new(self.square_mm * (cols as f64 - 1.0) / 2.0, self.square_mm * (rows as f64 - 1.0) / 2.0, 0.0)
    }

    /// The board's outline (outer edges of the outer squares) in the target frame, mm,
    /// `per_edge` points along each of the four edges, in order around the board.
    fn outline_in_target(&self, per_edge: usize) -> Vec<Point3<f64>> {
        let s = self.square_mm;
        let [cols, rows] = self.inner_corners;
        let (x0, y0, x1, y1) = (-s, -s, s * cols as f64, s * rows as f64);
        let ends = [((x0, y0), (x1, y0)), ((x1, y0), (x1, y1)), ((x1, y1), (x0, y1)), ((x0, y1), (x0, y0))];
        let mut out = Vec::with_capacity(4 * per_edge);
        for ((ax, ay), (bx, by)) in ends {
            for k in 0..per_edge {
                let f = k as f64 / per_edge as f64;
                out.push(Point3::new(ax + (bx - ax) * f, ay + (by - ay) * f, 0.0));
            }
        }
        out
    }

    /// The board as printed on the renderer's plate (corner 0 at the plate origin).
    pub fn checkerboard(&self) -> Checkerboard {
        Checkerboard {
            inner_corners: self.inner_corners,
            square_mm: self.square_mm,
            origin_mm: [0.0, 0.0],
            black_albedo: BLACK_ALBEDO,
            white_albedo: WHITE_ALBEDO,
        }
    }
}

/// One calibration view: the target's pose, and whether a laser image is taken too.
#[derive(Debug, Clone, PartialEq)]
pub struct BoardView {
    /// View id (`target-01`, `plane-01`).
    pub id: String,
    /// Maps target coordinates into camera (sensor) coordinates, mm.
    pub camera_from_target: Isometry3<f64>,
    /// A plane view: a laser image of the plain plate at the same pose is rendered too.
    pub with_laser: bool,
}

/// The ranges a seeded calibration set is drawn from.
#[derive(Debug, Clone, PartialEq)]
pub struct BoardSetSpec {
    /// Views of the target alone (LED image only).
    pub target_views: usize,
    /// Plane views (LED and laser image).
    pub plane_views: usize,
    /// Inner corners `[cols, rows]`.
    pub inner_corners: [usize; 2],
    /// Side of a square, mm.
    pub square_mm: f64,
    /// Depths of the board centre, mm.
    pub distance_mm: (f64, f64),
    /// Tilts of the board from frontal, deg (one target view is frontal).
    pub tilt_deg: (f64, f64),
}

impl Default for BoardSetSpec {
    /// The sample's set: 8 target and 4 plane views of a 9 x 7 board of 2 mm squares at
    /// 90-110 mm, tilted 15-35°.
    fn default() -> Self {
        Self {
            target_views: 8,
            plane_views: 4,
            inner_corners: [9, 7],
            square_mm: 2.0,
            distance_mm: (90.0, 110.0),
            tilt_deg: (15.0, 35.0),
        }
    }
}

impl BoardSetSpec {
    /// The target of the set.
    pub fn target(&self) -> BoardTarget {
        BoardTarget { inner_corners: self.inner_corners, square_mm: self.square_mm }
    }
}

/// How one view's pose is drawn.
struct PoseDraw {
    tilt_deg: (f64, f64),
    /// Azimuth of the tilt in the image, deg from +u (towards +v).
    azimuth_deg: f64,
    /// Centre of the in-plane rotation's range, deg (0 or 90).
    rotation_deg: f64,
    laser: bool,
}

/// A seeded set of good calibration views: `target_views` views of the target and then
/// `plane_views` plane views.
///
/// Target views are tilted towards azimuths a golden angle (137.5°) apart, with small
/// in-plane rotations (±4°); when there are at least four, the second- and third-last (one
/// when there are fewer than six) are turned by about 90° (±5°), and the last is frontal.
/// Plane views are tilted as well, at azimuths between the target views'. The board centre
/// is put within 1.5 mm of the optical axis. `calib` should be the calibration the views
/// will be rendered with. A view that finds no acceptable pose in 100 000 draws is left out,
/// so the result is shorter than asked when the ranges do not fit the camera.
pub fn seeded_board_views(calib: &SensorCalibration, spec: &BoardSetSpec, seed: u64) -> Vec<BoardView> {
    let board = spec.target();
    let mut rng = SplitMix64::new(seed);
    let n = spec.target_views;
    let mut draws = Vec::with_capacity(n + spec.plane_views);
    for k in 0..n {
        let turned = (n >= 6 && (k == n - 3 || k == n - 2)) || (n >= 4 && k == n - 2);
        let frontal = k == n - 1;
        draws.push((
            format!("target-{:02}", k + 1),
            PoseDraw {
                tilt_deg: if frontal { (0.0, 0.0) } else { spec.tilt_deg },
                azimuth_deg: 137.5 * k as f64,
                rotation_deg: if turned { 90.0 } else { 0.0 },
                laser: false,
            },
        ));
    }
    for k in 0..spec.plane_views {
        draws.push((
            format!("plane-{:02}", k + 1),
            PoseDraw { tilt_deg: spec.tilt_deg, azimuth_deg: 68.75 + 137.5 * k as f64, rotation_deg: 0.0, laser: true },
        ));
    }
    draws
        .into_iter()
        .filter_map(|(id, draw)| {
            let camera_from_target = draw_pose(calib, &board, spec, &draw, &mut rng)?;
            Some(BoardView { id, camera_from_target, with_laser: draw.laser })
        })
        .collect()
}

/// Draws poses until one passes [`view_is_good`]; `None` after [`MAX_ATTEMPTS`].
fn draw_pose(
    calib: &SensorCalibration,
    board: &BoardTarget,
    spec: &BoardSetSpec,
    draw: &PoseDraw,
    rng: &mut SplitMix64,
) -> Option<Isometry3<f64>> {
    let rotation_half_range_deg = if draw.rotation_deg == 0.0 { 4.0 } else { 5.0 };
    for _ in 0..MAX_ATTEMPTS {
        let tilt = rng.range(draw.tilt_deg.0, draw.tilt_deg.1).to_radians();
        let azimuth = (draw.azimuth_deg + rng.range(-10.0, 10.0)).to_radians();
        let rotation = (draw.rotation_deg + rng.range(-rotation_half_range_deg, rotation_half_range_deg)).to_radians();
        let distance = rng.range(spec.distance_mm.0, spec.distance_mm.1);
        let offset = [rng.range(-1.5, 1.5), rng.range(-1.5, 1.5)];
        // The tilt turns the target's z from the optical axis towards (cos a, sin a, 0):
        // a rotation about the image-plane axis (-sin a, cos a, 0).
        let axis = Unit::new_normalize(Vector3::new(-azimuth.sin(), azimuth.cos(), 0.0));
        let camera_from_target_rotation = UnitQuaternion::from_axis_angle(&axis, tilt)
            * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), rotation);
        let center_in_camera = Vector3::new(offset[0], offset[1], distance);
        let translation = center_in_camera - camera_from_target_rotation * board.center_in_target().coords;
        let pose = Isometry3::from_parts(Translation3::from(translation), camera_from_target_rotation);
        if view_is_good(calib, board, &pose, draw.laser) {
            return Some(pose);
        }
    }
    None
}

/// The acceptance rules of a generated view (module doc).
fn view_is_good(
    calib: &SensorCalibration,
    board: &BoardTarget,
    camera_from_target: &Isometry3<f64>,
    laser: bool,
) -> bool {
    let cam = &calib.camera;
    let (w, h) = (cam.width as f64, cam.height as f64);
    let m = CORNER_MARGIN_PX;
    let corners_inside = board.corners_in_target().iter().all(|c| {
        cam.project(&(camera_from_target * c))
            .is_some_and(|px| px.x >= m && px.y >= m && px.x <= w - 1.0 - m && px.y <= h - 1.0 - m)
    });
    if !corners_inside || board_fill(cam, board, camera_from_target) < MIN_BOARD_FILL {
        return false;
    }
    !laser
        || LaserId::BOTH
            .iter()
            .all(|&id| laser_visible_px(calib, id, camera_from_target).is_some_and(|l| l >= MIN_LASER_VISIBLE * h))
}

/// The fraction of the image the whole board covers: its projected outline (16 points an
/// edge, so distortion bends it) clipped to the image rectangle.
fn board_fill(cam: &Camera, board: &BoardTarget, camera_from_target: &Isometry3<f64>) -> f64 {
    let outline: Option<Vec<Point2<f64>>> =
        board.outline_in_target(16).iter().map(|p| cam.project(&(camera_from_target * p))).collect();
    let Some(mut polygon) = outline else { return 0.0 };
    let (w, h) = (cam.width as f64 - 0.5, cam.height as f64 - 0.5);
    // Sutherland-Hodgman against the four sides: each keeps the points where
    // `kx x + ky y + k0 >= 0`.
    let sides = [(1.0, 0.0, 0.5), (-1.0, 0.0, w), (0.0, 1.0, 0.5), (0.0, -1.0, h)];
    for (kx, ky, k0) in sides {
        let inside = |p: &Point2<f64>| kx * p.x + ky * p.y + k0;
        let mut clipped = Vec::with_capacity(polygon.len() + 4);
        for (i, b) in polygon.iter().enumerate() {
            let a = polygon[(i + polygon.len() - 1) % polygon.len()];
            let (fa, fb) = (inside(&a), inside(b));
            if (fa >= 0.0) != (fb >= 0.0) {
                clipped.push(a + (b - a) * (fa / (fa - fb)));
            }
            if fb >= 0.0 {
                clipped.push(*b);
            }
        }
        polygon = clipped;
        if polygon.is_empty() {
            return 0.0;
        }
    }
    let n = polygon.len();
    let twice_area: f64 =
        (0..n).map(|i| polygon[i].x * polygon[(i + 1) % n].y - polygon[(i + 1) % n].x * polygon[i].y).sum();
    0.5 * twice_area.abs() / (cam.width as f64 * cam.height as f64)
}

/// The length of one laser line (its sheet cut by the target plane) inside the image, px;
/// `None` when the sheet is parallel to the plane or its emitter is behind the plate.
fn laser_visible_px(calib: &SensorCalibration, id: LaserId, camera_from_target: &Isometry3<f64>) -> Option<f64> {
    let sheet = calib.laser(id);
    let plate = target_plane_in_camera(camera_from_target);
    let (n1, d1, n2, d2) = (sheet.normal.into_inner(), sheet.offset_mm, plate.normal.into_inner(), plate.offset_mm);
    let u = n1.cross(&n2);
    if u.norm() < 1e-6 {
        return None;
    }
    // The point of both planes nearest the origin: (d1 (n2 x u) + d2 (u x n1)) / |u|^2.
    let p0 = Point3::from((n2.cross(&u) * d1 + u.cross(&n1) * d2) / u.norm_squared());
    let u = u.normalize();
    // The emitter (on the sheet, in the lens plane) must light the face the camera sees.
    let lateral = n1.x * n1.x + n1.y * n1.y;
    let emitter = Vector3::new(d1 * n1.x / lateral, d1 * n1.y / lateral, 0.0);
    if n2.dot(&emitter) >= d2 {
        return None;
    }
    let cam = &calib.camera;
    let step_mm = 0.05;
    let mut length = 0.0;
    let mut previous: Option<Point2<f64>> = None;
    for k in -1200..=1200 {
        let p = p0 + u * (k as f64 * step_mm);
        let px = cam.project(&p).filter(|px| cam.contains(*px));
        if let (Some(a), Some(b)) = (previous, px) {
            length += (b - a).norm();
        }
        previous = px;
    }
    Some(length)
}

/// The target plane (z = 0 of the target) in the camera frame, normal away from the camera
/// (along the target's z), so `offset_mm > 0` for a target in front of the camera.
pub fn target_plane_in_camera(camera_from_target: &Isometry3<f64>) -> Plane {
    let normal = Unit::new_normalize(camera_from_target.rotation * Vector3::z());
    Plane::through(&Point3::from(camera_from_target.translation.vector), normal)
}

/// A "true" sensor around its design, differing as a real one does: `fx = fy` within ±0.2 %
/// of the design's mean focal length, the principal point within ±4 px, `k1 = -0.04 ± 0.02`,
/// `k2` within ±0.02, `p1`, `p2` within ±3e-4, `k3 = 0`; each laser sheet's normal turned by
/// 0.05-0.3° about a random axis perpendicular to it (still a unit vector) and its offset
/// moved by up to ±0.3 mm (kept positive). Uniform draws, deterministic per seed.
pub fn perturbed_calibration(design: &SensorCalibration, seed: u64) -> SensorCalibration {
    let mut rng = SplitMix64::new(seed ^ 0x7e57_ca11_b000_0001);
    let d = &design.camera;
    let f = 0.5 * (d.fx + d.fy) * (1.0 + rng.range(-0.002, 0.002));
    let camera = Camera {
        width: d.width,
        height: d.height,
        fx: f,
        fy: f,
        cx: d.cx + rng.range(-4.0, 4.0),
        cy: d.cy + rng.range(-4.0, 4.0),
        distortion: [
            -0.04 + rng.range(-0.02, 0.02),
            rng.range(-0.02, 0.02),
            rng.range(-3e-4, 3e-4),
            rng.range(-3e-4, 3e-4),
            0.0,
        ],
    };
    let lasers = design.lasers.map(|plane| {
        let n = plane.normal.into_inner();
        // A unit axis perpendicular to n, at a random angle around it.
        let helper = if n.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
        let e1 = n.cross(&helper).normalize();
        let e2 = n.cross(&e1);
        let phi = rng.range(0.0, std::f64::consts::TAU);
        let axis = Unit::new_normalize(e1 * phi.cos() + e2 * phi.sin());
        let tilt = rng.range(0.05, 0.3).to_radians();
        let normal = Unit::new_normalize(UnitQuaternion::from_axis_angle(&axis, tilt) * n);
        let offset_mm = (plane.offset_mm + rng.range(-0.3, 0.3)).max(1e-3);
        Plane { normal, offset_mm }
    });
    SensorCalibration { serial: design.serial.clone(), camera, lasers, warnings: Vec::new(), covariance: None }
}

/// The render options of calibration views, made to look like the sample's images: white
/// squares and plate around 150-220 grey levels (brighter where the plate is nearer), black
/// squares about 8, the lens's cos⁴ vignetting, read noise 2 DN; in a plane view's laser
/// image the lines peak around 100-150 on a plate at about 6.
pub fn board_render_options(seed: u64) -> RenderOptions {
    RenderOptions {
        laser_peak_dn: 85.0,
        ambient_dn: 3.5,
        led_level_dn: 122.0,
        vignetting_cos_power: 4.0,
        legacy_border_sampling: false,
        read_noise_dn: 2.0,
        focus_z_mm: 100.0,
        seed,
        ..RenderOptions::default()
    }
}

/// The scene of a view: a plain 80 x 80 mm plate without holes, centred on the board, of
/// the white squares' albedo, with the board printed on it when `printed`.
pub fn board_scene(board: &BoardTarget, camera_from_target: &Isometry3<f64>, printed: bool) -> PlateScene {
    let pattern = board.checkerboard();
    let plate_from_target = pattern.plate_from_target();
    let sensor_from_plate = camera_from_target * plate_from_target.inverse();
    let center_in_plate = plate_from_target * board.center_in_target();
    let mut scene = PlateScene::new(
        Point3::from(sensor_from_plate.translation.vector),
        Unit::new_normalize(sensor_from_plate.rotation * Vector3::z()),
        0.0,
        2.0,
    );
    // `PlateScene::new` picks its own x axis; the board needs exactly this frame.
    scene.sensor_from_plate = sensor_from_plate;
    scene.plate_center_mm = [center_in_plate.x, center_in_plate.y];
    scene.plate_half_size_mm = 40.0;
    scene.albedo = WHITE_ALBEDO;
    scene.pattern = printed.then_some(pattern);
    scene
}

/// Renders a view: the LED image of the board, and for a plane view the laser image of the
/// plain plate at the same pose (no pattern). The two images' noise is independent.
pub fn render_board_view(
    calib: &SensorCalibration,
    board: &BoardTarget,
    view: &BoardView,
    options: &RenderOptions,
) -> (Gray, Option<Gray>) {
    let led = render_led(calib, &board_scene(board, &view.camera_from_target, true), options);
    let laser =
        view.with_laser.then(|| render_laser(calib, &board_scene(board, &view.camera_from_target, false), options));
    (led, laser)
}

/// The inner corners of a view in the image, px, in the target's corner order: projected
/// through `calib`'s camera with its distortion. A corner behind the camera is `(NaN, NaN)`.
pub fn true_corners_px(calib: &SensorCalibration, board: &BoardTarget, view: &BoardView) -> Vec<Point2<f64>> {
    board
        .corners_in_target()
        .iter()
        .map(|c| calib.camera.project(&(view.camera_from_target * c)).unwrap_or(Point2::new(f64::NAN, f64::NAN)))
        .collect()
}

/// `truth.json` of a synthetic calibration dataset (the sample's shape).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct CalibTruthFile {
    /// What the file is.
    pub what: String,
    /// Where the conventions are written.
    pub conventions: String,
    /// The true camera.
    pub camera: CameraFile,
    /// The true laser sheets, sensor frame.
    pub lasers: Vec<LaserFile>,
    /// The target.
    pub target: TruthTarget,
    /// Per view id: the target's pose and corners.
    pub images: BTreeMap<String, TruthImage>,
}

/// `target` of `truth.json`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct TruthTarget {
    /// `[cols, rows]`.
    pub inner_corners: [usize; 2],
    /// `[cols + 1, rows + 1]`.
    pub squares: [usize; 2],
    /// Side of a square, mm.
    pub square_mm: f64,
    /// Reflectance of the white squares and the plate.
    pub albedo_white: f64,
    /// Reflectance of the black squares.
    pub albedo_black: f64,
    /// The corner order, in words.
    pub corner_order: String,
    /// Which squares are black, in words.
    pub black_squares: String,
    /// The target frame, in words.
    pub frame: String,
}

/// One view of `truth.json`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct TruthImage {
    /// The LED image, relative to the dataset folder.
    pub led_image: String,
    /// The laser image of a plane view.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub laser_image: Option<String>,
    /// Maps target into camera coordinates: 4 x 4, row-major, mm.
    pub camera_from_target: [[f64; 4]; 4],
    /// The plate's plane in the camera frame (plane views).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub plate_plane: Option<TruthPlane>,
    /// The inner corners in the image, px, in corner order.
    pub corners_px: Vec<[f64; 2]>,
}

/// A plane `normal . p = offset_mm`, sensor frame.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct TruthPlane {
    /// Unit normal, away from the camera.
    pub normal: [f64; 3],
    /// Distance from the camera centre, mm.
    pub offset_mm: f64,
}

/// The truth of a dataset: the true sensor, the target and every view's pose and corners.
pub fn calib_truth(truth: &SensorCalibration, board: &BoardTarget, views: &[BoardView]) -> CalibTruthFile {
    let file = truth.to_file();
    let [cols, rows] = board.inner_corners;
    let s = board.square_mm;
    let images = views
        .iter()
        .map(|view| {
            let m = view.camera_from_target.to_homogeneous();
            let plane = target_plane_in_camera(&view.camera_from_target);
            let image = TruthImage {
                led_image: format!("images/{}-led.png", view.id),
                laser_image: view.with_laser.then(|| format!("images/{}-laser.png", view.id)),
                camera_from_target: std::array::from_fn(|r| std::array::from_fn(|k| m[(r, k)])),
                plate_plane: view
                    .with_laser
                    .then(|| TruthPlane { normal: plane.normal.into_inner().into(), offset_mm: plane.offset_mm }),
                corners_px: true_corners_px(truth, board, view).iter().map(|p| [p.x, p.y]).collect(),
            };
            (view.id.clone(), image)
        })
        .collect();
    CalibTruthFile {
        what: "truth of a synthetic sensor calibration dataset (holesight synth::board): the camera and laser \
               sheets a calibration should recover, and the pose of the target in every image"
            .into(),
        conventions: "shared/spec/sensor-model.md: mm, camera optical frame (x right, y down, z forward), pixel \
                      (0,0) = centre of the top-left pixel, OpenCV [k1 k2 p1 p2 k3], laser plane n.p = d with d > 0"
            .into(),
        camera: file.camera,
        lasers: file.laser,
        target: TruthTarget {
            inner_corners: board.inner_corners,
            squares: [cols + 1, rows + 1],
            square_mm: s,
            albedo_white: WHITE_ALBEDO,
            albedo_black: BLACK_ALBEDO,
            corner_order: format!(
                "k = 0..{}, row-major: corner k at target ({s} * (k % {cols}), {s} * (k // {cols}), 0) mm \
                 (OpenCV object-point order for pattern size ({cols}, {rows}))",
                cols * rows - 1
            ),
            black_squares: format!(
                "square (i, j), i = 0..{cols} along x, j = 0..{rows} along y, spans x in [{s}(i-1), {s}i], \
                 y in [{s}(j-1), {s}j] mm; black where i + j is even"
            ),
            frame: format!(
                "origin at corner 0; x along the rows ({cols} corners), y along the columns ({rows} corners), \
                 z = x cross y, into the plate (away from the camera)"
            ),
        },
        images,
    }
}

/// Renders views into a calibration dataset in `dir` (`calib-dataset/1`): `dataset.json`,
/// `sensor-nominal.toml` (`nominal`, the design), `images/<id>-led.png` and, for plane views,
/// `images/<id>-laser.png` (8-bit), rendered with the `truth` sensor, and `truth.json`. The
/// dataset is named after the folder. View k is rendered with `options` and the noise seed
/// `options.seed * 1000 + k`.
///
/// # Errors
/// I/O errors; a calibration that TOML cannot write (non-finite numbers).
pub fn write_calib_dataset(
    dir: &Path,
    nominal: &SensorCalibration,
    truth: &SensorCalibration,
    board: &BoardTarget,
    views: &[BoardView],
    options: &RenderOptions,
) -> std::io::Result<()> {
    std::fs::create_dir_all(dir.join("images"))?;
    std::fs::write(dir.join("sensor-nominal.toml"), nominal.to_toml().map_err(std::io::Error::other)?)?;
    // One view at a time: each render is parallel inside, and holds some 200 MB.
    for (k, view) in views.iter().enumerate() {
        let options = RenderOptions { seed: options.seed.wrapping_mul(1000).wrapping_add(k as u64), ..options.clone() };
        let (led, laser) = render_board_view(truth, board, view, &options);
        std::fs::write(dir.join(format!("images/{}-led.png", view.id)), led.to_png_8bit())?;
        if let Some(laser) = laser {
            std::fs::write(dir.join(format!("images/{}-laser.png", view.id)), laser.to_png_8bit())?;
        }
    }
    let truth_file = calib_truth(truth, board, views);
    let dataset = CalibDataset {
        format: CALIB_DATASET_FORMAT.into(),
        name: dir.file_name().map_or_else(|| "synthetic-calib".into(), |n| n.to_string_lossy().into_owned()),
        nominal: "sensor-nominal.toml".into(),
        target: TargetSpec {
            kind: "checkerboard".into(),
            inner_corners: board.inner_corners,
            square_mm: board.square_mm,
        },
        views: views
            .iter()
            .map(|v| {
                let image = &truth_file.images[&v.id];
                CalibView {
                    id: v.id.clone(),
                    led_image: image.led_image.clone(),
                    laser_image: image.laser_image.clone(),
                    laser_surface_offset_mm: None,
                }
            })
            .collect(),
    };
    std::fs::write(dir.join("dataset.json"), pretty_json(&dataset)?)?;
    std::fs::write(dir.join("truth.json"), pretty_json(&truth_file)?)?;
    Ok(())
}

fn pretty_json<T: Serialize>(value: &T) -> std::io::Result<Vec<u8>> {
    let mut bytes = serde_json::to_vec_pretty(value).map_err(std::io::Error::other)?;
    bytes.push(b'\n');
    Ok(bytes)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vision::ImageRole;
    use nalgebra::{Matrix2, Vector2};

    /// How far the rendered saddle point of a corner may lie from its projection, px: the
    /// renderer's own sampling (8 x 8 jittered samples in edge pixels) moves a saddle by about
    /// 0.02 px rms.
    const SADDLE_TOL_PX: f64 = 0.08;
    /// The bound on the mean offset of the saddles from the corners, px (a convention error,
    /// such as a half-pixel shift, would show here).
    const SADDLE_BIAS_TOL_PX: f64 = 0.01;

    fn design() -> SensorCalibration {
        let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/calib/sensor.toml")).unwrap();
        SensorCalibration::from_toml(&text, "calib/sensor.toml").unwrap()
    }

    /// The design sensor at a fifth of the resolution (fast renders).
    fn small_design() -> SensorCalibration {
        let mut calib = design();
        let c = &mut calib.camera;
        (c.width, c.height, c.fx, c.fy, c.cx, c.cy) = (260, 206, c.fx / 5.0, c.fy / 5.0, 129.5, 102.5);
        calib
    }

    /// The saddle point of the image near `guess`: the point to which the image gradients
    /// around it are orthogonal (the refinement of OpenCV's cornerSubPix), on the image
    /// smoothed by a Gaussian of 1.5 px (so that the sharp edges are sampled without aliasing)
    /// with Gaussian weights of 4 px about the estimate.
    fn saddle_near(img: &Gray, guess: Point2<f64>) -> Point2<f64> {
        const HALF: i64 = 20;
        let (u0, v0) = (guess.x.round() as i64 - HALF, guess.y.round() as i64 - HALF);
        let n = (2 * HALF + 1) as usize;
        let kernel: Vec<f64> = (-5..=5_i64).map(|k| (-(k * k) as f64 / (2.0 * 1.5 * 1.5)).exp()).collect();
        let norm: f64 = kernel.iter().sum();
        let at = |u: i64, v: i64| f64::from(img.at(u as usize, v as usize));
        // Smoothed patch, rows then columns.
        let rows: Vec<f64> = (0..(n + 10) * n)
            .map(|i| {
                let (x, y) = ((i % n) as i64 + u0, (i / n) as i64 + v0 - 5);
                kernel.iter().enumerate().map(|(k, w)| w * at(x + k as i64 - 5, y)).sum::<f64>() / norm
            })
            .collect();
        let patch: Vec<f64> = (0..n * n)
            .map(|i| {
                let (x, y) = (i % n, i / n);
                kernel.iter().enumerate().map(|(k, w)| w * rows[(y + k) * n + x]).sum::<f64>() / norm
            })
            .collect();
        let mut c = guess;
        for _ in 0..10 {
            let (mut a, mut b) = (Matrix2::zeros(), Vector2::zeros());
            for y in 1..n - 1 {
                for x in 1..n - 1 {
                    let i = y * n + x;
                    let g = Vector2::new(0.5 * (patch[i + 1] - patch[i - 1]), 0.5 * (patch[i + n] - patch[i - n]));
                    let q = Vector2::new((x as i64 + u0) as f64, (y as i64 + v0) as f64);
                    let weight = (-(q - c.coords).norm_squared() / (2.0 * 4.0 * 4.0)).exp();
                    let ggt = g * g.transpose() * weight;
                    a += ggt;
                    b += ggt * q;
                }
            }
            c = Point2::from(a.try_inverse().expect("a corner has gradients in two directions") * b);
        }
        c
    }

    #[test]
    fn corners_project_onto_the_rendered_saddles_in_the_pattern_s_order() {
        let truth = perturbed_calibration(&design(), 5);
        let views = seeded_board_views(&truth, &BoardSetSpec::default(), 5);
        // A tilted view turned by about 90°: the corner order is not the image's reading order.
        let view = views.iter().find(|v| v.id == "target-06").unwrap();
        let board = BoardTarget::default();
        // Without noise, so that the saddles show the geometry (the render's own sampling and
        // blur included), not the noise.
        let options = RenderOptions { read_noise_dn: 0.0, gain_e_per_dn: 0.0, ..board_render_options(11) };
        let (led, laser) = render_board_view(&truth, &board, view, &options);
        assert!(laser.is_none());
        let corners = true_corners_px(&truth, &board, view);
        let s = board.square_mm;
        let [cols, _] = board.inner_corners;
        let mut errors = Vec::new();
        for (k, (corner, px)) in board.corners_in_target().iter().zip(&corners).enumerate() {
            // Square (i, j) holds the corner's +x, +y quadrant when i = k mod cols + 1 and
            // j = k div cols + 1: black when i + j is even, and the quadrants alternate.
            let plus_plus_black = (k % cols + k / cols) % 2 == 0;
            for (dx, dy, black) in [
                (0.3, 0.3, plus_plus_black),
                (-0.3, 0.3, !plus_plus_black),
                (-0.3, -0.3, plus_plus_black),
                (0.3, -0.3, !plus_plus_black),
            ] {
                let p = view.camera_from_target * (corner + Vector3::new(dx * s, dy * s, 0.0));
                let value = led.sample(truth.camera.project(&p).unwrap()).unwrap();
                assert!(
                    if black { value < 40.0 } else { value > 100.0 },
                    "corner {k}: quadrant ({dx}, {dy}) reads {value}, expected {}",
                    if black { "black" } else { "white" }
                );
            }
            let saddle = saddle_near(&led, *px);
            errors.push(saddle - px);
        }
        let worst = errors.iter().map(|e| e.norm()).fold(0.0, f64::max);
        let mean = errors.iter().sum::<Vector2<f64>>() / errors.len() as f64;
        let rms = (errors.iter().map(|e| e.norm_squared()).sum::<f64>() / errors.len() as f64).sqrt();
        assert!(worst < SADDLE_TOL_PX, "a rendered saddle lies {worst} px from its true corner (rms {rms})");
        assert!(mean.norm() < SADDLE_BIAS_TOL_PX, "the saddles are offset from the corners by {mean:?} px");
    }

    #[test]
    fn a_plane_view_shows_two_stripes_on_the_plain_plate() {
        let truth = perturbed_calibration(&design(), 6);
        let views = seeded_board_views(&truth, &BoardSetSpec { target_views: 0, ..BoardSetSpec::default() }, 6);
        let view = &views[0];
        assert!(view.with_laser && view.id == "plane-01");
        let board = BoardTarget::default();
        let (led, laser) = render_board_view(&truth, &board, view, &board_render_options(12));
        let laser = laser.unwrap();
        let cam = &truth.camera;
        // Each true laser line (its sheet cut by the target plane), sampled in the image.
        let plate = target_plane_in_camera(&view.camera_from_target);
        let lines: Vec<Vec<Point2<f64>>> = LaserId::BOTH
            .iter()
            .map(|&id| {
                let sheet = truth.laser(id);
                let (n1, n2) = (sheet.normal.into_inner(), plate.normal.into_inner());
                let u = n1.cross(&n2);
                let p0 = (n2.cross(&u) * sheet.offset_mm + u.cross(&n1) * plate.offset_mm) / u.norm_squared();
                (-6000..=6000)
                    .filter_map(|k| cam.project(&Point3::from(p0 + u.normalize() * (k as f64 * 0.01))))
                    .filter(|px| {
                        px.x >= 1.0 && px.y >= 1.0 && px.x <= cam.width as f64 - 2.0 && px.y <= cam.height as f64 - 2.0
                    })
                    .collect()
            })
            .collect();
        for (id, line) in LaserId::BOTH.iter().zip(&lines) {
            assert!(line.len() > 500, "laser {id}: line mostly outside the image");
            let dim = line.iter().filter(|px| laser.sample(**px).unwrap() < 40.0).count();
            assert!(dim * 100 < line.len(), "laser {id}: {dim} of {} points on the line are not lit", line.len());
        }
        // Away from the lines the laser image is the dark plain plate: no squares, no hole.
        let near_a_line = |q: Point2<f64>| lines.iter().flatten().any(|p| (p - q).norm() < 25.0);
        let (mut on_black, mut on_white) = (Vec::new(), Vec::new());
        for v in (0..cam.height as usize).step_by(9) {
            for u in (0..cam.width as usize).step_by(9) {
                let q = Point2::new(u as f64, v as f64);
                if near_a_line(q) {
                    continue;
                }
                let value = f64::from(laser.at(u, v));
                assert!(value < 20.0, "laser image reads {value} at {q}, away from both lines");
                match led.at(u, v) {
                    x if x < 30.0 => on_black.push(value),
                    x if x > 100.0 => on_white.push(value),
                    _ => {}
                }
            }
        }
        let mean = |x: &[f64]| x.iter().sum::<f64>() / x.len() as f64;
        assert!(on_black.len() > 1000 && on_white.len() > 1000, "the LED image shows the board");
        let (black, white) = (mean(&on_black), mean(&on_white));
        assert!((black - white).abs() < 0.5, "the pattern shows in the laser image: {black} vs {white}");
        assert!((4.0..8.0).contains(&white), "plate level in the laser image {white}");
    }

    #[test]
    fn perturbed_calibration_stays_within_its_bounds_and_is_seeded() {
        let design = design();
        for seed in 0..100 {
            let t = perturbed_calibration(&design, seed);
            assert_eq!(t, perturbed_calibration(&design, seed));
            let (c, d) = (&t.camera, &design.camera);
            assert_eq!(c.fx, c.fy);
            assert!((c.fx / d.fx - 1.0).abs() <= 0.002, "fx {}", c.fx);
            assert!((c.cx - d.cx).abs() <= 4.0 && (c.cy - d.cy).abs() <= 4.0);
            let [k1, k2, p1, p2, k3] = c.distortion;
            assert!((-0.06..=-0.02).contains(&k1) && k2.abs() <= 0.02, "{:?}", c.distortion);
            assert!(p1.abs() <= 3e-4 && p2.abs() <= 3e-4 && k3 == 0.0, "{:?}", c.distortion);
            assert_eq!((c.width, c.height), (d.width, d.height));
            for id in LaserId::BOTH {
                let (a, b) = (t.laser(id), design.laser(id));
                assert!((a.normal.norm() - 1.0).abs() < 1e-12);
                let angle_deg = a.angle_to(b).to_degrees();
                assert!((0.05 - 1e-9..=0.3 + 1e-9).contains(&angle_deg), "laser {id} turned {angle_deg}°");
                assert!(a.offset_mm > 0.0 && (a.offset_mm - b.offset_mm).abs() <= 0.3);
            }
            // The result is a calibration the file format accepts as it is.
            let back = SensorCalibration::from_toml(&t.to_toml().unwrap(), "truth").unwrap();
            assert_eq!(back.camera, t.camera);
        }
        assert_ne!(perturbed_calibration(&design, 1), perturbed_calibration(&design, 2));
    }

    #[test]
    fn seeded_views_are_good_and_reproducible() {
        let truth = perturbed_calibration(&design(), 3);
        let spec = BoardSetSpec::default();
        let views = seeded_board_views(&truth, &spec, 3);
        assert_eq!(views, seeded_board_views(&truth, &spec, 3));
        assert_eq!(views.len(), 12);
        assert_eq!(views.iter().filter(|v| v.with_laser).count(), 4);
        let board = spec.target();
        for view in &views {
            assert!(view_is_good(&truth, &board, &view.camera_from_target, view.with_laser), "{}", view.id);
            let tilt_deg = (view.camera_from_target.rotation * Vector3::z()).angle(&Vector3::z()).to_degrees();
            if view.id == "target-08" {
                assert!(tilt_deg < 1e-9, "the last target view is frontal");
            } else {
                assert!((15.0 - 1e-9..=35.0 + 1e-9).contains(&tilt_deg), "{}: tilt {tilt_deg}", view.id);
            }
        }
        // Corner 0 to corner 1 runs along the image's u in most views, along v in the two turned.
        let along_v = views
            .iter()
            .filter(|v| {
                let c = true_corners_px(&truth, &board, v);
                (c[1] - c[0]).y.abs() > (c[1] - c[0]).x.abs()
            })
            .map(|v| v.id.as_str())
            .collect::<Vec<_>>();
        assert_eq!(along_v, ["target-06", "target-07"]);
    }

    #[test]
    fn writes_a_calib_dataset_of_the_spec_s_layout() {
        let nominal = small_design();
        let truth = perturbed_calibration(&nominal, 9);
        let spec = BoardSetSpec { target_views: 1, plane_views: 1, ..BoardSetSpec::default() };
        let views = seeded_board_views(&truth, &spec, 9);
        assert_eq!(views.len(), 2);
        let dir = tempfile::tempdir().unwrap();
        let folder = dir.path().join("bench-synthetic");
        write_calib_dataset(&folder, &nominal, &truth, &spec.target(), &views, &board_render_options(4)).unwrap();
        // dataset.json, read as plain JSON with the spec's field names.
        let text = std::fs::read_to_string(folder.join("dataset.json")).unwrap();
        let json: serde_json::Value = serde_json::from_str(&text).unwrap();
        assert_eq!(json["format"], "calib-dataset/1");
        assert_eq!(json["name"], "bench-synthetic");
        assert_eq!(
            json["target"],
            serde_json::json!({"kind": "checkerboard", "inner_corners": [9, 7], "square_mm": 2.0})
        );
        let loaded = SensorCalibration::load(&folder.join(json["nominal"].as_str().unwrap())).unwrap();
        assert_eq!(loaded.camera, nominal.camera);
        let listed = json["views"].as_array().unwrap();
        assert_eq!(listed.len(), 2);
        assert_eq!(listed[0], serde_json::json!({"id": "target-01", "led_image": "images/target-01-led.png"}));
        assert_eq!(listed[1]["laser_image"], "images/plane-01-laser.png");
        for image in ["images/target-01-led.png", "images/plane-01-led.png", "images/plane-01-laser.png"] {
            let gray = Gray::decode(&std::fs::read(folder.join(image)).unwrap(), ImageRole::Led, 1 << 20).unwrap();
            assert_eq!((gray.width, gray.height, gray.full_scale), (260, 206, 255.0));
        }
        // truth.json holds the true sensor and every view's pose and corners.
        let truth_file: CalibTruthFile =
            serde_json::from_str(&std::fs::read_to_string(folder.join("truth.json")).unwrap()).unwrap();
        // (JSON keeps a number to within an ulp, so compare to a tolerance.)
        let close = |a: f64, b: f64| (a - b).abs() <= 1e-12 * b.abs().max(1.0);
        assert!(close(truth_file.camera.fx, truth.camera.fx) && close(truth_file.camera.cy, truth.camera.cy));
        assert!(truth_file.camera.distortion.iter().zip(truth.camera.distortion).all(|(a, b)| close(*a, b)));
        let normal = truth.lasers[1].normal.into_inner();
        assert!((Vector3::from(truth_file.lasers[1].normal) - normal).norm() < 1e-12);
        assert_eq!(truth_file.images.keys().collect::<Vec<_>>(), ["plane-01", "target-01"]);
        let plane = &truth_file.images["plane-01"];
        let corners = true_corners_px(&truth, &spec.target(), &views[1]);
        assert_eq!(plane.corners_px.len(), 63);
        assert!(plane.corners_px.iter().zip(&corners).all(|(a, b)| close(a[0], b.x) && close(a[1], b.y)));
        assert_eq!(plane.camera_from_target[3], [0.0, 0.0, 0.0, 1.0]);
        assert!(close(plane.camera_from_target[2][3], views[1].camera_from_target.translation.z));
        assert!(plane.plate_plane.is_some() && truth_file.images["target-01"].plate_plane.is_none());
    }

    /// The sample's files parse with these wire types: the same shape.
    #[test]
    fn the_sample_s_files_have_the_shape_written_here() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/datasets/sample-mitsuba/calib");
        if !dir.exists() {
            assert!(std::env::var_os("CI").is_none(), "{} is missing under CI", dir.display());
            eprintln!("SKIPPED: {} is absent", dir.display());
            return;
        }
        let dataset: CalibDataset =
            serde_json::from_str(&std::fs::read_to_string(dir.join("dataset.json")).unwrap()).unwrap();
        assert_eq!(dataset.format, CALIB_DATASET_FORMAT);
        let truth: CalibTruthFile =
            serde_json::from_str(&std::fs::read_to_string(dir.join("truth.json")).unwrap()).unwrap();
        assert_eq!(truth.images.len(), dataset.views.len());
        // Our corner order and projection reproduce the sample's corners from its poses.
        let board = BoardTarget { inner_corners: truth.target.inner_corners, square_mm: truth.target.square_mm };
        let c = &truth.camera;
        let camera = Camera::try_new(c.width, c.height, c.fx, c.fy, c.cx, c.cy, c.distortion).unwrap();
        let calib = SensorCalibration { camera, ..design() };
        for (id, image) in &truth.images {
            let m = nalgebra::Matrix4::from_fn(|r, k| image.camera_from_target[r][k]);
            let rotation = nalgebra::Rotation3::from_matrix(&m.fixed_view::<3, 3>(0, 0).into_owned());
            let camera_from_target = Isometry3::from_parts(
                Translation3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]),
                UnitQuaternion::from_rotation_matrix(&rotation),
            );
            let view = BoardView { id: id.clone(), camera_from_target, with_laser: image.laser_image.is_some() };
            for (ours, theirs) in true_corners_px(&calib, &board, &view).iter().zip(&image.corners_px) {
                assert!((ours - Point2::from(*theirs)).norm() < 1e-6, "{id}: {ours} vs {theirs:?}");
            }
        }
    }
}
