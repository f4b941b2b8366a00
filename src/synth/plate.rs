//! A renderer of captures of a plate with a through hole, as the sensor sees it.
//!
//! The scene, in the plate frame (origin at the centre of the hole's top rim, `z` out of
//! the material towards the sensor): a slab of thickness `t` (`-t <= z <= 0`) of finite
//! size, with straight cylindrical through holes, and behind it a dark background plane.
//! Each pixel's viewing ray comes from the calibration (undistorted normalised coordinates,
//! OpenCV model), so the image carries the calibration's distortion exactly.
//!
//! Radiometry, kept simple but physical: Lambertian surfaces; the LED is a ring of point
//! sources in the lens plane (`z = 0` of the sensor), irradiance `cos(i) / r^2`; each laser
//! is a sheet whose irradiance is Gaussian in the distance from its calibrated plane
//! (`exp(-2 d^2 / w^2)`, `w` the 1/e² half-thickness), spreading as `1 / r` along its fan,
//! from an emitter on the sheet in the lens plane; an optional Phong lobe makes specular
//! glints that clip. Shadows: light reaching a point must not cross the plate's material
//! (so the inner wall is lit only through the top opening, and the bottom rim casts light
//! and shade correctly). Pixels are integrated over their area: pixels where the material
//! changes, or where a stripe is, take 8 x 8 stratified samples. Then defocus (a Gaussian whose sigma
//! grows with the distance from the focus plane, per pixel), shot noise, read noise and
//! quantisation to 8 bits with clipping.
//!
//! The top face may carry a printed [`Checkerboard`] (a calibration target): its albedo then
//! varies over the face, and pixels where it changes (a square's edge, the board's border)
//! are area-sampled like the hole's edges. A scene with `diameter_mm = 0` and no other holes
//! is a plain plate. An optional `cos^p` vignetting of the lens darkens the image corners.
//!
//! The top face may carry the finish of real sheet metal ([`SurfaceFinish`]: laser speckle, a
//! mottled coating, scratches, oil droplets with glints, a dark oil film); pixels where a
//! scratch, a droplet or the film begins, and every pixel of a droplet, are area-sampled.

use super::surface::{ON_DROPLET, SurfaceFinish};
use crate::calib::{LaserId, SensorCalibration};
use crate::geometry::Camera;
use crate::numeric::rng::SplitMix64;
use crate::vision::Gray;
use nalgebra::{Isometry3, Point2, Point3, Translation3, Unit, UnitQuaternion, Vector2, Vector3};
use rayon::prelude::*;
use std::sync::{Arc, Mutex};

/// A hole in the plate, in the plate frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlateHole {
    /// Centre in the plate's top face, mm (plate frame x, y).
    pub center_mm: [f64; 2],
    /// Diameter, mm.
    pub diameter_mm: f64,
}

/// A checkerboard printed on the plate's top face: the calibration target of
/// `shared/spec/calib-dataset.md`.
///
/// The target frame (the spec's) has its origin at inner corner 0, x along a row of `cols`
/// corners, y along a column of `rows` corners and z into the plate; on the plate it lies at
/// `origin_mm` (plate frame x, y) with its x along the plate's x and its y and z along the
/// plate's -y and -z (the plate's z points out of the material): see
/// [`Checkerboard::plate_from_target`]. Square `(i, j)`, `i = 0..=cols`, `j = 0..=rows`,
/// spans target x in `[s (i - 1), s i]` and y in `[s (j - 1), s j]`, and is black where
/// `i + j` is even (so the square in the +x, +y quadrant of corner 0 is black). Outside the
/// board the plate has the scene's own albedo.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Checkerboard {
    /// Inner corners `[cols, rows]`.
    pub inner_corners: [usize; 2],
    /// Side of a square, mm.
    pub square_mm: f64,
    /// Inner corner 0 on the top face, plate frame x, y, mm.
    pub origin_mm: [f64; 2],
    /// Diffuse reflectance of the black squares.
    pub black_albedo: f64,
    /// Diffuse reflectance of the white squares.
    pub white_albedo: f64,
}

impl Checkerboard {
    /// Maps target coordinates into plate coordinates (a half turn about x, then the shift to
    /// `origin_mm`).
    pub fn plate_from_target(&self) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(self.origin_mm[0], self.origin_mm[1], 0.0),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
        )
    }

    /// Whether the square at plate `(x, y)` of the top face is black; `None` off the board.
    pub fn is_black_at(&self, x: f64, y: f64) -> Option<bool> {
        let (tx, ty) = (x - self.origin_mm[0], self.origin_mm[1] - y);
        let i = (tx / self.square_mm).floor() + 1.0;
        let j = (ty / self.square_mm).floor() + 1.0;
        let [cols, rows] = self.inner_corners;
        if !(i >= 0.0 && j >= 0.0 && i <= cols as f64 && j <= rows as f64) {
            return None;
        }
        Some((i + j).rem_euclid(2.0) == 0.0)
    }
}

/// The scene: where the plate is and what it looks like.
#[derive(Debug, Clone, PartialEq)]
pub struct PlateScene {
    /// Maps plate coordinates into sensor coordinates; the plate origin is the centre of the
    /// measured hole's top rim.
    pub sensor_from_plate: Isometry3<f64>,
    /// Diameter of the measured hole, mm (0: no hole).
    pub diameter_mm: f64,
    /// Plate thickness, mm.
    pub thickness_mm: f64,
    /// Other holes in the plate.
    pub other_holes: Vec<PlateHole>,
    /// Centre of the plate in its own frame, mm (the measured hole need not be central).
    pub plate_center_mm: [f64; 2],
    /// Half the side of the square plate, mm.
    pub plate_half_size_mm: f64,
    /// Depth of the background plane in the sensor frame, mm.
    pub background_z_mm: f64,
    /// Diffuse reflectance of the background.
    pub background_albedo: f64,
    /// Diffuse reflectance of the plate.
    pub albedo: f64,
    /// A checkerboard printed on the top face (none by default).
    pub pattern: Option<Checkerboard>,
    /// The finish of the top face (none by default: clean plastic).
    pub finish: Option<SurfaceFinish>,
}

