//! Crash safety: the real `holesight serve` on 127.0.0.1 and a fresh SQLite file, four client
//! threads posting rendered captures with unique request ids, and the server killed with
//! SIGKILL at seeded random moments and restarted on the same files, while the clients retry
//! every unanswered request with its request id. At the end every acknowledged inspection is
//! stored exactly once with the body it was acknowledged with and its images readable, no
//! request id is stored twice, `PRAGMA integrity_check` is ok, and no image or temporary file
//! is left without its row once the start-up sweep has run.

mod common;

use common::captures::{POSES, ph001};
use common::http::{Server, config_file, multipart, request_at};
use common::{SplitMix, png_with_text};
use std::collections::{BTreeMap, HashSet};
use std::path::Path;
use std::sync::RwLock;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::Duration;

const SEED: u64 = 0x5eed_c0de_2026;
const KILLS: usize = 12;
const CLIENTS: usize = 4;
/// The server's request time limit: the in-flight window of the orphan sweep.
const REQUEST_TIMEOUT_S: u64 = 3;

/// What the clients and the killer share.
#[derive(Default)]
struct Shared {
    /// The live server's address (it changes at each restart: port 0).
    addr: RwLock<String>,
    /// Set when the kills are over: the clients finish the request at hand and stop.
    stop: AtomicBool,
    /// Requests sent again after a failed connection or a cut-short answer.
    retries: AtomicUsize,
}

/// An acknowledged inspection: (cell, request id) and the 201 body.
type Acked = ((String, String), Vec<u8>);

/// What one cell saw.
#[derive(Default)]
struct CellLog {
    acked: Vec<Acked>,
    /// Requests given up after a failed connection (a cell that moved on): each may or may not
    /// have been stored, and its images may be left without a row.
    abandoned: Vec<(String, String)>,
}

/// One cell: posts until told to stop, each request until it is answered, except that one failed
/// connection in eight gives the request up. Every request carries images of its own (a
/// `tEXt` chunk naming it), so that each writes new image files.
fn cell(k: usize, shared: &Shared) -> CellLog {
    let c = ph001();
    let (cell, mut log) = (format!("cell-{k}"), CellLog::default());
    let mut rng = SplitMix(SEED ^ k as u64);
    for n in 0.. {
        if shared.stop.load(Ordering::SeqCst) {
            break;
        }
        let (request_id, pose) = (format!("r{n}"), (k + n) % POSES);
        let meta = c.meta(pose, &request_id, &cell, &format!("S-{k}-{n}"));
        let (laser, led) = (png_with_text(&c.laser[pose], &meta_text(&meta)), png_with_text(&c.led[pose], &request_id));
        let (content_type, body) = multipart(&[("laser", &laser), ("led", &led), ("meta", &meta)]);
        loop {
            let addr = shared.addr.read().unwrap().clone();
            match request_at(&addr, "POST", "/v1/inspections", &[("Content-Type", &content_type)], &body) {
                Ok(r) if r.status == 201 => {
                    log.acked.push(((cell.clone(), request_id), r.body));
                    break;
                }
                Ok(r) if r.status == 503 => std::thread::sleep(Duration::from_millis(20)),
                Ok(r) => panic!("{cell} {request_id}: {} {}", r.status, r.text()),
                Err(_) if rng.next() % 8 == 0 => {
                    log.abandoned.push((cell.clone(), request_id));
                    break;
                }
                Err(_) => {
                    shared.retries.fetch_add(1, Ordering::SeqCst);
                    std::thread::sleep(Duration::from_millis(20));
                }
            }
        }
    }
    log
}

fn meta_text(meta: &[u8]) -> String {
    String::from_utf8_lossy(meta).into_owned()
}

/// Kills the server `KILLS` times at seeded moments, restarting it on the same files.
fn kill_and_restart(config: &Path, db: &Path, shared: &Shared, mut server: Server) -> Server {
    let mut rng = SplitMix(SEED);
    for _ in 0..KILLS {
        std::thread::sleep(Duration::from_millis(rng.below(150, 700)));
        drop(server); // SIGKILL, and waits for it
        server = Server::start(config, db);
        *shared.addr.write().unwrap() = server.addr.clone();
    }
    server
}

/// Files a crash could have left (an image without its row and a temporary file, an hour
/// old), and an image without its row written just now; returns (old, young).
fn plant_orphans(images: &Path) -> (Vec<std::path::PathBuf>, std::path::PathBuf) {
    let hour_ago = std::time::SystemTime::now() - Duration::from_secs(3600);
    let file = |name: &str, sha_of: &[u8], modified: std::time::SystemTime| {
        let sha = holesight::store::sha256_hex(&[sha_of]);
        let path = images.join(&sha[..2]).join(name.replace("SHA", &sha));
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(&path, sha_of).unwrap();
        std::fs::File::options().append(true).open(&path).unwrap().set_modified(modified).unwrap();
        path
    };
    let old = vec![file("SHA.img", b"orphan", hour_ago), file(".incoming-crashed.tmp", b"half", hour_ago)];
    (old, file("SHA.img", b"young orphan", std::time::SystemTime::now()))
}

/// Every file of the image folder: (file name, bytes).
fn image_files(images: &Path) -> Vec<(String, Vec<u8>)> {
    let mut files = Vec::new();
    for shard in std::fs::read_dir(images).unwrap() {
        for f in std::fs::read_dir(shard.unwrap().path()).unwrap() {
            let f = f.unwrap();
            files.push((f.file_name().to_string_lossy().into_owned(), std::fs::read(f.path()).unwrap()));
        }
    }
    files
}

