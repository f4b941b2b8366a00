//! `holesight`: the command line. Configuration, wiring and output; the only user of anyhow.

use anyhow::{Context, Result, bail};
use clap::{Args, Parser, Subcommand, ValueEnum};
use holesight::app::{Inspector, InspectorParts, Limits};
use holesight::calib::SensorCalibration;
use holesight::dataset::CaptureOutcome;
use holesight::dataset::Frame;
use holesight::measure::record::{DEFAULT_MAX_PIXELS, frames_at, measure_capture};
use holesight::measure::{MeasureOptions, Method};
use holesight::robot::{LinkNames, PoseConventions, Robot, RobotPose};
use holesight::settings::{DatabaseLocation, Overrides, Settings};
use holesight::store::{
    ImageStore, Images, InspectionStore, PgStore, StoredCalibration,
    postgres::shown_url,
    sqlite::{OpenMode, SqliteStore},
};
use holesight::wire::MeasurementRecord;
use nalgebra::Point2;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;

#[derive(Parser)]
#[command(
    name = "holesight",
    version,
    about = "Measures screw and punch holes with a robot-carried laser + LED sensor"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Measure one capture (laser image + LED image) and print the result as JSON.
    Measure(MeasureArgs),
    /// Forward kinematics: print base_from_sensor and base_from_flange for joint positions.
    Fk(FkArgs),
    /// Render synthetic captures with known truth as a gauge dataset.
    #[command(subcommand)]
    Synth(SynthCommand),
    /// Replay a recorded gauge dataset and print the paper's accuracy tables.
    Replay(ReplayArgs),
    /// Run the inspection service (HTTP API; the history in SQLite or PostgreSQL).
    Serve(ServeArgs),
    /// Calibrate from recorded images (the sensor from a checkerboard folder).
    #[command(subcommand)]
    Calibrate(CalibrateCommand),
    /// Write stored inspections as a gauge dataset (images, poses and the calibration they were
    /// measured with), so production captures can be replayed.
    Export(ExportArgs),
    /// Process control of a feature from the stored history: its control charts as text, the
    /// rule violations, capability and the statements (drift, shift, oscillation, stable), as
    /// `GET /v1/features/{id}/spc` answers them. Reads the database read-only.
    Spc(SpcArgs),
    /// The database: migrate its schema, or copy a history from one database to another.
    #[command(subcommand)]
    Db(DbCommand),
}

#[derive(Subcommand)]
enum DbCommand {
    /// Create or migrate a database to this build's schema (as `serve` does at start-up) and
    /// print its version.
    Migrate(DbMigrateArgs),
    /// Copy every inspection with its calibration and images from one database to another
    /// (e.g. a cell's SQLite file into the plant's PostgreSQL database), then verify each row
    /// and image in the target. Inspections already in the target (by cell and request_id)
    /// are not copied again; a target that holds one with other content stops the copy.
    Copy(DbCopyArgs),
}

#[derive(Args)]
struct DbMigrateArgs {
    /// The database: a SQLite file, a `sqlite:` URL or a `postgres://` URL.
    #[arg(long)]
    database: String,
}

#[derive(Args)]
struct DbCopyArgs {
    /// The source: a SQLite file, a `sqlite:` URL or a `postgres://` URL (read-only).
    #[arg(long)]
    from: String,
    /// The target, created or migrated when needed.
    #[arg(long)]
    to: String,
    /// Image folder of the source (default: `images/` beside a SQLite file; PostgreSQL's
    /// images table).
    #[arg(long)]
    from_images: Option<PathBuf>,
    /// Image folder of the target (the same defaults).
    #[arg(long)]
    to_images: Option<PathBuf>,
    /// A feature plan with parts (`feature-plan/2`): after the copy, every part serial of its
    /// parts in the target is aligned again and its holes judged in the aligned frame
    /// (alignments are computed from the inspections, not copied).
    #[arg(long, value_name = "PLAN")]
    features: Option<PathBuf>,
}

#[derive(Subcommand)]
enum CalibrateCommand {
    /// The camera and both laser sheets from a calib-dataset/1 folder of checkerboard images
    /// (some with the laser lines on a plain plate at the same pose). Writes a
    /// sensor-calibration/1 file with an [uncertainty] table; on a refusal (too few views,
    /// too little tilt, parallel laser stripes, a residual above its limit) exits 1, writes no
    /// calibration, and writes the report with the refusal's kind when --report is given.
    Sensor(CalibrateSensorArgs),
    /// The robot's kinematics (joint zero offsets, joint origins) and its sensor mount
    /// (hand-eye) from a gauge dataset whose captures have joints and a base-frame truth (the
    /// certified holes of a gauge block). Writes the URDF with the corrected joint origins
    /// (same links, joints, limits and comments, plus one saying what was calibrated); on a
    /// refusal (too few captures, one robot configuration, no convergence, no improvement on
    /// the held-out poses) exits 1 and writes no URDF.
    Robot(CalibrateRobotArgs),
}

#[derive(Args)]
struct CalibrateRobotArgs {
    /// The gauge dataset folder (dataset.json, gauge-dataset/1, with a robot).
    dataset: PathBuf,
    /// Write the calibrated URDF here.
    #[arg(long)]
    out: PathBuf,
    /// Write the calibration-report/1 JSON here.
    #[arg(long)]
    report: Option<PathBuf>,
    /// What to calibrate: joints (zero offsets and joint origins), mount (the sensor mount
    /// only, after a sensor swap) or all.
    #[arg(long, default_value = "all", value_parser = holesight::calibrate::robot_report::parse_params)]
    params: holesight::calibrate::robot::ParamSet,
    /// Share of the robot poses held out of the fit for the validation (0 to 0.5).
    #[arg(long, default_value_t = 0.25, value_parser = parse_fraction)]
    validate_fraction: f64,
}

fn parse_fraction(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(f) if (0.0..=0.5).contains(&f) => Ok(f),
        _ => Err(format!("{s:?}: expected a number from 0 to 0.5")),
    }
}

#[derive(Args)]
struct CalibrateSensorArgs {
    /// The calibration folder (dataset.json, calib-dataset/1).
    dir: PathBuf,
    /// Write the calibrated sensor file here.
    #[arg(long)]
    out: PathBuf,
    /// Write the calibration-report/1 JSON here.
    #[arg(long)]
    report: Option<PathBuf>,
    /// Solve for k3 too (held at 0 otherwise).
    #[arg(long)]
    k3: bool,
    /// Skip the odd/even cross-validation.
    #[arg(long)]
    no_validate: bool,
    /// Refuse above this reprojection RMS, px.
    #[arg(long, default_value_t = 0.5)]
    max_reprojection_px: f64,
    /// Refuse above this RMS of the laser points about a sheet, µm.
    #[arg(long, default_value_t = 25.0)]
    max_laser_um: f64,
}