impl PlateScene {
    /// A plate whose hole's top rim is centred at `center_in_sensor` with the given normal
    /// (towards the sensor); the plate's x axis is the sensor x projected into the plate.
    pub fn new(
        center_in_sensor: Point3<f64>,
        normal_in_sensor: Unit<Vector3<f64>>,
        diameter_mm: f64,
        thickness_mm: f64,
    ) -> Self {
        let z = normal_in_sensor.into_inner();
        let mut x = Vector3::x() - z * z.dot(&Vector3::x());
        if x.norm() < 1e-6 {
            x = Vector3::y() - z * z.dot(&Vector3::y());
        }
        let x = x.normalize();
        let y = z.cross(&x);
        let rotation = UnitQuaternion::from_basis_unchecked(&[x, y, z]);
        Self {
            sensor_from_plate: Isometry3::from_parts(Translation3::from(center_in_sensor.coords), rotation),
            diameter_mm,
            thickness_mm,
            other_holes: Vec::new(),
            plate_center_mm: [0.0, 0.0],
            plate_half_size_mm: 40.0,
            background_z_mm: 600.0,
            background_albedo: 0.03,
            albedo: 0.5,
            pattern: None,
            finish: None,
        }
    }

    /// The measured hole's centre in the sensor frame, mm.
    pub fn center_in_sensor(&self) -> Point3<f64> {
        Point3::from(self.sensor_from_plate.translation.vector)
    }

    /// The measured hole's normal in the sensor frame (towards the sensor).
    pub fn normal_in_sensor(&self) -> Unit<Vector3<f64>> {
        Unit::new_normalize(self.sensor_from_plate.rotation * Vector3::z())
    }

    /// A printed pattern on a plate without holes (nothing casts a shadow on the top face).
    fn is_printed_and_plain(&self) -> bool {
        self.pattern.is_some() && self.holes().all(|h| h.diameter_mm <= 0.0)
    }

    fn holes(&self) -> impl Iterator<Item = PlateHole> + '_ {
        std::iter::once(PlateHole { center_mm: [0.0, 0.0], diameter_mm: self.diameter_mm })
            .chain(self.other_holes.iter().copied())
    }

    fn in_plate(&self, x: f64, y: f64) -> bool {
        (x - self.plate_center_mm[0]).abs() <= self.plate_half_size_mm
            && (y - self.plate_center_mm[1]).abs() <= self.plate_half_size_mm
    }

    fn hole_at(&self, x: f64, y: f64) -> Option<PlateHole> {
        self.holes()
            .find(|h| (x - h.center_mm[0]).powi(2) + (y - h.center_mm[1]).powi(2) < (h.diameter_mm / 2.0).powi(2))
    }

    /// Diffuse reflectance of a hit on the plate's top face.
    fn top_albedo(&self, point: &Point3<f64>) -> f64 {
        let printed = match self.pattern.and_then(|p| p.is_black_at(point.x, point.y)) {
            None => self.albedo,
            Some(true) => self.pattern.map_or(self.albedo, |p| p.black_albedo),
            Some(false) => self.pattern.map_or(self.albedo, |p| p.white_albedo),
        };
        self.finish.as_ref().map_or(printed, |f| printed * f.albedo_factor(point.x, point.y))
    }

    /// What the top face shows at a hit, for finding pixels where it changes: 0 for the plain
    /// plate (and for everything that is not the top face), 1 for a black square, 2 for a
    /// white one, with the bits of the finish's sharp features ([`SurfaceFinish::tone`]).
    fn tone(&self, hit: &Hit) -> u8 {
        if hit.material != Material::Surface {
            return 0;
        }
        let printed = match self.pattern.and_then(|p| p.is_black_at(hit.point.x, hit.point.y)) {
            None => 0,
            Some(true) => 1,
            Some(false) => 2,
        };
        printed | self.finish.as_ref().map_or(0, |f| f.tone(hit.point.x, hit.point.y))
    }

    /// Material at (x, y) of a face of the slab.
    fn solid_at(&self, x: f64, y: f64) -> bool {
        self.in_plate(x, y) && self.hole_at(x, y).is_none()
    }

    /// True when the segment from `a` to `b` (plate frame) crosses plate material.
    fn blocked(&self, a: &Point3<f64>, b: &Point3<f64>) -> bool {
        let t = self.thickness_mm;
        for face in [0.0, -t] {
            // A point on a face does not shadow itself: crossings within a nanometre of
            // the ends are not crossings.
            let (za, zb) = (a.z - face, b.z - face);
            if za * zb < 0.0 && za.abs() > 1e-6 && zb.abs() > 1e-6 {
                let s = za / (za - zb);
                let q = a + (b - a) * s;
                if self.solid_at(q.x, q.y) {
                    return true;
                }
            }
        }
        false
    }
}