/// A stored row: (cell, request id) and (response body, laser sha, led sha).
type Row = ((String, String), (String, String, String));

/// The stored rows, with the integrity check's answer.
fn stored_rows(db: &Path) -> (Vec<Row>, String) {
    use sqlx::{Connection, Row};
    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    runtime.block_on(async {
        let mut conn = sqlx::SqliteConnection::connect(&format!("sqlite:{}", db.display())).await.unwrap();
        let integrity: String = sqlx::query_scalar("PRAGMA integrity_check").fetch_one(&mut conn).await.unwrap();
        let rows = sqlx::query("SELECT cell, request_id, response_json, laser_sha256, led_sha256 FROM inspections")
            .fetch_all(&mut conn)
            .await
            .unwrap();
        let rows = rows.iter().map(|r| ((r.get(0), r.get(1)), (r.get(2), r.get(3), r.get(4)))).collect();
        (rows, integrity)
    })
}

#[test]
fn acknowledged_inspections_survive_sigkill_exactly_once() {
    let dir = common::temp_dir("crash");
    let (db, images) = (dir.join("h.db"), dir.join("images"));
    let config = config_file(
        &dir,
        &format!("workers = 2\nmax_body_mib = 8\nrequest_timeout_s = {REQUEST_TIMEOUT_S}\nimages_dir = {:?}\n", images),
    );
    let _ = ph001(); // rendered before the clock of the kills starts
    let server = Server::start(&config, &db);
    let shared = Shared { addr: RwLock::new(server.addr.clone()), ..Shared::default() };
    let (server, logs) = std::thread::scope(|s| {
        let cells: Vec<_> = (0..CLIENTS)
            .map(|k| {
                s.spawn({
                    let shared = &shared;
                    move || cell(k, shared)
                })
            })
            .collect();
        let server = kill_and_restart(&config, &db, &shared, server);
        shared.stop.store(true, Ordering::SeqCst);
        let logs: Vec<CellLog> = cells.into_iter().map(|h| h.join().unwrap()).collect();
        (server, logs)
    });
    let acked: Vec<Acked> = logs.iter().flat_map(|l| l.acked.iter().cloned()).collect();
    let abandoned: HashSet<(String, String)> = logs.iter().flat_map(|l| l.abandoned.iter().cloned()).collect();
    println!(
        "crash test: seed {SEED:#x}, {KILLS} SIGKILLs under {CLIENTS} clients, {} inspections acknowledged, {} requests sent again, {} given up",
        acked.len(),
        shared.retries.load(Ordering::SeqCst),
        abandoned.len()
    );
    // A clean stop, and a last start once the in-flight window has passed: its sweep runs.
    std::thread::sleep(Duration::from_secs(REQUEST_TIMEOUT_S) + Duration::from_millis(500));
    server.stop();
    let (old, young) = plant_orphans(&images);
    let server = Server::start(&config, &db);
    for p in &old {
        assert!(!p.exists(), "{} is older than the window and no row refers to it: swept", p.display());
    }
    assert!(young.exists(), "a file younger than the window is kept (a live request may still refer to it)");
    std::fs::remove_file(&young).unwrap();
    check_stored(&db, &images, &acked, &abandoned);
    for (_, body) in acked.iter().step_by(7) {
        let id = serde_json::from_slice::<serde_json::Value>(body).unwrap()["id"].as_i64().unwrap();
        let laser = server.request("GET", &format!("/v1/inspections/{id}/images/laser"), &[], &[]);
        assert_eq!(laser.status, 200, "inspection {id}'s laser image: {}", laser.text());
    }
    server.stop();
}

/// The acknowledged inspections with their bodies, at most the abandoned ones besides, their
/// images and nothing else.
fn check_stored(db: &Path, images: &Path, acked: &[Acked], abandoned: &HashSet<(String, String)>) {
    let (rows, integrity) = stored_rows(db);
    assert_eq!(integrity, "ok");
    let by_key: BTreeMap<_, _> = rows.iter().cloned().collect();
    assert_eq!(by_key.len(), rows.len(), "a request id stored twice");
    assert!(acked.len() >= KILLS, "too few inspections acknowledged to prove anything: {}", acked.len());
    let unacknowledged: Vec<_> =
        by_key.keys().filter(|k| !acked.iter().any(|(a, _)| a == *k) && !abandoned.contains(*k)).collect();
    assert!(unacknowledged.is_empty(), "stored but neither acknowledged nor given up: {unacknowledged:?}");
    for (key, body) in acked {
        let (stored_body, _, _) = by_key.get(key).unwrap_or_else(|| panic!("{key:?} acknowledged but not stored"));
        assert_eq!(stored_body.as_bytes(), body.as_slice(), "{key:?}: stored body differs from the acknowledged one");
    }
    let referenced: HashSet<String> = rows.iter().flat_map(|(_, (_, l, e))| [l.clone(), e.clone()]).collect();
    let files = image_files(images);
    for (name, bytes) in &files {
        let sha = name.strip_suffix(".img").unwrap_or_else(|| panic!("{name} left in the image folder"));
        assert!(referenced.contains(sha), "image {name} without its row");
        assert_eq!(holesight::store::sha256_hex(&[bytes]), sha, "image {name} is not whole");
    }
    assert_eq!(files.len(), referenced.len(), "every referenced image is kept");
}
