//! `holesight`: the command line. Configuration, wiring and output; the only user of anyhow.

use anyhow::{Context, Result, bail};
use clap::{Args, Parser, Subcommand};
use holesight::calib::SensorCalibration;
use holesight::dataset::Frame;
use holesight::measure::record::{CaptureOutcome, DEFAULT_MAX_PIXELS, measure_capture};
use holesight::measure::{MeasureOptions, Method};
use holesight::robot::{PoseConventions, Robot, RobotPose};
use nalgebra::Point2;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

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
    /// Run the inspection service (HTTP API, SQLite history).
    Serve(ServeArgs),
    /// Write stored inspections as a gauge dataset (images, poses and the calibration they were
    /// measured with), so production captures can be replayed.
    Export(ExportArgs),
}

#[derive(Args)]
struct ExportArgs {
    /// Output dataset folder.
    dir: PathBuf,
    /// SQLite database of the service.
    #[arg(long, default_value = "data/holesight.db")]
    database: PathBuf,
    /// Folder of the stored images (default: images/ beside the database).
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
struct ServeArgs {
    /// Settings file (TOML, see README); environment variables HOLESIGHT_BIND, HOLESIGHT_DATABASE,
    /// HOLESIGHT_IMAGES and HOLESIGHT_WORKERS override it.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Address to bind, overriding the settings (port 0 picks a free port).
    #[arg(long)]
    bind: Option<String>,
    /// SQLite database, overriding the settings.
    #[arg(long)]
    database: Option<PathBuf>,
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
}

#[derive(Args, Clone)]
struct RobotArgs {
    /// Robot URDF with the sensor mount as a fixed joint (metres, radians).
    #[arg(long)]
    urdf: Option<PathBuf>,
    /// Base link of the chain.
    #[arg(long, default_value = "base_link")]
    base_link: String,
    /// Sensor link (the camera optical frame).
    #[arg(long, default_value = "sensor_optical_frame")]
    sensor_link: String,
    /// Flange link (for flange poses and base_from_flange).
    #[arg(long, default_value = "tool0")]
    flange_link: String,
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
                Some(RobotPose::FlangePose(serde_json::from_str(f).context("--flange-pose: not a flange pose")?))
            }
            _ => None,
        })
    }

    fn robot(&self) -> Result<Option<Robot>> {
        self.urdf
            .as_ref()
            .map(|path| Robot::load(path, &self.base_link, &self.sensor_link, &self.flange_link))
            .transpose()
            .map_err(Into::into)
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
}