/// How the sensor and its lights behave.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderOptions {
    /// Stripe peak on a frontal plate at 100 mm, grey levels.
    pub laser_peak_dn: f64,
    /// 1/e² half-thickness of the laser sheets, mm.
    pub laser_half_thickness_mm: f64,
    /// Which lasers are on, by [`LaserId::index`].
    pub lasers_on: [bool; 2],
    /// Strength of the specular glint of the lasers (0: none), in peaks.
    pub glint: f64,
    /// Phong exponent of the glint.
    pub glint_shininess: f64,
    /// Ambient level of the lit plate in the laser image, grey levels.
    pub ambient_dn: f64,
    /// LED level of a frontal plate at the focus distance, grey levels.
    pub led_level_dn: f64,
    /// Radius of the LED ring in the lens plane, mm.
    pub led_ring_radius_mm: f64,
    /// Read noise sigma, grey levels.
    pub read_noise_dn: f64,
    /// Conversion gain, electrons per grey level (shot noise); 0 disables shot noise.
    pub gain_e_per_dn: f64,
    /// Depth in focus, mm.
    pub focus_z_mm: f64,
    /// Defocus sigma at the focus plane, px.
    pub blur_sigma_px: f64,
    /// Growth of the defocus sigma with the distance from the focus plane, px per mm.
    pub blur_px_per_mm: f64,
    /// Noise seed.
    pub seed: u64,
    /// Shift of the plate between the laser and the LED shot, mm in the sensor frame (a
    /// robot that moved).
    pub led_shift_mm: [f64; 3],
    /// Vignetting of the lens: the image is darkened by `cos^p` of the angle between a pixel's
    /// ray and the optical axis (0: none; 4 is the natural falloff of a thin lens).
    pub vignetting_cos_power: f64,
    /// Area-sample the first and last row and column as the renderer always has: their ray
    /// Jacobian takes the neighbour across the image border from the next or previous row
    /// (or pixel 0), which spreads their samples far beyond the pixel, so an edge or stripe
    /// pixel there comes out wrong (a laser line fades in its last column). On by default so
    /// that the images of existing scenes, and the tests built on them, stay byte-identical;
    /// `false` samples the border pixels over their own area (one-sided differences).
    pub legacy_border_sampling: bool,
}

impl Default for RenderOptions {
    fn default() -> Self {
        Self {
            laser_peak_dn: 230.0,
            laser_half_thickness_mm: 0.075,
            lasers_on: [true, true],
            glint: 0.0,
            glint_shininess: 200.0,
            ambient_dn: 5.0,
            led_level_dn: 140.0,
            led_ring_radius_mm: 16.0,
            read_noise_dn: 2.0,
            gain_e_per_dn: 32.0,
            focus_z_mm: 100.0,
            blur_sigma_px: 0.4,
            blur_px_per_mm: 0.03,
            seed: 1,
            led_shift_mm: [0.0; 3],
            vignetting_cos_power: 0.0,
            legacy_border_sampling: true,
        }
    }
}

/// A rendered capture.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderedCapture {
    /// The laser image.
    pub laser: Gray,
    /// The LED image.
    pub led: Gray,
}

#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Material {
    Surface,
    Wall,
    Background,
}

/// What a viewing ray sees.
struct Hit {
    material: Material,
    /// Point in the plate frame.
    point: Point3<f64>,
    /// Surface normal in the plate frame.
    normal: Vector3<f64>,
}

struct Lights {
    /// LED sources in the plate frame.
    leds: Vec<Point3<f64>>,
    /// The lasers, in the plate frame.
    lasers: Vec<Laser>,
    /// The camera centre in the plate frame.
    camera: Point3<f64>,
    led_norm: f64,
}

struct Laser {
    emitter: Point3<f64>,
    sheet_normal: Vector3<f64>,
    sheet_offset_mm: f64,
    /// `cos(i) / r` on a frontal plate where the sheet crosses the optical axis.
    reference: f64,
}

fn trace(scene: &PlateScene, plate_from_sensor: &Isometry3<f64>, ray_in_sensor: &Vector3<f64>) -> Hit {
    let origin = plate_from_sensor * Point3::origin();
    let dir = plate_from_sensor * ray_in_sensor;
    let background = || {
        let t = scene.background_z_mm / ray_in_sensor.z;
        let p_sensor = Point3::from(ray_in_sensor * t);
        Hit {
            material: Material::Background,
            point: plate_from_sensor * p_sensor,
            normal: plate_from_sensor * -Vector3::z(),
        }
    };
    if dir.z >= 0.0 {
        return background();
    }
    let t0 = -origin.z / dir.z;
    let p0 = origin + dir * t0;
    if !scene.in_plate(p0.x, p0.y) {
        return background();
    }
    let Some(hole) = scene.hole_at(p0.x, p0.y) else {
        return Hit { material: Material::Surface, point: p0, normal: Vector3::z() };
    };
    // Inside the hole: where does the ray leave the cylinder?
    let c = Vector2::new(hole.center_mm[0], hole.center_mm[1]);
    let r = hole.diameter_mm / 2.0;
    let (o2, d2) = (Vector2::new(origin.x, origin.y) - c, Vector2::new(dir.x, dir.y));
    let a = d2.norm_squared();
    let t_exit = if a > 1e-18 {
        let b = 2.0 * o2.dot(&d2);
        let cc = o2.norm_squared() - r * r;
        let disc = (b * b - 4.0 * a * cc).max(0.0);
        (-b + disc.sqrt()) / (2.0 * a)
    } else {
        f64::INFINITY
    };
    let p_exit = origin + dir * t_exit;
    if p_exit.z >= -scene.thickness_mm {
        let radial = Vector2::new(p_exit.x, p_exit.y) - c;
        let normal = -Vector3::new(radial.x, radial.y, 0.0).normalize();
        return Hit { material: Material::Wall, point: p_exit, normal };
    }
    background()
}