#[derive(Args)]
struct ExportArgs {
    /// Output dataset folder.
    dir: PathBuf,
    /// Settings file of the service (the database, images folder and link names are read
    /// from it, as `serve` reads them).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Database (a SQLite file, `sqlite:` URL or `postgres://` URL), overriding the settings; opened read-only.
    #[arg(long)]
    database: Option<String>,
    /// Folder of the stored images, overriding the settings.
    #[arg(long)]
    images: Option<PathBuf>,
    /// Only this feature.
    #[arg(long)]
    feature: Option<String>,
    /// Only inspections at or after this time (RFC 3339 with an offset).
    #[arg(long)]
    since: Option<String>,
    /// Only inspections before this time (RFC 3339 with an offset).
    #[arg(long)]
    until: Option<String>,
}

#[derive(Args)]
struct SpcArgs {
    /// The feature id (e.g. PH003).
    #[arg(long)]
    feature: String,
    /// Characteristics, comma-separated: dev_x_mm, dev_y_mm, dev_normal_mm, true_position_mm,
    /// diameter_dev_mm, normal_dev_deg (the unit may be left off); default all.
    #[arg(long)]
    characteristic: Option<String>,
    /// Run rules, comma-separated (we-1..we-4, nelson-1..nelson-8) or we, nelson, all;
    /// default we.
    #[arg(long)]
    rules: Option<String>,
    /// Only inspections at or after this time (RFC 3339 with an offset).
    #[arg(long)]
    since: Option<String>,
    /// Only inspections before this time (RFC 3339 with an offset).
    #[arg(long)]
    until: Option<String>,
    /// Points shown per chart (the newest).
    #[arg(long, default_value_t = 30)]
    last: usize,
    /// Print the JSON of `GET /v1/features/{id}/spc` instead of text.
    #[arg(long)]
    json: bool,
    /// Settings file of the service (the database and the feature plan are read from it, as
    /// `serve` reads them).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Database (a SQLite file, `sqlite:` URL or `postgres://` URL), overriding the settings; opened read-only.
    #[arg(long)]
    database: Option<String>,
}

#[derive(Args)]
struct ServeArgs {
    /// Settings file (TOML, see README); environment variables HOLESIGHT_BIND, HOLESIGHT_DATABASE,
    /// HOLESIGHT_IMAGES and HOLESIGHT_WORKERS override it.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Address to bind, overriding the settings (port 0 picks a free port).
    #[arg(long)]
    bind: Option<String>,
    /// Database (a SQLite file, `sqlite:` URL or `postgres://` URL), overriding the settings.
    #[arg(long)]
    database: Option<String>,
}

#[derive(Args)]
struct ReplayArgs {
    /// The dataset folder (with dataset.json, gauge-dataset/1).
    dataset: PathBuf,
    /// Write the JSON report here.
    #[arg(long)]
    report: Option<PathBuf>,
    /// Write a self-contained HTML page with the tables and plots here.
    #[arg(long)]
    html: Option<PathBuf>,
    /// robust (default) or paper.
    #[arg(long, default_value = "robust")]
    method: Method,
    /// Exit with status 1 when any 3D centre error exceeds this many µm, or any capture with
    /// truth was not measured.
    #[arg(long)]
    fail_over_um: Option<f64>,
    /// Add a type-1 gauge study per feature to the tables and the report: X, Y, Z and the
    /// diameter of the captures measured with truth, against that truth (needs --tolerance-mm).
    #[arg(long, requires = "tolerance_mm")]
    gauge_study: bool,
    /// The tolerance of the gauge study, mm: the width T of the tolerance zone
    /// (Cg = 0.2 T / 6s, Cgk = (0.1 T - |bias|) / 3s).
    #[arg(
        long,
        value_name = "MM",
        requires = "gauge_study",
        allow_negative_numbers = true,
        value_parser = holesight::replay::parse_tolerance_mm
    )]
    tolerance_mm: Option<holesight::replay::GaugeTolerance>,
    /// The robot calibration's report (calibration-report/1, kind robot): its stated pose
    /// uncertainty enters the uncertainty in the base frame (and the error over it).
    #[arg(long)]
    robot_report: Option<PathBuf>,
}

#[derive(Args, Clone)]
struct RobotArgs {
    /// Robot URDF with the sensor mount as a fixed joint (metres, radians).
    #[arg(long)]
    urdf: Option<PathBuf>,
    /// Base link of the chain.
    #[arg(long, default_value = LinkNames::BASE)]
    base_link: String,
    /// Sensor link (the camera optical frame).
    #[arg(long, default_value = LinkNames::SENSOR)]
    sensor_link: String,
    /// Flange link (for flange poses and base_from_flange).
    #[arg(long, default_value = LinkNames::FLANGE)]
    flange_link: String,
    /// The robot calibration's report (calibration-report/1, kind robot): its stated pose
    /// uncertainty enters the measurement's uncertainty in the base frame.
    #[arg(long, requires = "urdf")]
    robot_report: Option<PathBuf>,
    /// Joint positions as JSON by name: rad (mm for prismatic joints), e.g. '{"shoulder_pan_joint":0.1,...}'.
    #[arg(long, conflicts_with_all = ["joints_deg", "flange_pose"])]
    joints: Option<String>,
    /// Joint positions as JSON by name, revolute joints in degrees (prismatic in mm).
    #[arg(long, conflicts_with = "flange_pose")]
    joints_deg: Option<String>,
    /// A flange pose as JSON: {"frame_link":"base_link","flange_link":"tool0","position_mm":[x,y,z],
    /// and one of "quaternion_wxyz", "kuka_abc_deg", "fanuc_wpr_deg", "rotation_vector"}.
    #[arg(long)]
    flange_pose: Option<String>,
}

impl RobotArgs {
    fn pose(&self) -> Result<Option<RobotPose>> {
        let joints = |text: &str, what: &str| -> Result<BTreeMap<String, f64>> {
            serde_json::from_str(text)
                .with_context(|| format!("--{what}: expected a JSON object of joint name to number"))
        };
        Ok(match (&self.joints, &self.joints_deg, &self.flange_pose) {
            (Some(j), _, _) => Some(RobotPose::Joints(joints(j, "joints")?)),
            (_, Some(j), _) => Some(RobotPose::JointsDeg(joints(j, "joints-deg")?)),
            (_, _, Some(f)) => {
                let f: holesight::dataset::FlangePoseJson =
                    serde_json::from_str(f).context("--flange-pose: not a flange pose")?;
                Some(RobotPose::FlangePose(f.into()))
            }
            _ => None,
        })
    }

    fn robot(&self) -> Result<Option<Robot>> {
        let Some(path) = &self.urdf else { return Ok(None) };
        let mut robot = Robot::load(path, &self.base_link, &self.sensor_link, &self.flange_link)?;
        if let Some(report) = &self.robot_report {
            robot.pose_uncertainty =
                Some(holesight::dataset::read_pose_uncertainty(report).map_err(anyhow::Error::msg)?);
        }
        Ok(Some(robot))
    }
}

