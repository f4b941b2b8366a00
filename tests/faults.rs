//! Resource faults of the real server on 127.0.0.1: the image folder replaced by a file (not
//! writable), the disk full (a small tmpfs, where this machine lets the test mount one), the
//! database locked by another process. Each fault answers 503 `storage_unavailable` with
//! `Retry-After`, stores nothing, makes `/readyz` false while it lasts, leaves `/healthz` and
//! the reads answering, and passes by itself: the same request, retried, is stored.

mod common;

use common::captures::{Captures, ph001};
use common::client::{CELL, Client};
use common::http::Response;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

fn post(client: &Client, c: &Captures, k: usize, request_id: &str) -> Response {
    client.post(&[("laser", &c.laser[k]), ("led", &c.led[k]), ("meta", &c.meta(k, request_id, "c1", "S1"))], CELL)
}

fn stored(client: &Client) -> usize {
    client.get("/v1/inspections?limit=100").json()["items"].as_array().unwrap().len()
}

/// What a client sees while a fault lasts: the POST refused with 503 and nothing stored,
/// `/readyz` false naming `what`, `/healthz` and the history answering.
fn refused_while_faulty(client: &Client, c: &Captures, k: usize, request_id: &str, what: &str) {
    let before = stored(client);
    let r = post(client, c, k, request_id);
    assert_eq!(r.status, 503, "{}", r.text());
    assert_eq!(r.json()["kind"], "storage_unavailable", "{}", r.text());
    assert_eq!(r.header("retry-after"), Some("5"));
    let ready = client.call("GET", "/readyz", None, None, &[]);
    assert_eq!(ready.status, 503, "{}", ready.text());
    assert!(ready.text().contains(what), "readyz should name {what:?}: {}", ready.text());
    assert_eq!(client.call("GET", "/healthz", None, None, &[]).status, 200);
    assert_eq!(stored(client), before, "nothing stored");
}

/// Once the fault has passed: `/readyz` true again within the hold of a fault (bounded
/// wait), and the same request stored.
fn recovered(client: &Client, c: &Captures, k: usize, request_id: &str) {
    let before = stored(client);
    let deadline = Instant::now() + Duration::from_secs(15);
    while client.call("GET", "/readyz", None, None, &[]).status != 200 {
        assert!(Instant::now() < deadline, "readyz stayed false after the fault passed");
        std::thread::sleep(Duration::from_millis(200));
    }
    let r = post(client, c, k, request_id);
    assert_eq!(r.status, 201, "{}", r.text());
    assert_eq!(stored(client), before + 1);
    let id = r.json()["id"].as_i64().unwrap();
    let laser = client.get(&format!("/v1/inspections/{id}/images/laser"));
    assert_eq!(laser.body, c.laser[k], "the retried inspection's image is kept");
}

/// Temporary files left in the image folder (a half-stored image).
fn temporary_files(images: &Path) -> Vec<PathBuf> {
    let mut found = Vec::new();
    for shard in std::fs::read_dir(images).into_iter().flatten().flatten() {
        for f in std::fs::read_dir(shard.path()).into_iter().flatten().flatten() {
            if f.file_name().to_string_lossy().ends_with(".tmp") {
                found.push(f.path());
            }
        }
    }
    found
}

fn start(dir: &Path, images: &Path, extra: &str) -> Client {
    Client::start(dir, dir.join("h.db"), &format!("images_dir = {:?}\n{extra}", images.display().to_string()))
}

#[test]
fn an_image_folder_that_cannot_be_written_answers_503_and_recovers() {
    let c = ph001();
    let dir = common::temp_dir("faults-folder");
    let images = dir.join("images");
    let client = start(&dir, &images, "");
    assert_eq!(post(&client, c, 0, "r0").status, 201);
    // The folder replaced by a file: nothing can be created in it.
    std::fs::rename(&images, dir.join("images-away")).unwrap();
    std::fs::write(&images, b"not a folder").unwrap();
    refused_while_faulty(&client, c, 1, "r1", "image folder");
    std::fs::remove_file(&images).unwrap();
    std::fs::rename(dir.join("images-away"), &images).unwrap();
    recovered(&client, c, 1, "r1");
}

/// A tmpfs of a few MiB mounted for the test, unmounted when dropped.
struct Tmpfs(PathBuf);

impl Tmpfs {
    fn mount(at: &Path, mib: usize) -> Option<Tmpfs> {
        std::fs::create_dir_all(at).unwrap();
        let size = format!("size={mib}m");
        let ok = std::process::Command::new("mount")
            .args(["-t", "tmpfs", "-o", &size, "tmpfs"])
            .arg(at)
            .stderr(std::process::Stdio::null())
            .status()
            .is_ok_and(|s| s.success());
        ok.then(|| Tmpfs(at.to_path_buf()))
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = std::process::Command::new("umount").arg("-l").arg(&self.0).status();
    }
}

/// Fills a file system with one file until it is full; returns the file.
fn fill(dir: &Path) -> PathBuf {
    use std::io::Write;
    let path = dir.join("filler");
    let mut f = std::fs::File::create(&path).unwrap();
    let block = vec![0xa5u8; 64 * 1024];
    loop {
        match f.write_all(&block).and_then(|()| f.sync_all()) {
            Ok(()) => {}
            Err(e) if e.raw_os_error() == Some(28) => break,
            Err(e) => panic!("filling {}: {e}", path.display()),
        }
    }
    // Whatever room a partial block left.
    while f.write_all(&[0u8; 512]).and_then(|()| f.sync_all()).is_ok() {}
    path
}

#[test]
fn a_full_disk_answers_503_and_recovers_when_space_returns() {
    let c = ph001();
    let dir = common::temp_dir("faults-full");
    let images = dir.join("images");
    let Some(_tmpfs) = Tmpfs::mount(&images, 16) else {
        eprintln!("SKIPPED: this machine does not let the test mount a tmpfs (the folder test still runs)");
        return;
    };
    let client = start(&dir, &images, "");
    assert_eq!(post(&client, c, 0, "r0").status, 201);
    let filler = fill(&images);
    refused_while_faulty(&client, c, 1, "r1", "No space left");
    assert_eq!(temporary_files(&images), Vec::<PathBuf>::new(), "nothing half-stored");
    std::fs::remove_file(filler).unwrap();
    recovered(&client, c, 1, "r1");
}

#[test]
fn a_database_locked_by_another_process_answers_503_after_a_bounded_wait() {
    use sqlx::Connection;
    let c = ph001();
    let dir = common::temp_dir("faults-locked");
    // A request time limit beyond the lock wait, so that the 503 is the lock's.
    let client = start(&dir, &dir.join("images"), "request_timeout_s = 30");
    assert_eq!(post(&client, c, 0, "r0").status, 201);
    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    let url = format!("sqlite:{}", dir.join("h.db").display());
    // This test process is the other process: it takes the write lock and keeps it.
    let mut other = runtime.block_on(sqlx::SqliteConnection::connect(&url)).unwrap();
    runtime.block_on(sqlx::query("BEGIN EXCLUSIVE").execute(&mut other)).unwrap();
    let started = Instant::now();
    refused_while_faulty(&client, c, 1, "r1", "database is locked");
    let waited = started.elapsed();
    assert!(waited >= Duration::from_secs(4) && waited < Duration::from_secs(15), "waited {waited:?}");
    runtime.block_on(sqlx::query("ROLLBACK").execute(&mut other)).unwrap();
    recovered(&client, c, 1, "r1");
}