impl Lights {
    fn new(
        calib: &SensorCalibration,
        scene: &PlateScene,
        options: &RenderOptions,
        plate_from_sensor: &Isometry3<f64>,
    ) -> Self {
        let n_leds = 24;
        let leds = (0..n_leds)
            .map(|k| {
                let a = std::f64::consts::TAU * k as f64 / n_leds as f64;
                plate_from_sensor
                    * Point3::new(options.led_ring_radius_mm * a.cos(), options.led_ring_radius_mm * a.sin(), 0.0)
            })
            .collect::<Vec<_>>();
        // Irradiance of a frontal plate in focus on the axis, for normalisation (the LED is
        // set for the working distance).
        let led_norm = (0..n_leds)
            .map(|k| {
                let a = std::f64::consts::TAU * k as f64 / n_leds as f64;
                let l = Vector3::new(0.0, 0.0, options.focus_z_mm)
                    - Vector3::new(options.led_ring_radius_mm * a.cos(), options.led_ring_radius_mm * a.sin(), 0.0);
                (l.z / l.norm()) / l.norm_squared()
            })
            .sum::<f64>();
        let mut lasers = Vec::new();
        // Plane n . p_s = d in the sensor frame; with p_s = R p_p + t (sensor_from_plate):
        // (R^T n) . p_p = d - n . t.
        let t = scene.sensor_from_plate.translation.vector;
        for id in LaserId::BOTH {
            let plane = calib.laser(id);
            let n = plane.normal.into_inner();
            // The emitter: the point of the sheet in the lens plane nearest the optical axis.
            let lateral = n.x * n.x + n.y * n.y;
            let emitter = Point3::new(plane.offset_mm * n.x / lateral, plane.offset_mm * n.y / lateral, 0.0);
            // Irradiance factor on a frontal plate where the sheet crosses the optical axis.
            let reference = Vector3::new(0.0, 0.0, plane.offset_mm / n.z) - emitter.coords;
            let reference = (reference.z / reference.norm()) / reference.norm();
            lasers.push(Laser {
                emitter: plate_from_sensor * emitter,
                sheet_normal: plate_from_sensor * n,
                sheet_offset_mm: plane.offset_mm - n.dot(&t),
                reference,
            });
        }
        Self { leds, lasers, camera: plate_from_sensor * Point3::origin(), led_norm }
    }
}

/// Radiance (grey levels) of a hit in the laser image (`laser_image`) or the LED image.
fn shade(scene: &PlateScene, options: &RenderOptions, lights: &Lights, hit: &Hit, laser_image: bool) -> f64 {
    let albedo = match hit.material {
        Material::Background => scene.background_albedo,
        Material::Surface => scene.top_albedo(&hit.point),
        Material::Wall => scene.albedo,
    } / 0.5;
    if laser_image {
        shade_laser(scene, options, lights, hit, albedo)
    } else {
        shade_led(scene, options, lights, hit, albedo)
    }
}

fn shade_led(scene: &PlateScene, options: &RenderOptions, lights: &Lights, hit: &Hit, albedo: f64) -> f64 {
    let (p, n) = (hit.point, hit.normal);
    let mut led = 0.0;
    for source in &lights.leds {
        let l = source - p;
        let cos_i = n.dot(&l) / l.norm();
        if cos_i > 0.0 && !scene.blocked(&p, source) {
            led += cos_i / l.norm_squared();
        }
    }
    let diffuse = options.led_level_dn * albedo * led / lights.led_norm;
    diffuse + droplet_glint(scene, lights, hit, &lights.leds) * options.led_level_dn
}

/// The glint of an oil droplet under a hit of the top face, lit by point sources: the sum of
/// their Phong lobes about the droplet's normal, in the finish's glint strength (0 where no
/// droplet is).
fn droplet_glint(scene: &PlateScene, lights: &Lights, hit: &Hit, sources: &[Point3<f64>]) -> f64 {
    let Some(finish) = scene.finish.as_ref().filter(|_| hit.material == Material::Surface) else {
        return 0.0;
    };
    let Some(normal) = finish.droplet_at(hit.point.x, hit.point.y) else {
        return 0.0;
    };
    let view = (lights.camera - hit.point).normalize();
    let lobe = |source: &Point3<f64>| {
        let half = ((source - hit.point).normalize() + view).normalize();
        normal.dot(&half).max(0.0).powf(finish.droplet_shininess)
    };
    finish.droplet_glint * sources.iter().map(lobe).sum::<f64>()
}

fn shade_laser(scene: &PlateScene, options: &RenderOptions, lights: &Lights, hit: &Hit, albedo: f64) -> f64 {
    let (p, n) = (hit.point, hit.normal);
    let view = (lights.camera - p).normalize();
    let mut laser = if hit.material == Material::Surface { options.ambient_dn * albedo } else { 0.0 };
    let w = options.laser_half_thickness_mm;
    for (k, laser_light) in lights.lasers.iter().enumerate() {
        if !options.lasers_on[k] {
            continue;
        }
        let emitter = &laser_light.emitter;
        let d = laser_light.sheet_normal.dot(&p.coords) - laser_light.sheet_offset_mm;
        if d.abs() > 3.0 * w {
            continue;
        }
        let l = emitter - p;
        let dist = l.norm();
        let l = l / dist;
        let cos_i = n.dot(&l);
        if cos_i <= 0.0 || scene.blocked(&p, emitter) {
            continue;
        }
        let profile = (-2.0 * d * d / (w * w)).exp();
        let lit = scene
            .finish
            .as_ref()
            .and_then(|f| speckled_profile(f, k, hit, d, &laser_light.sheet_normal, w))
            .unwrap_or(profile);
        let mut value = options.laser_peak_dn * albedo * lit * (cos_i / dist) / laser_light.reference;
        if options.glint > 0.0 {
            let h = (l + view).normalize();
            value += options.laser_peak_dn * options.glint * profile * n.dot(&h).max(0.0).powf(options.glint_shininess);
        }
        value += options.laser_peak_dn * profile * droplet_glint(scene, lights, hit, std::slice::from_ref(emitter));
        laser += value;
    }
    laser
}