#[derive(Args)]
struct MeasureArgs {
    /// Sensor calibration (sensor-calibration/1 TOML).
    #[arg(long, default_value = "calib/sensor.toml")]
    calib: PathBuf,
    /// Laser image (PNG or TIFF, 8 or 16 bit).
    #[arg(long)]
    laser: PathBuf,
    /// LED image (PNG or TIFF, 8 or 16 bit).
    #[arg(long)]
    led: PathBuf,
    /// robust (default: TLS plane, geometric circle) or paper (OLS plane, conic).
    #[arg(long, default_value = "robust")]
    method: Method,
    /// Write an overlay PNG (laser points, rim points, fitted rim, centre).
    #[arg(long)]
    overlay: Option<PathBuf>,
    /// Where the hole is expected in the image, px "u,v" (default: the principal point).
    #[arg(long, value_parser = parse_pixel)]
    expected_px: Option<Point2<f64>>,
    /// Nominal hole diameter, mm (narrows the search).
    #[arg(long)]
    diameter_mm: Option<f64>,
    #[command(flatten)]
    robot: RobotArgs,
}

#[derive(Args)]
struct FkArgs {
    #[command(flatten)]
    robot: RobotArgs,
}

#[derive(Subcommand)]
enum SynthCommand {
    /// Render captures of a plate with a through hole (one, or a seeded set with --count).
    Plate(SynthPlateArgs),
    /// Render the feature plan's holes seen from robot poses (truth in the base frame).
    GaugeBlock(SynthGaugeArgs),
    /// Render a sensor-calibration dataset (calib-dataset/1: checkerboard views, some with the
    /// laser lines on a plain plate) of a true sensor drawn around the design, with truth.json.
    Calib(SynthCalibArgs),
}

#[derive(Args)]
struct SynthCalibArgs {
    /// Output dataset folder.
    dir: PathBuf,
    /// The design sensor (written as the dataset's nominal file).
    #[arg(long, default_value = "calib/sensor.toml")]
    calib: PathBuf,
    /// Seed of the true sensor, the poses and the noise.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Views of the target alone.
    #[arg(long, default_value_t = 8)]
    target_views: usize,
    /// Views with a laser image.
    #[arg(long, default_value_t = 4)]
    plane_views: usize,
    /// Render with the design sensor itself instead of one drawn around it.
    #[arg(long)]
    exact: bool,
}

#[derive(Args)]
struct SynthGaugeArgs {
    /// Output dataset folder.
    dir: PathBuf,
    /// Feature plan with the nominal holes (feature-plan/1, or /2 with parts).
    #[arg(long, default_value = "calib/features.toml")]
    plan: PathBuf,
    /// Sensor calibration.
    #[arg(long, default_value = "calib/sensor.toml")]
    calib: PathBuf,
    /// Robot URDF with the sensor mount.
    #[arg(long, default_value = "calib/robot.urdf")]
    urdf: PathBuf,
    /// Base link of the chain.
    #[arg(long, default_value = LinkNames::BASE)]
    base_link: String,
    /// Sensor link.
    #[arg(long, default_value = LinkNames::SENSOR)]
    sensor_link: String,
    /// Robot poses per hole.
    #[arg(long, default_value_t = 2)]
    poses: usize,
    /// Noise seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Move a hole from nominal: FEATURE=dx,dy,dz (mm, base frame); repeatable.
    #[arg(long, value_parser = parse_displace)]
    displace: Vec<(String, [f64; 3])>,
    /// Change a hole's diameter from nominal: FEATURE=dd (mm); repeatable.
    #[arg(long, value_parser = parse_resize)]
    resize: Vec<(String, f64)>,
    /// Move the whole part as it might sit in its fixture: DX,DY,DZ,RX,RY,RZ (a shift in mm,
    /// base frame, and turns in degrees about the base's x, y, z axes through the centroid of
    /// the plan's holes), after --displace.
    #[arg(long, value_name = "DX,DY,DZ,RX,RY,RZ", value_parser = parse_part_move)]
    move_part: Option<[f64; 6]>,
    /// Give the true robot a seeded kinematic error (joint zero offsets 0.01-0.05°, joint
    /// origins off by 0.05-0.3 mm and 0.005-0.02°): images are taken at the true robot's pose,
    /// the dataset keeps the nominal URDF, and the error goes to robot-error.json beside it.
    #[arg(long, value_name = "SEED")]
    robot_error: Option<u64>,
    /// Move and turn the true sensor mount by MM,DEG (a seeded direction).
    #[arg(long, value_name = "MM,DEG", value_parser = parse_mount_error)]
    mount_error: Option<(f64, f64)>,
    /// Link the images of a dataset rendered with the same sensor, plan, --poses and --seed
    /// instead of rendering them (the views do not depend on the robot or its error, only
    /// the joints do): a variant for another robot or error in a second.
    #[arg(long, value_name = "DIR")]
    images_from: Option<PathBuf>,
}

fn parse_part_move(s: &str) -> Result<[f64; 6], String> {
    let v: Vec<f64> =
        s.split(',').map(|p| p.trim().parse::<f64>()).collect::<Result<_, _>>().map_err(|e| format!("{s:?}: {e}"))?;
    match <[f64; 6]>::try_from(v) {
        Ok(m) if m.iter().all(|x| x.is_finite()) && m[3..].iter().all(|a| a.abs() <= 90.0) => Ok(m),
        _ => Err(format!("{s:?} is not six finite numbers DX,DY,DZ,RX,RY,RZ (mm, degrees within 90)")),
    }
}

fn parse_mount_error(s: &str) -> Result<(f64, f64), String> {
    let parts: Vec<&str> = s.split(',').collect();
    let values: Vec<f64> = parts.iter().filter_map(|p| p.trim().parse::<f64>().ok()).collect();
    match values[..] {
        [mm, deg] if parts.len() == 2 && mm.is_finite() && deg.is_finite() && mm >= 0.0 && deg >= 0.0 => Ok((mm, deg)),
        _ => Err(format!("{s:?}: expected MM,DEG, two non-negative numbers (e.g. 0.5,0.2)")),
    }
}

fn parse_displace(s: &str) -> std::result::Result<(String, [f64; 3]), String> {
    let (id, v) = s.split_once('=').ok_or_else(|| format!("expected FEATURE=dx,dy,dz, got {s:?}"))?;
    let parts: Vec<f64> = v
        .split(',')
        .map(|t| t.trim().parse::<f64>().map_err(|e| format!("{t:?}: {e}")))
        .collect::<std::result::Result<_, _>>()?;
    let [x, y, z] = parts[..] else { return Err(format!("expected three numbers in {v:?}")) };
    Ok((id.to_string(), [x, y, z]))
}

fn parse_resize(s: &str) -> std::result::Result<(String, f64), String> {
    let (id, v) = s.split_once('=').ok_or_else(|| format!("expected FEATURE=dd, got {s:?}"))?;
    Ok((id.to_string(), v.trim().parse::<f64>().map_err(|e| format!("{v:?}: {e}"))?))
}