#[derive(Args)]
struct SynthGaugeArgs {
    /// Output dataset folder.
    dir: PathBuf,
    /// Feature plan with the nominal holes (base frame).
    #[arg(long, default_value = "calib/features.toml")]
    plan: PathBuf,
    /// Sensor calibration.
    #[arg(long, default_value = "calib/sensor.toml")]
    calib: PathBuf,
    /// Robot URDF with the sensor mount.
    #[arg(long, default_value = "calib/robot.urdf")]
    urdf: PathBuf,
    /// Base link of the chain.
    #[arg(long, default_value = "base_link")]
    base_link: String,
    /// Sensor link.
    #[arg(long, default_value = "sensor_optical_frame")]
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
    let frames = match (&robot, &pose) {
        (Some(robot), Some(pose)) => Some(robot.frames(pose).map_err(|e| {
            holesight::measure::MeasureError::new(
                holesight::measure::Stage::Robot,
                holesight::measure::ErrorKind::BadPose,
                e.to_string(),
            )
        })),
        _ => None,
    };
    let result = frames
        .transpose()
        .and_then(|frames| measure_capture(&calib, frames.as_ref(), &laser, &led, &options, DEFAULT_MAX_PIXELS));
    let frame = if pose.is_some() { Frame::Base } else { Frame::Sensor };
    let code = match &result {
        Ok(captured) => {
            if let Some(path) = &args.overlay {
                let png = holesight::measure::overlay::draw_measurement(
                    &captured.laser,
                    &captured.led,
                    &captured.measurement,
                )
                .to_png();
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
    let outcome = CaptureOutcome::from_result(result.map(|c| c.record), frame);
    println!("{}", serde_json::to_string_pretty(&outcome)?);
    Ok(code)
}

fn run_fk(args: &FkArgs) -> Result<ExitCode> {
    let Some(robot) = args.robot.robot()? else { bail!("fk needs --urdf") };
    let Some(pose) = args.robot.pose()? else { bail!("fk needs --joints, --joints-deg or --flange-pose") };
    let frames = robot.frames(&pose)?;
    let mut out = serde_json::json!({
        "base_link": robot.base_link,
        "sensor_link": robot.sensor_link,
        "base_from_sensor": holesight::robot::pose::to_matrix_rows(&frames.base_from_sensor),
        "sensor_pose": PoseConventions::of(&frames.base_from_sensor),
    });
    if let Some(flange) = frames.base_from_flange {
        out["flange_link"] = robot.flange_link.clone().into();
        out["base_from_flange"] = serde_json::to_value(holesight::robot::pose::to_matrix_rows(&flange))?;
        out["flange_pose"] = serde_json::to_value(PoseConventions::of(&flange))?;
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
    let cases = match args.count {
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
            let options = RenderOptions { seed: args.seed, read_noise_dn: args.noise_dn, ..RenderOptions::default() };
            vec![PlateCase { id: "P001".into(), scene, options }]
        }
    };
    let name = args.out.file_name().map(|n| n.to_string_lossy().to_string()).unwrap_or_else(|| "synthetic".into());
    let dataset = write_plate_dataset(&args.out, &name, &calib, &cases)
        .with_context(|| format!("writing {}", args.out.display()))?;
    eprintln!("wrote {} captures to {}", dataset.captures.len(), args.out.display());
    Ok(ExitCode::SUCCESS)
}

fn run_synth_gauge(args: &SynthGaugeArgs) -> Result<ExitCode> {
    use holesight::synth::gauge::{GaugeOptions, write_gauge_dataset};
    let calib = load_calib(&args.calib)?;
    let plan = holesight::plan::FeaturePlan::load(&args.plan)?;
    let urdf_text = std::fs::read_to_string(&args.urdf).with_context(|| format!("URDF {}", args.urdf.display()))?;
    let robot = Robot::from_model(
        holesight::robot::UrdfModel::from_str(&urdf_text, &args.urdf.display().to_string())?,
        &args.base_link,
        &args.sensor_link,
        "tool0",
    )?;
    let mut options = GaugeOptions { poses_per_hole: args.poses, seed: args.seed, ..GaugeOptions::default() };
    for (id, d) in &args.displace {
        options.changes.entry(id.clone()).or_default().displace_mm = *d;
    }
    for (id, r) in &args.resize {
        options.changes.entry(id.clone()).or_default().resize_mm = *r;
    }
    let dataset = write_gauge_dataset(&args.dir, &calib, &robot, &urdf_text, &plan, &options)?;
    eprintln!("wrote {} captures of {} to {}", dataset.captures.len(), plan.name, args.dir.display());
    Ok(ExitCode::SUCCESS)
}

fn run_replay(args: &ReplayArgs) -> Result<ExitCode> {
    use holesight::replay::{ReplayOptions, Replayer, format_tables, render_html};
    use std::io::{IsTerminal, Write};
    use std::sync::atomic::{AtomicUsize, Ordering};
    let replayer = Replayer::open(&args.dataset)?;
    for w in replayer.warnings() {
        eprintln!("warning: {w}");
    }
    let total = replayer.dataset.dataset.captures.len();
    let done = AtomicUsize::new(0);
    let terminal = std::io::stderr().is_terminal();
    let progress = |c: &holesight::replay::ReportCapture| {
        let k = done.fetch_add(1, Ordering::SeqCst) + 1;
        let status = if c.outcome.ok {
            "ok".to_string()
        } else {
            format!("not measured: {}", c.outcome.error.as_deref().unwrap_or(""))
        };
        if terminal {
            let width = 30;
            let filled = width * k / total.max(1);
            eprint!("\r[{}{}] {k}/{total} {:<40}", "#".repeat(filled), " ".repeat(width - filled), c.id);
            if k == total {
                eprintln!();
            }
            let _ = std::io::stderr().flush();
        } else {
            eprintln!("{k}/{total} {} {status}", c.id);
        }
    };
    let options = ReplayOptions { measure: MeasureOptions { method: args.method, ..MeasureOptions::default() } };
    let report = replayer.replay(&options, &progress);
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
        let truths: std::collections::HashSet<&str> =
            replayer.dataset.dataset.captures.iter().filter(|c| c.truth.is_some()).map(|c| c.id.as_str()).collect();
        let failed: Vec<String> = report
            .captures
            .iter()
            .filter_map(|c| {
                let e = c.center_error_um();
                match e {
                    Some(e) if e > limit => Some(format!("{}: 3D centre error {e:.2} um", c.id)),
                    None if truths.contains(c.id.as_str()) => Some(format!("{}: not measured", c.id)),
                    _ => None,
                }
            })
            .collect();
        if !failed.is_empty() {
            eprintln!("over {limit} um or not measured: {}", failed.join("; "));
            return Ok(ExitCode::from(1));
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn run_serve(args: &ServeArgs) -> Result<ExitCode> {
    use holesight::api::config::Config;
    let mut config = Config::load(args.config.as_deref()).map_err(anyhow::Error::msg)?;
    if let Some(b) = &args.bind {
        config.bind = b.clone();
    }
    if let Some(d) = &args.database {
        config.database = d.clone();
    }
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()))
        .with_writer(std::io::stderr)
        .init();
    let addr: std::net::SocketAddr = config.bind.parse().with_context(|| format!("bind address {:?}", config.bind))?;
    if config.tokens.is_empty() && !addr.ip().is_loopback() {
        bail!("no bearer tokens are configured: refusing to bind {addr}, which is not a loopback address");
    }
    let sensor_toml = std::fs::read_to_string(&config.sensor)
        .with_context(|| format!("sensor calibration {}", config.sensor.display()))?;
    let calib = SensorCalibration::from_toml(&sensor_toml, &config.sensor.display().to_string())?;
    for w in &calib.warnings {
        tracing::warn!("{}: {w}", config.sensor.display());
    }
    let urdf = std::fs::read_to_string(&config.urdf).with_context(|| format!("URDF {}", config.urdf.display()))?;
    let robot = Robot::from_model(
        holesight::robot::UrdfModel::from_str(&urdf, &config.urdf.display().to_string())?,
        &config.base_link,
        &config.sensor_link,
        &config.flange_link,
    )?;
    let plan = holesight::plan::FeaturePlan::load(&config.features)?;
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build()?;
    runtime.block_on(async move {
        let store = holesight::store::Store::open(&config.database, &config.images_dir()).await?;
        let pruned = store.prune_images(config.image_retention_days)?;
        let calibration_hash = holesight::store::sha256_hex(&[sensor_toml.as_bytes(), &[0], urdf.as_bytes()]);
        store.put_calibration(&calibration_hash, &sensor_toml, &urdf).await?;
        let listener = tokio::net::TcpListener::bind(addr).await.with_context(|| format!("binding {addr}"))?;
        let local = listener.local_addr()?;
        let workers = config.workers;
        let state = std::sync::Arc::new(holesight::api::AppState {
            calib,
            robot,
            plan,
            store,
            calibration_hash,
            pool: std::sync::Arc::new(tokio::sync::Semaphore::new(workers)),
            inflight: Default::default(),
            metrics: Default::default(),
            config,
        });
        tracing::info!(%local, workers, pruned_images = pruned, "serving");
        println!("listening on http://{local}");
        use std::io::Write;
        let _ = std::io::stdout().flush();
        let shutdown = async {
            let ctrl_c = tokio::signal::ctrl_c();
            #[cfg(unix)]
            {
                let mut term =
                    tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()).expect("SIGTERM handler");
                tokio::select! { _ = ctrl_c => {}, _ = term.recv() => {} }
            }
            #[cfg(not(unix))]
            let _ = ctrl_c.await;
            tracing::info!("shutting down after the requests in flight");
        };
        axum::serve(listener, holesight::api::router(state)).with_graceful_shutdown(shutdown).await?;
        Ok::<_, anyhow::Error>(())
    })?;
    Ok(ExitCode::SUCCESS)
}

fn run_export(args: &ExportArgs) -> Result<ExitCode> {
    use holesight::dataset::{Capture, DATASET_FORMAT, Dataset, DatasetDir, RobotRef};
    let time =
        |name: &str, v: &Option<String>| holesight::time::canonical(name, v.as_deref()).map_err(anyhow::Error::msg);
    let filter = holesight::store::Filter {
        feature: args.feature.clone(),
        since: time("--since", &args.since)?,
        until: time("--until", &args.until)?,
        ..Default::default()
    };
    if !args.database.is_file() {
        bail!("database {} not found", args.database.display());
    }
    let images = args
        .images
        .clone()
        .unwrap_or_else(|| args.database.parent().map(|p| p.join("images")).unwrap_or_else(|| "images".into()));
    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
    let (rows, calibrations, store) = runtime.block_on(async {
        let store = holesight::store::Store::open(&args.database, &images).await?;
        let mut rows = store.list(&filter, i64::MAX).await?;
        rows.reverse();
        let mut calibrations = std::collections::BTreeMap::new();
        for r in &rows {
            if !calibrations.contains_key(&r.record.calibration_hash) {
                if let Some(c) = store.calibration(&r.record.calibration_hash).await? {
                    calibrations.insert(r.record.calibration_hash.clone(), c);
                }
            }
        }
        Ok::<_, anyhow::Error>((rows, calibrations, store))
    })?;
    // One dataset per calibration: a dataset has one sensor file and one URDF.
    let several = calibrations.len() > 1;
    let mut written = 0;
    for (hash, (sensor_toml, urdf)) in &calibrations {
        let dir = if several { args.dir.join(&hash[..12]) } else { args.dir.clone() };
        std::fs::create_dir_all(dir.join("images"))?;
        std::fs::write(dir.join("sensor.toml"), sensor_toml)?;
        std::fs::write(dir.join("robot.urdf"), urdf)?;
        let robot = holesight::robot::UrdfModel::from_str(urdf, "stored URDF")
            .and_then(|m| Robot::from_model(m, "base_link", "sensor_optical_frame", "tool0"))
            .ok();
        let mut captures = Vec::new();
        for r in rows.iter().filter(|r| &r.record.calibration_hash == hash) {
            let meta: serde_json::Value = serde_json::from_str(&r.record.meta_json).unwrap_or_default();
            let (Some(laser), Some(led)) = (store.image(&r.record.laser_sha256), store.image(&r.record.led_sha256))
            else {
                eprintln!("warning: inspection {}: images no longer kept, left out", r.id);
                continue;
            };
            let id = format!("{}-{}", r.record.feature, r.id);
            let (laser_path, led_path) = (format!("images/{id}-laser.png"), format!("images/{id}-led.png"));
            std::fs::write(dir.join(&laser_path), laser)?;
            std::fs::write(dir.join(&led_path), led)?;
            let joints = match (meta.get("joints"), meta.get("joints_deg")) {
                (Some(j), _) => serde_json::from_value(j.clone()).ok(),
                // Degrees as they came become radians for the dataset format (mm stay mm).
                (None, Some(j)) => serde_json::from_value::<BTreeMap<String, f64>>(j.clone())
                    .ok()
                    .and_then(|m| robot.as_ref().map(|robot| robot.joints_from_deg(&m))),
                _ => None,
            };
            let flange_pose = meta.get("flange_pose").and_then(|f| serde_json::from_value(f.clone()).ok());
            captures.push(Capture {
                id,
                feature: r.record.feature.clone(),
                laser_image: laser_path,
                led_image: led_path,
                joints,
                flange_pose,
                truth: None,
            });
        }
        written += captures.len();
        let dataset = Dataset {
            format: DATASET_FORMAT.into(),
            name: format!("holesight-export-{}", &hash[..12]),
            sensor: "sensor.toml".into(),
            robot: Some(RobotRef {
                urdf: "robot.urdf".into(),
                base_link: "base_link".into(),
                sensor_link: "sensor_optical_frame".into(),
            }),
            captures,
        };
        DatasetDir::write_json(&dir, &dataset)?;
        eprintln!("wrote {} captures to {}", dataset.captures.len(), dir.display());
    }
    if written == 0 {
        eprintln!("no stored inspection matched");
    }
    Ok(ExitCode::SUCCESS)
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match &cli.command {
        Command::Measure(args) => run_measure(args),
        Command::Fk(args) => run_fk(args),
        Command::Synth(SynthCommand::Plate(args)) => run_synth_plate(args),
        Command::Synth(SynthCommand::GaugeBlock(args)) => run_synth_gauge(args),
        Command::Replay(args) => run_replay(args),
        Command::Serve(args) => run_serve(args),
        Command::Export(args) => run_export(args),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}