/// The speckled profile of laser `k`'s sheet at a hit ([`SurfaceFinish::speckled_profile`]):
/// over the top face's own coordinates, over the inner wall's unrolled surface (arc length
/// about the plate's z axis, depth). `d` is the hit's distance from the sheet; `None` for the background (unspeckled).
fn speckled_profile(
    finish: &SurfaceFinish,
    k: usize,
    hit: &Hit,
    d: f64,
    sheet_normal: &Vector3<f64>,
    w: f64,
) -> Option<f64> {
    let p = hit.point;
    match hit.material {
        Material::Surface => Some(finish.speckled_profile(k, (p.x, p.y), d, [sheet_normal.x, sheet_normal.y], w)),
        Material::Wall => {
            let (radius, angle) = (p.x.hypot(p.y), p.y.atan2(p.x));
            let tangent = Vector3::new(-angle.sin(), angle.cos(), 0.0);
            Some(finish.speckled_profile(k, (angle * radius, p.z), d, [sheet_normal.dot(&tangent), sheet_normal.z], w))
        }
        Material::Background => None,
    }
}

/// Renders the laser and LED images of a scene.
pub fn render(calib: &SensorCalibration, scene: &PlateScene, options: &RenderOptions) -> RenderedCapture {
    let cam = &calib.camera;
    let (w, h) = (cam.width as usize, cam.height as usize);
    let shifted = |shift: [f64; 3]| {
        let mut s = scene.clone();
        s.sensor_from_plate.translation.vector += Vector3::from(shift);
        s
    };
    let scene_led = shifted(options.led_shift_mm);
    let rays = pixel_rays(calib);
    let (laser, depth_l) = render_one(calib, scene, options, &rays, true);
    let (led, depth_e) = render_one(calib, &scene_led, options, &rays, false);
    let mut rng = SplitMix64::new(options.seed);
    let laser = finish(laser, &depth_l, w, h, options, &mut rng);
    let led = finish(led, &depth_e, w, h, options, &mut rng);
    RenderedCapture { laser, led }
}

/// Renders only the laser image of a scene: the same image as [`render`]'s `laser`.
pub fn render_laser(calib: &SensorCalibration, scene: &PlateScene, options: &RenderOptions) -> Gray {
    let cam = &calib.camera;
    let (w, h) = (cam.width as usize, cam.height as usize);
    let rays = pixel_rays(calib);
    let (laser, depth) = render_one(calib, scene, options, &rays, true);
    finish(laser, &depth, w, h, options, &mut SplitMix64::new(options.seed))
}

/// Renders only the LED image of a scene: the same image as [`render`]'s `led` (its noise
/// continues the random stream after the laser image's, as in [`render`]).
pub fn render_led(calib: &SensorCalibration, scene: &PlateScene, options: &RenderOptions) -> Gray {
    let cam = &calib.camera;
    let (w, h) = (cam.width as usize, cam.height as usize);
    let mut scene_led = scene.clone();
    scene_led.sensor_from_plate.translation.vector += Vector3::from(options.led_shift_mm);
    let rays = pixel_rays(calib);
    let (led, depth) = render_one(calib, &scene_led, options, &rays, false);
    let mut rng = SplitMix64::new(options.seed);
    // The laser image's noise draws, skipped: one normal per pixel for the shot noise (when
    // on) and one for the read noise, as in `finish`.
    let draws = w * h * if options.gain_e_per_dn > 0.0 { 2 } else { 1 };
    for _ in 0..draws {
        rng.normal();
    }
    finish(led, &depth, w, h, options, &mut rng)
}

/// Rays of pixel centres, row by row, in the sensor frame (`(x', y', 1)`). The rays of the
/// last few cameras are kept: a calibration set renders a dozen views through one camera,
/// and undistorting every pixel costs as much as shading it.
fn pixel_rays(calib: &SensorCalibration) -> Arc<Vec<Vector3<f64>>> {
    type Rays = Arc<Vec<Vector3<f64>>>;
    static CACHE: Mutex<Vec<(Camera, Rays)>> = Mutex::new(Vec::new());
    let cam = &calib.camera;
    if let Some((_, rays)) = CACHE.lock().unwrap_or_else(|e| e.into_inner()).iter().find(|(c, _)| c == cam) {
        return Arc::clone(rays);
    }
    let (w, h) = (cam.width as usize, cam.height as usize);
    let rays: Arc<Vec<Vector3<f64>>> = Arc::new(
        (0..w * h)
            .into_par_iter()
            .map(|i| {
                let px = Point2::new((i % w) as f64, (i / w) as f64);
                cam.ray_in_sensor(px).unwrap_or_else(|| Vector3::new(0.0, 0.0, 1.0))
            })
            .collect(),
    );
    let mut cache = CACHE.lock().unwrap_or_else(|e| e.into_inner());
    if cache.len() >= 2 {
        cache.remove(0);
    }
    cache.push((cam.clone(), Arc::clone(&rays)));
    rays
}