#[derive(Args)]
struct SynthPlateArgs {
    /// Output dataset folder.
    #[arg(long)]
    out: PathBuf,
    /// Sensor calibration the captures are rendered for.
    #[arg(long, default_value = "calib/sensor.toml")]
    calib: PathBuf,
    /// Render a seeded set of this many captures (diameters 5-16 mm, tilts 0-35°, 90-110 mm).
    #[arg(long)]
    count: Option<usize>,
    /// Seed of the set, or of the noise of the single capture.
    #[arg(long, default_value_t = 7)]
    seed: u64,
    /// Hole diameter, mm.
    #[arg(long, default_value_t = 8.0)]
    diameter_mm: f64,
    /// Plate thickness, mm.
    #[arg(long, default_value_t = 2.0)]
    thickness_mm: f64,
    /// Angle between the hole normal and the optical axis, deg.
    #[arg(long, default_value_t = 0.0)]
    tilt_deg: f64,
    /// Direction of the tilt, deg from the image u axis.
    #[arg(long, default_value_t = 0.0)]
    tilt_azimuth_deg: f64,
    /// Depth of the hole centre, mm.
    #[arg(long, default_value_t = 100.0)]
    distance_mm: f64,
    /// Where the hole centre is seen, px from the principal point, "du,dv".
    #[arg(long, value_parser = parse_pixel, default_value = "0,0")]
    offset_px: Point2<f64>,
    /// Read noise sigma, grey levels.
    #[arg(long, default_value_t = 2.0)]
    noise_dn: f64,
    /// Laser stripe peak on a frontal plate at 100 mm, grey levels (above 255 the core saturates).
    #[arg(long, default_value_t = holesight::synth::plate::RenderOptions::default().laser_peak_dn)]
    laser_peak_dn: f64,
    /// The top face's finish: clean (the samples' plastic) or sheet-metal (seeded laser
    /// speckle of a 20 µm grain, a ±8 % mottled coating, scratches across and beside the rim,
    /// oil droplets with glints).
    #[arg(long, value_enum, default_value_t = SurfaceArg::Clean)]
    surface: SurfaceArg,
    /// A dark oil film over this many degrees of the rim's surroundings (0: none), out to 1.5
    /// mm beyond the rim; it hides the rim there.
    #[arg(long, default_value_t = 0.0)]
    oil_film_deg: f64,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum SurfaceArg {
    Clean,
    SheetMetal,
}

impl SynthPlateArgs {
    /// The finish of a capture's top face (seeded by the capture's noise seed).
    fn finish(&self, seed: u64, diameter_mm: f64) -> Option<holesight::synth::surface::SurfaceFinish> {
        use holesight::synth::surface::{OilFilm, SurfaceFinish};
        let mut finish = match self.surface {
            SurfaceArg::Clean => SurfaceFinish::clean(),
            SurfaceArg::SheetMetal => SurfaceFinish::seeded(seed, diameter_mm),
        };
        if self.oil_film_deg > 0.0 {
            finish.film = Some(OilFilm {
                from_deg: 0.0,
                span_deg: self.oil_film_deg.min(360.0),
                outer_radius_mm: diameter_mm / 2.0 + 1.5,
                albedo_factor: 0.08,
            });
        }
        (finish != SurfaceFinish::clean()).then_some(finish)
    }
}

fn parse_pixel(s: &str) -> std::result::Result<Point2<f64>, String> {
    let parts: Vec<&str> = s.split(',').collect();
    if parts.len() != 2 {
        return Err(format!("expected \"u,v\", got {s:?}"));
    }
    let num = |t: &str| t.trim().parse::<f64>().map_err(|e| format!("{t:?}: {e}"));
    Ok(Point2::new(num(parts[0])?, num(parts[1])?))
}

fn read(path: &Path, what: &str) -> Result<Vec<u8>> {
    std::fs::read(path).with_context(|| format!("{what} {}", path.display()))
}

fn load_calib(path: &Path) -> Result<SensorCalibration> {
    let calib = SensorCalibration::load(path)?;
    for w in &calib.warnings {
        eprintln!("warning: {}: {w}", path.display());
    }
    Ok(calib)
}

fn run_measure(args: &MeasureArgs) -> Result<ExitCode> {
    let calib = load_calib(&args.calib)?;
    let robot = args.robot.robot()?;
    let pose = args.robot.pose()?;
    if pose.is_some() && robot.is_none() {
        bail!("a robot pose needs --urdf");
    }
    let laser = read(&args.laser, "laser image")?;
    let led = read(&args.led, "LED image")?;
    let options = MeasureOptions {
        method: args.method,
        expected_px: args.expected_px,
        nominal_diameter_mm: args.diameter_mm,
        ..MeasureOptions::default()
    };
    let result = frames_at(robot.as_ref(), pose.as_ref())
        .and_then(|frames| measure_capture(&calib, frames.as_ref(), &laser, &led, &options, DEFAULT_MAX_PIXELS));
    let frame = if pose.is_some() { Frame::Base } else { Frame::Sensor };
    let code = match &result {
        Ok(c) => {
            if let Some(path) = &args.overlay {
                let png = holesight::measure::overlay::draw_measurement(&c.laser, &c.led, &c.measurement).to_png();
                std::fs::write(path, png).with_context(|| format!("overlay {}", path.display()))?;
            }
            ExitCode::SUCCESS
        }
        Err(e) => {
            // A refusal has an overlay too: what was seen up to the failing stage.
            if let (Some(path), Some(_)) = (&args.overlay, &e.seen) {
                use holesight::vision::{Gray, ImageRole};
                let decoded = (
                    Gray::decode(&laser, ImageRole::Laser, DEFAULT_MAX_PIXELS),
                    Gray::decode(&led, ImageRole::Led, DEFAULT_MAX_PIXELS),
                );
                if let (Ok(l), Ok(d)) = decoded {
                    if let Some(rgb) = holesight::measure::overlay::draw_refusal(&l, &d, e) {
                        std::fs::write(path, rgb.to_png()).with_context(|| format!("overlay {}", path.display()))?;
                    }
                }
            }
            ExitCode::from(1)
        }
    };
    let outcome = CaptureOutcome::from_result(result.map(|c| MeasurementRecord::from(&c)), frame);
    println!("{}", serde_json::to_string_pretty(&outcome)?);
    Ok(code)
}

/// A pose in every convention, as JSON.
fn conventions_json(p: &PoseConventions) -> serde_json::Value {
    serde_json::json!({
        "position_mm": p.position_mm,
        "quaternion_wxyz": p.quaternion_wxyz,
        "kuka_abc_deg": p.kuka_abc_deg,
        "fanuc_wpr_deg": p.fanuc_wpr_deg,
        "rotation_vector": p.rotation_vector,
    })
}

fn run_fk(args: &FkArgs) -> Result<ExitCode> {
    let Some(robot) = args.robot.robot()? else { bail!("fk needs --urdf") };
    let Some(pose) = args.robot.pose()? else { bail!("fk needs --joints, --joints-deg or --flange-pose") };
    let frames = robot.frames(&pose)?;
    let mut out = serde_json::json!({
        "base_link": robot.base_link,
        "sensor_link": robot.sensor_link,
        "base_from_sensor": holesight::robot::pose::to_matrix_rows(&frames.base_from_sensor),
        "sensor_pose": conventions_json(&PoseConventions::of(&frames.base_from_sensor)),
    });
    if let Some(flange) = frames.base_from_flange {
        out["flange_link"] = robot.flange_link.clone().into();
        out["base_from_flange"] = serde_json::to_value(holesight::robot::pose::to_matrix_rows(&flange))?;
        out["flange_pose"] = conventions_json(&PoseConventions::of(&flange));
    }
    println!("{}", serde_json::to_string_pretty(&out)?);
    Ok(ExitCode::SUCCESS)
}

fn run_synth_plate(args: &SynthPlateArgs) -> Result<ExitCode> {
    use holesight::synth::{
        PlateCase, PlateParams, plate::RenderOptions, rim_fits, scene_from_params, seeded_plate_set,
        write_plate_dataset,
    };
    let calib = load_calib(&args.calib)?;
    let mut cases = match args.count {
        Some(n) => seeded_plate_set(&calib, n, args.seed),
        None => {
            let params = PlateParams {
                diameter_mm: args.diameter_mm,
                thickness_mm: args.thickness_mm,
                tilt_deg: args.tilt_deg,
                tilt_azimuth_deg: args.tilt_azimuth_deg,
                distance_mm: args.distance_mm,
                offset_px: [args.offset_px.x, args.offset_px.y],
            };
            let scene = scene_from_params(&calib, &params);
            if !rim_fits(&calib, &scene, 0.0) {
                eprintln!("warning: the hole's rim does not fit in the image");
            }
            let options = RenderOptions {
                seed: args.seed,
                read_noise_dn: args.noise_dn,
                laser_peak_dn: args.laser_peak_dn,
                ..RenderOptions::default()
            };
            vec![PlateCase { id: "P001".into(), scene, options }]
        }
    };
    for case in &mut cases {
        case.scene.finish = args.finish(case.options.seed, case.scene.diameter_mm);
    }
    let name = args.out.file_name().map(|n| n.to_string_lossy().to_string()).unwrap_or_else(|| "synthetic".into());
    let dataset = write_plate_dataset(&args.out, &name, &calib, &cases)
        .with_context(|| format!("writing {}", args.out.display()))?;
    eprintln!("wrote {} captures to {}", dataset.captures.len(), args.out.display());
    Ok(ExitCode::SUCCESS)
}

fn run_synth_gauge(args: &SynthGaugeArgs) -> Result<ExitCode> {
    use holesight::synth::gauge::{GaugeImages, GaugeOptions, write_gauge_dataset_with};
    let calib = load_calib(&args.calib)?;
    let plan = holesight::plan::FeaturePlan::load(&args.plan)?;
    let urdf_text = std::fs::read_to_string(&args.urdf).with_context(|| format!("URDF {}", args.urdf.display()))?;
    let robot = Robot::from_model(
        holesight::robot::UrdfModel::from_str(&urdf_text, &args.urdf.display().to_string())?,
        &args.base_link,
        &args.sensor_link,
        LinkNames::FLANGE,
    )?;
    let mut options = GaugeOptions { poses_per_hole: args.poses, seed: args.seed, ..GaugeOptions::default() };
    for (id, d) in &args.displace {
        options.changes.entry(id.clone()).or_default().displace_mm = *d;
    }
    for (id, r) in &args.resize {
        options.changes.entry(id.clone()).or_default().resize_mm = *r;
    }
    if let Some(m) = args.move_part {
        options.part_motion = holesight::synth::gauge::part_motion(&plan, [m[0], m[1], m[2]], [m[3], m[4], m[5]]);
    }
    if args.robot_error.is_some() || args.mount_error.is_some() {
        let path = robot.model.serial_path(&robot.base_link, &robot.sensor_link)?;
        let seed = args.robot_error.unwrap_or(args.seed);
        options.robot_error =
            holesight::synth::gauge::seeded_robot_error(&path, seed, args.robot_error.is_some(), args.mount_error);
        options.robot_error_seed = Some(seed);
        eprintln!("true robot: the URDF with the error in {}", args.dir.join("robot-error.json").display());
    }
    let images = args.images_from.as_deref().map_or(GaugeImages::Render, GaugeImages::From);
    let dataset = write_gauge_dataset_with(&args.dir, &calib, &robot, &urdf_text, &plan, &options, images)?;
    eprintln!("wrote {} captures of {} to {}", dataset.captures.len(), plan.name, args.dir.display());
    Ok(ExitCode::SUCCESS)
}

fn run_synth_calib(args: &SynthCalibArgs) -> Result<ExitCode> {
    use holesight::synth::board::{
        BoardSetSpec, board_render_options, perturbed_calibration, seeded_board_views, write_calib_dataset,
    };
    let design = load_calib(&args.calib)?;
    let truth = if args.exact { design.clone() } else { perturbed_calibration(&design, args.seed) };
    let spec =
        BoardSetSpec { target_views: args.target_views, plane_views: args.plane_views, ..BoardSetSpec::default() };
    let views = seeded_board_views(&truth, &spec, args.seed);
    write_calib_dataset(&args.dir, &design, &truth, &spec.target(), &views, &board_render_options(args.seed))
        .with_context(|| format!("calibration dataset {}", args.dir.display()))?;
    eprintln!("wrote {} views to {} (truth in truth.json)", views.len(), args.dir.display());
    Ok(ExitCode::SUCCESS)
}

/// The dataset, with the pose uncertainty of `--robot-report` when given.
fn open_replayer(args: &ReplayArgs) -> Result<holesight::replay::Replayer> {
    let mut replayer = holesight::replay::Replayer::open(&args.dataset)?;
    if let Some(report) = &args.robot_report {
        if replayer.robot().is_none() {
            bail!("--robot-report: the dataset {} has no robot", args.dataset.display());
        }
        replayer.set_pose_uncertainty(holesight::dataset::read_pose_uncertainty(report).map_err(anyhow::Error::msg)?);
    }
    Ok(replayer)
}

fn run_replay(args: &ReplayArgs) -> Result<ExitCode> {
    use holesight::replay::{ReplayOptions, format_tables, render_html};
    use std::io::IsTerminal;
    use std::sync::atomic::{AtomicUsize, Ordering};
    let replayer = open_replayer(args)?;
    for w in replayer.warnings() {
        eprintln!("warning: {w}");
    }
    let total = replayer.dataset.dataset.captures.len();
    let done = AtomicUsize::new(0);
    // A bar on a terminal; one line per capture otherwise (logs, CI and the tests read them).
    let bar = if std::io::stderr().is_terminal() {
        let style = indicatif::ProgressStyle::with_template("[{bar:30}] {pos}/{len} {msg}")?.progress_chars("#> ");
        let bar = indicatif::ProgressBar::with_draw_target(Some(total as u64), indicatif::ProgressDrawTarget::stderr());
        bar.set_style(style);
        Some(bar)
    } else {
        None
    };
    let progress = |c: &holesight::replay::ReportCapture| {
        let k = done.fetch_add(1, Ordering::SeqCst) + 1;
        let status = if c.outcome.ok {
            "ok".to_string()
        } else {
            format!("not measured: {}", c.outcome.error.as_deref().unwrap_or(""))
        };
        match &bar {
            Some(bar) => {
                if !c.outcome.ok {
                    bar.println(format!("{} {status}", c.id));
                }
                bar.set_message(c.id.clone());
                bar.inc(1);
            }
            None => eprintln!("{k}/{total} {} {status}", c.id),
        }
    };
    let options = ReplayOptions {
        measure: MeasureOptions { method: args.method, ..MeasureOptions::default() },
        gauge_study: args.tolerance_mm.filter(|_| args.gauge_study),
    };
    let report = replayer.replay(&options, &progress);
    if let Some(bar) = &bar {
        bar.finish();
    }
    print!("{}", format_tables(&report));
    println!(
        "replayed {} captures in {:.2} s on {} threads: {:.1} ms per capture (median measurement {:.2} ms, decode {:.2} ms)",
        report.captures.len(),
        report.timing.total_s,
        report.timing.threads,
        report.timing.per_capture_ms,
        report.timing.median_measure_ms,
        report.timing.median_decode_ms
    );
    if let Some(path) = &args.report {
        std::fs::write(path, serde_json::to_string_pretty(&report)? + "\n")
            .with_context(|| format!("report {}", path.display()))?;
    }
    if let Some(path) = &args.html {
        let truths = replayer
            .dataset
            .dataset
            .captures
            .iter()
            .filter_map(|c| c.truth.clone().map(|t| (c.feature.clone(), t)))
            .collect();
        std::fs::write(path, render_html(&report, &truths))
            .with_context(|| format!("HTML report {}", path.display()))?;
    }
    if let Some(limit) = args.fail_over_um {
        let failed = over_limit(&replayer, &report, limit);
        if !failed.is_empty() {
            eprintln!("over {limit} um or not measured: {}", failed.join("; "));
            return Ok(ExitCode::from(1));
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// The captures whose 3D centre error exceeds `limit_um`, or that have truth and were not
/// measured.
fn over_limit(
    replayer: &holesight::replay::Replayer,
    report: &holesight::replay::Report,
    limit_um: f64,
) -> Vec<String> {
    let truths: std::collections::HashSet<&str> =
        replayer.dataset.dataset.captures.iter().filter(|c| c.truth.is_some()).map(|c| c.id.as_str()).collect();
    report
        .captures
        .iter()
        .filter_map(|c| match c.center_error_um() {
            Some(e) if e > limit_um => Some(format!("{}: 3D centre error {e:.2} um", c.id)),
            None if truths.contains(c.id.as_str()) => Some(format!("{}: not measured", c.id)),
            _ => None,
        })
        .collect()
}

/// Reads the settings (file, environment, flags) and everything they point at, and checks
/// them against each other.
fn load_settings(config: Option<&Path>, overrides: &Overrides) -> Result<(Settings, Loaded)> {
    let settings = Settings::load(config, overrides)?;
    let sensor_toml = read_setting_file("sensor", "sensor calibration", &settings.sensor)?;
    let calib = SensorCalibration::from_toml(&sensor_toml, &settings.sensor.display().to_string())?;
    for w in &calib.warnings {
        tracing::warn!("{}: {w}", settings.sensor.display());
    }
    settings.check_against(calib.camera.width, calib.camera.height)?;
    let urdf = read_setting_file("urdf", "URDF", &settings.urdf)?;
    let model = holesight::robot::UrdfModel::from_str(&urdf, &settings.urdf.display().to_string())?;
    // A misspelt link is named with its setting and where that came from.
    settings.check_links(&|link| model.has_link(link))?;
    let links = &settings.links;
    let mut robot = Robot::from_model(model, &links.base_link, &links.sensor_link, &links.flange_link)?;
    if let Some(report) = &settings.robot_report {
        let pose = holesight::dataset::read_pose_uncertainty(report)
            .map_err(|e| anyhow::anyhow!("{e} (setting `robot_report`)"))?;
        tracing::info!(
            "pose uncertainty from {}: {:.1} um per coordinate, {:.4} deg per axis",
            report.display(),
            pose.center_um,
            pose.normal_deg
        );
        robot.pose_uncertainty = Some(pose);
    }
    let plan_toml = read_setting_file("features", "feature plan", &settings.features)?;
    let plan = holesight::plan::FeaturePlan::from_toml(&plan_toml, &settings.features.display().to_string())?;
    Ok((settings, Loaded { calib, robot, plan, calibration: StoredCalibration { sensor_toml, urdf } }))
}

/// Reads the file a setting names; the error names the setting and the file.
fn read_setting_file(key: &str, what: &str, path: &Path) -> Result<String> {
    std::fs::read_to_string(path).with_context(|| format!("{what} {} (setting `{key}`)", path.display()))
}

/// The files the settings point at.
struct Loaded {
    calib: SensorCalibration,
    robot: Robot,
    plan: holesight::plan::FeaturePlan,
    calibration: StoredCalibration,
}

fn run_serve(args: &ServeArgs) -> Result<ExitCode> {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()))
        .with_writer(std::io::stderr)
        .init();
    let overrides = Overrides { bind: args.bind.clone(), database: args.database.clone() };
    let (settings, loaded) = load_settings(args.config.as_deref(), &overrides)?;
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build()?;
    runtime.block_on(serve(settings, loaded))?;
    Ok(ExitCode::SUCCESS)
}

async fn serve(settings: Settings, loaded: Loaded) -> Result<()> {
    let (store, images) =
        open_history(&settings.database_location, settings.images_dir.as_deref(), OpenMode::Migrate).await?;
    let calibration_hash = holesight::store::sha256_hex(&[
        loaded.calibration.sensor_toml.as_bytes(),
        &[0],
        loaded.calibration.urdf.as_bytes(),
    ]);
    store.put_calibration(&calibration_hash, &loaded.calibration).await?;
    let inspector = Arc::new(Inspector::new(InspectorParts {
        calib: loaded.calib,
        robot: loaded.robot,
        plan: loaded.plan,
        calibration_hash,
        store,
        images,
        limits: Limits {
            workers: settings.workers,
            request_timeout: settings.request_timeout,
            max_image_pixels: settings.max_image_pixels,
        },
        gates: settings.gates,
    }));
    // What a crash left behind (images written before their row, temporary files) goes
    // before the first request; a sweep that fails is logged, not fatal.
    match inspector.sweep_orphans().await {
        Ok(0) => {}
        Ok(n) => tracing::warn!(removed = n, "files left by a crash removed from the image folder"),
        Err(e) => tracing::error!(error = %e, "orphan image sweep"),
    }
    let listener =
        tokio::net::TcpListener::bind(settings.bind).await.with_context(|| format!("binding {}", settings.bind))?;
    let local = listener.local_addr()?;
    let retention = (settings.image_retention, settings.inspection_retention);
    let pruning = tokio::spawn(upkeep(Arc::clone(&inspector), retention, settings.prune_interval));
    let state = Arc::new(holesight::api::AppState {
        inspector: Arc::clone(&inspector),
        tokens: settings.tokens.clone(),
        max_body_bytes: settings.max_body_bytes,
        metrics: Default::default(),
    });
    tracing::info!(%local, workers = settings.workers.get(), "serving");
    println!("listening on http://{local}");
    use std::io::Write;
    std::io::stdout().flush()?;
    holesight::api::serve(listener, state, shutdown_signal()).await?;
    pruning.abort();
    // Closing the pool checkpoints the WAL, so that a clean stop leaves one database file.
    inspector.close().await;
    Ok(())
}

/// Deletes images older than the retention, at start-up and then on an interval.
/// The history's upkeep, now and then every `every`: partitions ahead, retention.
async fn upkeep(
    inspector: Arc<Inspector>,
    (image_keep, inspection_keep): (std::time::Duration, Option<std::time::Duration>),
    every: std::time::Duration,
) {
    let mut tick = tokio::time::interval(every);
    loop {
        tick.tick().await;
        match inspector.upkeep(image_keep, inspection_keep).await {
            Ok((images, inspections)) => tracing::info!(images, inspections, "upkeep: removed after retention"),
            Err(e) => tracing::error!(error = %e, "upkeep"),
        }
    }
}

/// Opens the history and its images: a SQLite file with its image folder, or a PostgreSQL
/// database with its images in the database unless a (shared) folder is named.
async fn open_history(
    location: &DatabaseLocation,
    images_dir: Option<&Path>,
    mode: OpenMode,
) -> Result<(Arc<dyn InspectionStore>, Images)> {
    let folder = |dir: &Path| {
        let images = match mode {
            OpenMode::Migrate => ImageStore::open(dir),
            OpenMode::ReadOnly => ImageStore::existing(dir),
        };
        images.map(Images::Folder).with_context(|| format!("image folder {}", dir.display()))
    };
    let images_dir = images_dir.map(Path::to_path_buf).or_else(|| location.default_images_dir());
    match location {
        DatabaseLocation::Sqlite(path) => {
            let store = SqliteStore::open(path, mode).await?;
            let dir = images_dir.context("a SQLite history has an image folder")?;
            Ok((Arc::new(store), folder(&dir)?))
        }
        DatabaseLocation::Postgres(url) => {
            let store = open_postgres(url, mode).await?;
            let images = match images_dir {
                Some(dir) => folder(&dir)?,
                None => Images::Database(store.clone()),
            };
            Ok((Arc::new(store), images))
        }
    }
}

/// Opens the history without its images (for the commands that read numbers only).
async fn open_store(location: &DatabaseLocation, mode: OpenMode) -> Result<Arc<dyn InspectionStore>> {
    Ok(match location {
        DatabaseLocation::Sqlite(path) => Arc::new(SqliteStore::open(path, mode).await?),
        DatabaseLocation::Postgres(url) => Arc::new(open_postgres(url, mode).await?),
    })
}

async fn open_postgres(url: &str, mode: OpenMode) -> Result<PgStore> {
    PgStore::open(url, mode).await.with_context(|| format!("database {}", shown_url(url)))
}

async fn shutdown_signal() {
    let ctrl_c = tokio::signal::ctrl_c();
    #[cfg(unix)]
    {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut term) => tokio::select! { _ = ctrl_c => {}, _ = term.recv() => {} },
            Err(e) => {
                tracing::error!(error = %e, "no SIGTERM handler; stopping on Ctrl-C only");
                let _ = ctrl_c.await;
            }
        }
    }
    #[cfg(not(unix))]
    let _ = ctrl_c.await;
    tracing::info!("shutting down after the requests in flight");
}