/// Samples per pixel side where the material changes or a stripe is.
const SUB: usize = 8;

/// Integrates one image over the pixel areas; returns radiance and depth per pixel.
fn render_one(
    calib: &SensorCalibration,
    scene: &PlateScene,
    options: &RenderOptions,
    rays: &[Vector3<f64>],
    laser_image: bool,
) -> (Vec<f64>, Vec<f64>) {
    let cam = &calib.camera;
    let (w, h) = (cam.width as usize, cam.height as usize);
    let plate_from_sensor = scene.sensor_from_plate.inverse();
    let lights = Lights::new(calib, scene, options, &plate_from_sensor);
    // First pass: centre samples, materials.
    // The defocus of a pixel follows the depth of the plate's top plane along its ray, also
    // where the ray passes through a hole: a rim is blurred by the rim's depth, not by the
    // depth of what is seen through the hole (which would blur the two sides of the edge
    // differently and shift it).
    let plane_depth = |ray: &Vector3<f64>| {
        let origin = plate_from_sensor * Point3::origin();
        let dir = plate_from_sensor * ray;
        if dir.z.abs() < 1e-12 {
            options.focus_z_mm
        } else {
            (ray * (-origin.z / dir.z)).z.clamp(1.0, options.focus_z_mm * 3.0)
        }
    };
    // Per pixel centre: material, tone of the printed pattern, radiance, depth. On a printed
    // plate without holes the LED image's irradiance is smooth: it is shaded on a grid of
    // every GRID-th pixel and interpolated, and only the print is looked up per pixel.
    let irradiance = (!laser_image && scene.is_printed_and_plain())
        .then(|| IrradianceGrid::new(scene, options, &lights, &plate_from_sensor, rays, w, h));
    let centre: Vec<(Material, u8, f64, f64)> = rays
        .par_iter()
        .enumerate()
        .map(|(i, ray)| {
            let hit = trace(scene, &plate_from_sensor, ray);
            let value = match &irradiance {
                Some(grid) if hit.material == Material::Surface => grid.at(i % w, i / w) * scene.top_albedo(&hit.point),
                _ => shade(scene, options, &lights, &hit, laser_image),
            };
            (hit.material, scene.tone(&hit), value, plane_depth(ray))
        })
        .collect();
    let stripe_level = 0.002 * options.laser_peak_dn;
    let values: Vec<f64> = (0..w * h)
        .into_par_iter()
        .map(|i| {
            let (u, v) = (i % w, i / w);
            let (material, tone, value, _) = centre[i];
            let mut edge = (laser_image && value > options.ambient_dn * 2.0 + stripe_level) || tone & ON_DROPLET != 0;
            if !edge {
                'n: for dv in -1i64..=1 {
                    for du in -1i64..=1 {
                        let (nu, nv) = (u as i64 + du, v as i64 + dv);
                        if nu < 0 || nv < 0 || nu >= w as i64 || nv >= h as i64 {
                            continue;
                        }
                        let j = nv as usize * w + nu as usize;
                        if centre[j].0 != material
                            || centre[j].1 != tone
                            || (laser_image && centre[j].2 > options.ambient_dn * 2.0 + stripe_level)
                        {
                            edge = true;
                            break 'n;
                        }
                    }
                }
            }
            if !edge {
                return value;
            }
            area_sample(
                &Pixel { scene, options, lights: &lights, plate_from_sensor: &plate_from_sensor, rays, w, laser_image },
                i,
            )
        })
        .collect();
    let values = vignetted(values, rays, options.vignetting_cos_power);
    (values, centre.into_iter().map(|c| c.3).collect())
}

/// Applies the lens's `cos^p` falloff (`p = 0`: the values unchanged).
fn vignetted(mut values: Vec<f64>, rays: &[Vector3<f64>], power: f64) -> Vec<f64> {
    if power != 0.0 {
        // A ray (x', y', 1) makes an angle with cosine 1 / |ray| with the optical axis.
        values.par_iter_mut().zip(rays.par_iter()).for_each(|(v, ray)| *v *= ray.norm().powf(-power));
    }
    values
}

/// Spacing of the irradiance grid, px.
const GRID: usize = 8;

/// The LED irradiance of the top face (radiance over albedo) at every `GRID`-th pixel,
/// bilinearly interpolated in between.
struct IrradianceGrid {
    nodes_u: usize,
    values: Vec<f64>,
}

impl IrradianceGrid {
    fn new(
        scene: &PlateScene,
        options: &RenderOptions,
        lights: &Lights,
        plate_from_sensor: &Isometry3<f64>,
        rays: &[Vector3<f64>],
        w: usize,
        h: usize,
    ) -> Self {
        let (nodes_u, nodes_v) = ((w - 1).div_ceil(GRID) + 1, (h - 1).div_ceil(GRID) + 1);
        let values = (0..nodes_u * nodes_v)
            .into_par_iter()
            .map(|k| {
                let (u, v) = (((k % nodes_u) * GRID).min(w - 1), ((k / nodes_u) * GRID).min(h - 1));
                // A node off the plate: the irradiance of the top face's plane there.
                let mut hit = trace(scene, plate_from_sensor, &rays[v * w + u]);
                if hit.material != Material::Surface {
                    let origin = plate_from_sensor * Point3::origin();
                    let dir = plate_from_sensor * rays[v * w + u];
                    hit = Hit {
                        material: Material::Surface,
                        point: origin + dir * (-origin.z / dir.z),
                        normal: Vector3::z(),
                    };
                }
                shade(scene, options, lights, &hit, false) / scene.top_albedo(&hit.point)
            })
            .collect();
        Self { nodes_u, values }
    }

    fn at(&self, u: usize, v: usize) -> f64 {
        let (gu, gv) = (u / GRID, v / GRID);
        let (fu, fv) = ((u % GRID) as f64 / GRID as f64, (v % GRID) as f64 / GRID as f64);
        let node = |a: usize, b: usize| self.values[(gv + b) * self.nodes_u + gu + a];
        let top = node(0, 0) * (1.0 - fu) + if fu > 0.0 { node(1, 0) * fu } else { 0.0 };
        if fv == 0.0 {
            return top;
        }
        let bottom = node(0, 1) * (1.0 - fu) + if fu > 0.0 { node(1, 1) * fu } else { 0.0 };
        top * (1.0 - fv) + bottom * fv
    }
}

/// What sampling one pixel's area needs.
struct Pixel<'a> {
    scene: &'a PlateScene,
    options: &'a RenderOptions,
    lights: &'a Lights,
    plate_from_sensor: &'a Isometry3<f64>,
    rays: &'a [Vector3<f64>],
    w: usize,
    laser_image: bool,
}

/// Stratified, jittered samples over the pixel square (8 x 8), so that the area integral is
/// unbiased whatever the edge's phase; rays from the local Jacobian of the ray field (central
/// differences; one-sided in the border rows and columns unless
/// [`RenderOptions::legacy_border_sampling`]).
fn area_sample(p: &Pixel<'_>, i: usize) -> f64 {
    let (rays, w) = (p.rays, p.w);
    let n = rays.len();
    let ray = rays[i];
    let (du_ray, dv_ray) = if p.options.legacy_border_sampling {
        (
            0.5 * (rays[(i + 1).min(n - 1)] - rays[i.saturating_sub(1)]),
            0.5 * (rays[(i + w).min(n - 1)] - rays[i.saturating_sub(w)]),
        )
    } else {
        let (u, v, h) = (i % w, i / w, n / w);
        let along = |before: Option<usize>, after: Option<usize>| match (before, after) {
            (Some(b), Some(a)) => 0.5 * (rays[a] - rays[b]),
            (None, Some(a)) => rays[a] - ray,
            (Some(b), None) => ray - rays[b],
            (None, None) => Vector3::zeros(),
        };
        (
            along((u > 0).then(|| i - 1), (u + 1 < w).then_some(i + 1)),
            along((v > 0).then(|| i - w), (v + 1 < h).then_some(i + w)),
        )
    };
    // A printed pattern on a plate without holes, in the LED image: the light falling on the
    // plate is smooth across a pixel's footprint (some 20 µm), only the print changes, so the
    // irradiance of the pixel centre serves every sample (24 LEDs shaded once, not 64 times).
    let plain = !p.laser_image && p.scene.is_printed_and_plain();
    let irradiance = plain
        .then(|| trace(p.scene, p.plate_from_sensor, &ray))
        .filter(|centre| centre.material == Material::Surface)
        .map(|centre| shade(p.scene, p.options, p.lights, &centre, false) / p.scene.top_albedo(&centre.point));
    let mut jitter = SplitMix64::new(i as u64 ^ 0x9e37_79b9);
    let mut sum = 0.0;
    for sy in 0..SUB {
        for sx in 0..SUB {
            let ox = (sx as f64 + jitter.uniform()) / SUB as f64 - 0.5;
            let oy = (sy as f64 + jitter.uniform()) / SUB as f64 - 0.5;
            let r = ray + du_ray * ox + dv_ray * oy;
            let hit = trace(p.scene, p.plate_from_sensor, &r);
            sum += match irradiance {
                Some(e) if hit.material == Material::Surface => e * p.scene.top_albedo(&hit.point),
                _ => shade(p.scene, p.options, p.lights, &hit, p.laser_image),
            };
        }
    }
    sum / (SUB * SUB) as f64
}

/// Defocus, noise and quantisation.
fn finish(values: Vec<f64>, depth: &[f64], w: usize, h: usize, options: &RenderOptions, rng: &mut SplitMix64) -> Gray {
    let sigma_of = |z: f64| {
        options.blur_sigma_px + options.blur_px_per_mm * (z.min(options.focus_z_mm * 3.0) - options.focus_z_mm).abs()
    };
    // Depth range of the plate (the background is far out of focus but nearly black).
    let plate_depths = depth.iter().copied().filter(|z| *z < options.focus_z_mm * 3.0);
    let (z_min, z_max) = plate_depths.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), z| (a.min(z), b.max(z)));
    let (s_a, s_b) = if z_min.is_finite() {
        let (a, b) = (sigma_of(z_min), sigma_of(z_max));
        let s_focus = if (z_min..=z_max).contains(&options.focus_z_mm) { options.blur_sigma_px } else { a.min(b) };
        (s_focus, a.max(b))
    } else {
        (options.blur_sigma_px, options.blur_sigma_px)
    };
    let blurred_a = gaussian_blur(&values, w, h, s_a);
    let blurred_b = if (s_b - s_a).abs() > 1e-3 { gaussian_blur(&values, w, h, s_b) } else { blurred_a.clone() };
    let mut data = Vec::with_capacity(w * h);
    for i in 0..w * h {
        let s = sigma_of(depth[i]).clamp(s_a, s_b);
        let f = if s_b > s_a { (s - s_a) / (s_b - s_a) } else { 0.0 };
        let mut x = blurred_a[i] * (1.0 - f) + blurred_b[i] * f;
        if options.gain_e_per_dn > 0.0 {
            x += (x.max(0.0) / options.gain_e_per_dn).sqrt() * rng.normal();
        }
        x += options.read_noise_dn * rng.normal();
        data.push(x.round().clamp(0.0, 255.0) as f32);
    }
    Gray { width: w, height: h, data, full_scale: 255.0 }
}