fn run_export(args: &ExportArgs) -> Result<ExitCode> {
    let overrides = Overrides { bind: None, database: args.database.clone() };
    let mut settings = Settings::load(args.config.as_deref(), &overrides)?;
    if let Some(images) = &args.images {
        settings.images_dir = Some(images.clone());
    }
    let filter = holesight::store::Filter {
        feature: args.feature.clone(),
        window: window_of(&args.since, &args.until)?,
        ..Default::default()
    };
    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
    let summary = runtime.block_on(async {
        let (store, images) =
            open_history(&settings.database_location, settings.images_dir.as_deref(), OpenMode::ReadOnly).await?;
        let summary = holesight::app::export::export(&*store, &images, &filter, &settings.links, &args.dir).await;
        store.close().await;
        Ok::<_, anyhow::Error>(summary?)
    })?;
    for id in &summary.images_gone {
        eprintln!("warning: inspection {id}: images no longer kept, left out");
    }
    for (dir, n) in &summary.datasets {
        eprintln!("wrote {n} captures to {}", dir.display());
    }
    if summary.datasets.is_empty() {
        eprintln!("no stored inspection matched");
    }
    Ok(ExitCode::SUCCESS)
}

/// Parses `--since` / `--until`.
fn window_of(since: &Option<String>, until: &Option<String>) -> Result<holesight::store::TimeWindow> {
    holesight::store::TimeWindow::parse(since.as_deref(), until.as_deref())
        .map_err(|(name, e)| anyhow::anyhow!("--{name}: {e}"))
}

fn run_spc(args: &SpcArgs) -> Result<ExitCode> {
    use holesight::app::{SpcQuery, process, spc_text};
    let overrides = Overrides { bind: None, database: args.database.clone() };
    let settings = Settings::load(args.config.as_deref(), &overrides)?;
    let plan = holesight::plan::FeaturePlan::load(&settings.features)?;
    let feature = plan.feature(&args.feature).ok_or_else(|| {
        let ids: Vec<&str> = plan.features.iter().map(|f| f.id.as_str()).collect();
        anyhow::anyhow!("feature {:?} is not in {} ({})", args.feature, settings.features.display(), ids.join(", "))
    })?;
    let query =
        SpcQuery::parse(args.characteristic.as_deref(), args.rules.as_deref()).map_err(|e| anyhow::anyhow!("{e}"))?;
    let window = window_of(&args.since, &args.until)?;
    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
    let spc = runtime.block_on(async {
        let store = open_store(&settings.database_location, OpenMode::ReadOnly).await?;
        let spc = process::feature_spc(&*store, feature, &window, &query).await;
        store.close().await;
        Ok::<_, anyhow::Error>(spc?)
    })?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&spc)?);
    } else {
        print!("{}", spc_text::render(&spc, args.last));
    }
    Ok(ExitCode::SUCCESS)
}