/// Separable Gaussian blur (sigma in px; no blur below 0.05 px).
fn gaussian_blur(values: &[f64], w: usize, h: usize, sigma: f64) -> Vec<f64> {
    if sigma < 0.05 {
        return values.to_vec();
    }
    let radius = (3.5 * sigma).ceil() as i64;
    let kernel: Vec<f64> = (-radius..=radius).map(|k| (-(k * k) as f64 / (2.0 * sigma * sigma)).exp()).collect();
    let norm: f64 = kernel.iter().sum();
    let kernel: Vec<f64> = kernel.iter().map(|k| k / norm).collect();
    // One pass along u, then one along v: the same 1-D convolution with clamped borders.
    let pass = |src: &[f64], along_u: bool| {
        let mut dst = vec![0.0; w * h];
        dst.par_chunks_mut(w).enumerate().for_each(|(v, row)| {
            for (u, out) in row.iter_mut().enumerate() {
                let mut s = 0.0;
                for (k, kv) in kernel.iter().enumerate() {
                    let at = |c: usize, n: usize| (c as i64 + k as i64 - radius).clamp(0, n as i64 - 1) as usize;
                    s += kv * if along_u { src[v * w + at(u, w)] } else { src[at(v, h) * w + u] };
                }
                *out = s;
            }
        });
        dst
    };
    pass(&pass(values, true), false)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The repository's sensor at a fifth of the resolution (fast renders).
    fn small_calib() -> SensorCalibration {
        let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/calib/sensor.toml")).unwrap();
        let mut calib = SensorCalibration::from_toml(&text, "calib/sensor.toml").unwrap();
        let c = &mut calib.camera;
        (c.width, c.height, c.fx, c.fy, c.cx, c.cy) = (260, 206, c.fx / 5.0, c.fy / 5.0, 129.5, 102.5);
        calib
    }

    fn tilted_plate() -> PlateScene {
        let normal = Unit::new_normalize(Vector3::new(0.2, -0.1, -1.0));
        PlateScene::new(Point3::new(0.5, -0.3, 100.0), normal, 8.0, 2.0)
    }

    #[test]
    fn the_single_image_renders_equal_the_pair() {
        let calib = small_calib();
        let options = RenderOptions { led_shift_mm: [0.2, 0.0, 0.0], ..RenderOptions::default() };
        for scene in [tilted_plate(), PlateScene { pattern: Some(board()), diameter_mm: 0.0, ..tilted_plate() }] {
            let pair = render(&calib, &scene, &options);
            assert_eq!(render_laser(&calib, &scene, &options), pair.laser);
            assert_eq!(render_led(&calib, &scene, &options), pair.led);
        }
    }

    fn board() -> Checkerboard {
        Checkerboard {
            inner_corners: [9, 7],
            square_mm: 2.0,
            origin_mm: [-8.0, 6.0],
            black_albedo: 0.04,
            white_albedo: 0.8,
        }
    }

    #[test]
    fn the_checkerboard_follows_the_spec_s_squares() {
        let b = board();
        let plate_from_target = b.plate_from_target();
        let at = |x: f64, y: f64| {
            let p = plate_from_target * Point3::new(x, y, 0.0);
            assert!(p.z.abs() < 1e-12);
            b.is_black_at(p.x, p.y)
        };
        // Square (1, 1), the +x, +y quadrant of corner 0, is black; (0, 0) too; (1, 0) white.
        assert_eq!(at(0.5, 0.5), Some(true));
        assert_eq!(at(-0.5, -0.5), Some(true));
        assert_eq!(at(0.5, -0.5), Some(false));
        // The last square (9, 7) spans x in [16, 18], y in [12, 14]; beyond it is plain plate.
        assert_eq!(at(17.9, 13.9), Some(true));
        assert_eq!(at(17.9, 12.1 - 2.0), Some(false));
        assert_eq!(at(18.1, 13.0), None);
        assert_eq!(at(-2.1, 0.0), None);
        // The target's z points into the plate (plate -z), its y along plate -y.
        let z = plate_from_target * Vector3::z();
        assert!((z + Vector3::z()).norm() < 1e-12);
        assert!((plate_from_target * Vector3::y() + Vector3::y()).norm() < 1e-12);
    }

    #[test]
    fn square_edges_are_area_sampled() {
        // A frontal board: an edge pixel reads between the black and the white level.
        let calib = small_calib();
        let options = RenderOptions {
            read_noise_dn: 0.0,
            gain_e_per_dn: 0.0,
            blur_sigma_px: 0.0,
            blur_px_per_mm: 0.0,
            ..RenderOptions::default()
        };
        let frontal = Unit::new_normalize(-Vector3::z());
        let scene =
            PlateScene { pattern: Some(board()), ..PlateScene::new(Point3::new(0.0, 0.0, 100.0), frontal, 0.0, 2.0) };
        let led = render_led(&calib, &scene, &options);
        let levels: Vec<f32> = led.data.clone();
        let (dark, bright) =
            (levels.iter().copied().fold(f32::MAX, f32::min), levels.iter().copied().fold(0.0, f32::max));
        let between = levels.iter().filter(|&&v| v > dark + 20.0 && v < bright - 20.0).count();
        assert!(dark < 15.0 && bright > 150.0, "{dark} {bright}");
        assert!(between > 100, "only {between} pixels between the levels");
    }
}