/// A database given on the command line.
fn database_arg(flag: &str, text: &str) -> Result<DatabaseLocation> {
    DatabaseLocation::parse(text).map_err(|e| anyhow::anyhow!("{flag}: {e}"))
}

fn run_db_migrate(args: &DbMigrateArgs) -> Result<ExitCode> {
    let location = database_arg("--database", &args.database)?;
    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
    let version = runtime.block_on(async {
        let store = open_store(&location, OpenMode::Migrate).await?;
        let version = store.schema_version().await;
        store.close().await;
        Ok::<_, anyhow::Error>(version?)
    })?;
    println!("database at schema version {version}");
    Ok(ExitCode::SUCCESS)
}

fn run_db_copy(args: &DbCopyArgs) -> Result<ExitCode> {
    let (from, to) = (database_arg("--from", &args.from)?, database_arg("--to", &args.to)?);
    if from == to {
        bail!("--from and --to are the same database");
    }
    let plan = args.features.as_deref().map(holesight::plan::FeaturePlan::load).transpose()?;
    let runtime = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build()?;
    let summary = runtime.block_on(async {
        let (source, source_images) = open_history(&from, args.from_images.as_deref(), OpenMode::ReadOnly).await?;
        let (target, target_images) = open_history(&to, args.to_images.as_deref(), OpenMode::Migrate).await?;
        let progress = |n: usize| {
            if n % 1000 == 0 {
                eprintln!("{n} inspections");
            }
        };
        let summary =
            holesight::app::copy::copy((&*source, &source_images), (&*target, &target_images), &progress).await;
        source.close().await;
        let realigned = match (&summary, &plan) {
            (Ok(_), Some(plan)) => Some(holesight::app::alignment::realign_all(&*target, plan).await),
            _ => None,
        };
        target.close().await;
        Ok::<_, anyhow::Error>((summary?, realigned.transpose()?))
    })?;
    let (summary, realigned) = summary;
    let s = &summary;
    println!(
        "{} inspections in the source: {} copied, {} already in the target; {} calibrations, {} images copied{}",
        s.inspections,
        s.copied,
        s.present,
        s.calibrations,
        s.images,
        if s.images_gone > 0 {
            format!(", {} images no longer kept by the source", s.images_gone)
        } else {
            String::new()
        }
    );
    println!(
        "verified: {} inspections (record and body) and {} images (sha256) in the target",
        s.verified_inspections, s.verified_images
    );
    if let Some((serials, aligned)) = realigned {
        println!("part alignment: {serials} part serials in the target, {aligned} of them aligned");
    }
    Ok(ExitCode::SUCCESS)
}

fn run_calibrate_sensor(args: &CalibrateSensorArgs) -> Result<ExitCode> {
    use holesight::calibrate::{SensorOptions, calibrate_sensor, report};
    let started = std::time::Instant::now();
    let input = report::read_input(&args.dir).map_err(|e| anyhow::anyhow!(e))?;
    let options = SensorOptions {
        k3: args.k3,
        validate: !args.no_validate,
        max_reprojection_rms_px: args.max_reprojection_px,
        max_laser_rms_um: args.max_laser_um,
    };
    let result = calibrate_sensor(&input, &options);
    let date = holesight::time::UtcTime::now().to_stored();
    let elapsed_ms = started.elapsed().as_secs_f64() * 1000.0;
    let report = report::report(&input, &result, &date, elapsed_ms);
    let text = report_text(&report, &report.warnings, args.report.as_deref())?;
    let code = match &result {
        Ok(c) => {
            let toml = report::calibration_toml(c, &input.name, &date).map_err(|e| anyhow::anyhow!(e))?;
            std::fs::write(&args.out, toml).with_context(|| format!("calibration {}", args.out.display()))?;
            ExitCode::SUCCESS
        }
        Err(refused) => {
            eprintln!("error: calibration refused: {}", refused.refusal);
            ExitCode::from(1)
        }
    };
    println!("{text}");
    Ok(code)
}

/// A calibration report as JSON, written to `path` when given, its warnings printed once.
fn report_text(report: &impl serde::Serialize, warnings: &[String], path: Option<&Path>) -> Result<String> {
    let text = serde_json::to_string_pretty(report)?;
    if let Some(path) = path {
        std::fs::write(path, text.clone() + "\n").with_context(|| format!("report {}", path.display()))?;
    }
    for w in warnings {
        eprintln!("warning: {w}");
    }
    Ok(text)
}

fn run_calibrate_robot(args: &CalibrateRobotArgs) -> Result<ExitCode> {
    use holesight::calibrate::robot::{RobotOptions, calibrate_robot};
    use holesight::calibrate::robot_report::{corrected_urdf, read_robot_input, robot_report};
    let started = std::time::Instant::now();
    let dataset = read_robot_input(&args.dataset).map_err(|e| anyhow::anyhow!(e))?;
    let options =
        RobotOptions { params: args.params, validate_fraction: args.validate_fraction, ..RobotOptions::default() };
    let result = calibrate_robot(&dataset.input, &options);
    let date = holesight::time::UtcTime::now().to_stored();
    let elapsed_ms = started.elapsed().as_secs_f64() * 1000.0;
    // The URDF first: a report never says ok for a file that could not be made.
    let urdf = result.as_ref().ok().map(|c| corrected_urdf(&dataset, c, &options, &date)).transpose();
    let urdf = urdf.map_err(|e| anyhow::anyhow!(e))?;
    let report = robot_report(&dataset, &options, &result, &date, elapsed_ms);
    let text = report_text(&report, &report.warnings, args.report.as_deref())?;
    if let Err(refused) = &result {
        eprintln!("error: calibration refused: {}", refused.refusal);
        println!("{text}");
        return Ok(ExitCode::from(1));
    }
    if let Some(urdf) = urdf {
        std::fs::write(&args.out, urdf).with_context(|| format!("URDF {}", args.out.display()))?;
    }
    if let Some(v) = &report.validation {
        eprintln!(
            "held-out poses ({}): base-frame centre error {:.1} um RMS / {:.1} max before, {:.1} / {:.1} after",
            v.n, v.before_um_rms, v.before_um_max, v.center_err_um_rms, v.center_err_um_max
        );
    }
    let code = ExitCode::SUCCESS;
    println!("{text}");
    Ok(code)
}

fn main() -> ExitCode {
    holesight::memory::keep_freed_memory();
    let cli = Cli::parse();
    let result = match &cli.command {
        Command::Measure(args) => run_measure(args),
        Command::Fk(args) => run_fk(args),
        Command::Synth(SynthCommand::Plate(args)) => run_synth_plate(args),
        Command::Synth(SynthCommand::GaugeBlock(args)) => run_synth_gauge(args),
        Command::Synth(SynthCommand::Calib(args)) => run_synth_calib(args),
        Command::Replay(args) => run_replay(args),
        Command::Serve(args) => run_serve(args),
        Command::Export(args) => run_export(args),
        Command::Spc(args) => run_spc(args),
        Command::Db(DbCommand::Migrate(args)) => run_db_migrate(args),
        Command::Db(DbCommand::Copy(args)) => run_db_copy(args),
        Command::Calibrate(CalibrateCommand::Sensor(args)) => run_calibrate_sensor(args),
        Command::Calibrate(CalibrateCommand::Robot(args)) => run_calibrate_robot(args),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {}", causes(&e));
            ExitCode::from(2)
        }
    }
}

/// An error and its causes, each said once (a cause whose text its error already quotes, as
/// sqlx's and the store's do, is not repeated).
fn causes(e: &anyhow::Error) -> String {
    let mut out = String::new();
    for cause in e.chain() {
        let text = cause.to_string();
        if !out.contains(&text) {
            if !out.is_empty() {
                out.push_str(": ");
            }
            out.push_str(&text);
        }
    }
    out
}
