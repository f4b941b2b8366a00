//! Content-addressed image files: `DIR/ab/abcdef….img`, named by the sha256 of their bytes.
//!
//! A file is written to a uniquely named temporary file in its folder, fsynced, renamed into
//! place, and the folder fsynced, so that once [`ImageStore::put`] returns the image survives
//! a crash or a power loss; two writers of the same bytes never share a temporary file. All
//! calls block: async callers run them on a blocking thread.

use std::collections::HashSet;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{Duration, SystemTime};

/// Bytes of the readiness probe: a few blocks, so that a full disk fails it.
const PROBE_BYTES: usize = 16 * 1024;

/// The image folder.
#[derive(Debug, Clone)]
pub struct ImageStore {
    dir: PathBuf,
}

fn is_sha256_hex(sha: &str) -> bool {
    sha.len() == 64 && sha.bytes().all(|b| b.is_ascii_hexdigit())
}

/// Fsyncs a folder, so that a rename or removal in it is durable.
fn sync_dir(dir: &Path) -> std::io::Result<()> {
    std::fs::File::open(dir)?.sync_all()
}

impl ImageStore {
    /// The store in a folder (created when missing).
    ///
    /// # Errors
    /// The folder cannot be created.
    pub fn open(dir: &Path) -> std::io::Result<Self> {
        std::fs::create_dir_all(dir)?;
        Ok(Self { dir: dir.to_path_buf() })
    }

    /// The store in a folder that must exist (readers such as export never create one).
    ///
    /// # Errors
    /// The folder does not exist.
    pub fn existing(dir: &Path) -> std::io::Result<Self> {
        if !dir.is_dir() {
            return Err(std::io::Error::new(
                std::io::ErrorKind::NotFound,
                format!("image folder {} not found", dir.display()),
            ));
        }
        Ok(Self { dir: dir.to_path_buf() })
    }

    /// The folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    fn path(&self, sha: &str) -> PathBuf {
        self.dir.join(&sha[..2]).join(format!("{sha}.img"))
    }

    /// Stores bytes under their sha256 (which the caller computed once), durably.
    ///
    /// # Errors
    /// `sha` is not a sha256 in hex; I/O errors (a full disk, a folder not writable).
    pub fn put(&self, sha: &str, bytes: &[u8]) -> std::io::Result<()> {
        if !is_sha256_hex(sha) {
            return Err(std::io::Error::new(std::io::ErrorKind::InvalidInput, format!("{sha:?} is not a sha256")));
        }
        let path = self.path(sha);
        if path.is_file() {
            // Content-addressed: the same name holds the same bytes. Touch it, so that
            // retention counts from its last use.
            return std::fs::File::options().append(true).open(&path)?.set_modified(SystemTime::now());
        }
        let folder = path.parent().unwrap_or(&self.dir);
        std::fs::create_dir_all(folder)?;
        let mut tmp = tempfile::Builder::new().prefix(".incoming-").suffix(".tmp").tempfile_in(folder)?;
        tmp.write_all(bytes)?;
        tmp.as_file().sync_all()?;
        tmp.persist(&path).map_err(|e| e.error)?;
        sync_dir(folder)
    }

    /// Image bytes by sha256; `None` when not (or no longer) kept.
    ///
    /// # Errors
    /// I/O errors other than a missing file.
    pub fn get(&self, sha: &str) -> std::io::Result<Option<Vec<u8>>> {
        if !is_sha256_hex(sha) {
            return Ok(None);
        }
        match std::fs::read(self.path(sha)) {
            Ok(bytes) => Ok(Some(bytes)),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(e),
        }
    }

    /// Writes, fsyncs and removes a small probe file: `Ok` when the folder takes new images
    /// (it exists, is writable, and the disk has room for at least a few blocks).
    ///
    /// # Errors
    /// The I/O error of the probe.
    pub fn probe(&self) -> std::io::Result<()> {
        std::fs::create_dir_all(&self.dir)?;
        let mut probe = tempfile::Builder::new().prefix(".probe-").suffix(".tmp").tempfile_in(&self.dir)?;
        probe.write_all(&[0u8; PROBE_BYTES])?;
        probe.as_file().sync_all()
    }

    /// Deletes what a crash left behind, once it is older than `window` (the longest a request
    /// can be in flight, so that nothing a live request still writes is touched): image files
    /// that no stored inspection refers to (`referenced`, their sha256) and temporary files.
    /// Returns how many.
    ///
    /// # Errors
    /// I/O errors reading the folder.
    ///
    /// `as_of` is when `referenced` was read: ages count from then, so that a file whose row
    /// was committed after the read is younger than the window and kept.
    pub fn sweep_orphans(
        &self,
        referenced: &HashSet<String>,
        as_of: SystemTime,
        window: Duration,
    ) -> std::io::Result<usize> {
        let orphan = |name: &str| match name.strip_suffix(".img") {
            Some(sha) => !referenced.contains(sha),
            None => name.starts_with('.') && name.ends_with(".tmp"),
        };
        self.remove_where(as_of, |name, age| age > window && orphan(name))
    }

    /// Removes the files in the shard folders for which `remove(name, age at as_of)` holds,
    /// fsyncing each folder that changed; returns how many. A file removed meanwhile by
    /// another instance is not an error.
    fn remove_where(&self, as_of: SystemTime, remove: impl Fn(&str, Duration) -> bool) -> std::io::Result<usize> {
        let mut removed = 0;
        for dir in std::fs::read_dir(&self.dir)? {
            let dir = dir?.path();
            if !dir.is_dir() {
                continue;
            }
            let mut removed_here = 0;
            for f in std::fs::read_dir(&dir)? {
                let f = f?;
                // A temporary file renamed meanwhile by a live write is no error.
                let modified = match f.metadata().and_then(|m| m.modified()) {
                    Ok(t) => t,
                    Err(e) if e.kind() == std::io::ErrorKind::NotFound => continue,
                    Err(e) => return Err(e),
                };
                let age = as_of.duration_since(modified).unwrap_or(Duration::ZERO);
                if !remove(&f.file_name().to_string_lossy(), age) {
                    continue;
                }
                match std::fs::remove_file(f.path()) {
                    Ok(()) => removed_here += 1,
                    Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                    Err(e) => return Err(e),
                }
            }
            if removed_here > 0 {
                sync_dir(&dir)?;
            }
            removed += removed_here;
        }
        Ok(removed)
    }

    /// Deletes image files not used for longer than `keep` (and temporary files a crash left
    /// behind, after the same time); returns how many.
    ///
    /// # Errors
    /// I/O errors reading the folder.
    pub fn prune(&self, keep: Duration) -> std::io::Result<usize> {
        self.remove_where(SystemTime::now(), |_, age| age > keep)
    }
}

/// Where the images are: a folder (SQLite's default, or a folder the settings name as shared
/// by every instance), or PostgreSQL's content-addressed `images` table. Every call is async;
/// the folder's run on a blocking thread.
#[derive(Clone)]
pub enum Images {
    /// Files in a folder.
    Folder(ImageStore),
    /// Rows of the PostgreSQL database the inspections are in.
    Database(super::PgStore),
}

impl std::fmt::Debug for Images {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.describe())
    }
}

async fn blocking<T: Send + 'static>(f: impl FnOnce() -> std::io::Result<T> + Send + 'static) -> std::io::Result<T> {
    tokio::task::spawn_blocking(f).await.map_err(std::io::Error::other)?
}

impl Images {
    /// Where they are, for messages: `image folder DIR` or `the database's images table`.
    pub fn describe(&self) -> String {
        match self {
            Images::Folder(f) => format!("image folder {}", f.dir().display()),
            Images::Database(_) => "the database's images table".into(),
        }
    }

    /// Stores images (sha256 in hex, bytes) durably before the call returns.
    ///
    /// # Errors
    /// I/O or database errors.
    pub async fn put_all(&self, files: Vec<(String, bytes::Bytes)>) -> Result<(), super::StoreError> {
        match self {
            Images::Folder(f) => {
                // Each file on its own blocking thread: their fsyncs, most of a request's
                // storage time, overlap.
                let puts: Vec<_> = files
                    .into_iter()
                    .map(|(sha, bytes)| {
                        let f = f.clone();
                        tokio::task::spawn_blocking(move || f.put(&sha, &bytes))
                    })
                    .collect();
                for put in puts {
                    put.await.map_err(std::io::Error::other)??;
                }
                Ok(())
            }
            Images::Database(db) => {
                for (sha, bytes) in &files {
                    db.put_image(sha, bytes).await?;
                }
                Ok(())
            }
        }
    }

    /// Image bytes by sha256; `None` when not (or no longer) kept.
    ///
    /// # Errors
    /// I/O or database errors.
    pub async fn get(&self, sha: &str) -> Result<Option<Vec<u8>>, super::StoreError> {
        match self {
            Images::Folder(f) => {
                let (f, sha) = (f.clone(), sha.to_string());
                Ok(blocking(move || f.get(&sha)).await?)
            }
            Images::Database(db) => db.image(sha).await,
        }
    }

    /// `Ok` when new images can be stored (the folder's probe; the database's is the store's
    /// own readiness).
    ///
    /// # Errors
    /// The probe's error.
    pub async fn probe(&self) -> Result<(), super::StoreError> {
        match self {
            Images::Folder(f) => {
                let f = f.clone();
                Ok(blocking(move || f.probe()).await?)
            }
            Images::Database(_) => Ok(()),
        }
    }

    /// Removes images older than `keep` (files by last use; the database's whole days, by
    /// dropping their partitions); returns how many.
    ///
    /// # Errors
    /// I/O or database errors.
    pub async fn prune(&self, keep: Duration) -> Result<usize, super::StoreError> {
        match self {
            Images::Folder(f) => {
                let f = f.clone();
                Ok(blocking(move || f.prune(keep)).await?)
            }
            Images::Database(db) => db.prune_images(keep).await,
        }
    }

    /// Removes what a crash left in a folder (see [`ImageStore::sweep_orphans`]). In the
    /// database there is nothing to sweep: an image stored before a crash kept its row from
    /// being written stays until its day's partition is dropped at retention.
    ///
    /// # Errors
    /// I/O errors.
    pub async fn sweep_orphans(
        &self,
        referenced: HashSet<String>,
        as_of: SystemTime,
        window: Duration,
    ) -> Result<usize, super::StoreError> {
        match self {
            Images::Folder(f) => {
                let f = f.clone();
                Ok(blocking(move || f.sweep_orphans(&referenced, as_of, window)).await?)
            }
            Images::Database(_) => Ok(0),
        }
    }

    /// Whether the orphan sweep needs the referenced hashes (only a folder does).
    pub fn sweeps(&self) -> bool {
        matches!(self, Images::Folder(_))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn temp(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("holesight-images-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        dir
    }

    #[test]
    fn concurrent_writers_of_the_same_bytes_all_succeed() {
        // The old store named its temporary file after the process id: two requests carrying
        // the same image wrote the same temporary path and one failed.
        let images = ImageStore::open(&temp("race")).unwrap();
        let bytes = vec![42u8; 1 << 20];
        let sha = crate::store::sha256_hex(&[&bytes]);
        std::thread::scope(|s| {
            let handles: Vec<_> = (0..8).map(|_| s.spawn(|| images.put(&sha, &bytes))).collect();
            for h in handles {
                h.join().unwrap().unwrap();
            }
        });
        assert_eq!(images.get(&sha).unwrap(), Some(bytes));
        let leftovers = std::fs::read_dir(images.dir().join(&sha[..2])).unwrap().count();
        assert_eq!(leftovers, 1, "no temporary file left behind");
    }

    #[test]
    fn the_sweep_removes_unreferenced_and_temporary_files_older_than_the_window_only() {
        let images = ImageStore::open(&temp("sweep")).unwrap();
        let (kept, orphan) = (crate::store::sha256_hex(&[b"kept"]), crate::store::sha256_hex(&[b"orphan"]));
        images.put(&kept, b"kept").unwrap();
        images.put(&orphan, b"orphan").unwrap();
        let crashed = images.dir().join(&kept[..2]).join(".incoming-crash.tmp");
        std::fs::write(&crashed, b"half").unwrap();
        let referenced = HashSet::from([kept.clone()]);
        let hour = Duration::from_secs(3600);
        assert_eq!(images.sweep_orphans(&referenced, SystemTime::now(), hour).unwrap(), 0, "all too young");
        let later = SystemTime::now() + 2 * hour;
        assert_eq!(images.sweep_orphans(&referenced, later, hour).unwrap(), 2);
        assert_eq!(images.get(&kept).unwrap().as_deref(), Some(&b"kept"[..]));
        assert_eq!(images.get(&orphan).unwrap(), None);
        assert!(!crashed.exists());
        images.probe().unwrap();
        let left = std::fs::read_dir(images.dir()).unwrap().filter(|f| !f.as_ref().unwrap().path().is_dir()).count();
        assert_eq!(left, 0, "the probe leaves nothing behind");
    }

    #[test]
    fn missing_and_malformed_names_are_none_and_pruning_removes_old_files() {
        let images = ImageStore::open(&temp("prune")).unwrap();
        assert_eq!(images.get(&"ab".repeat(32)).unwrap(), None);
        assert_eq!(images.get("../../etc/passwd").unwrap(), None);
        assert!(images.put("not-a-hash", b"x").is_err());
        let sha = crate::store::sha256_hex(&[b"old"]);
        images.put(&sha, b"old").unwrap();
        std::thread::sleep(Duration::from_millis(20));
        assert_eq!(images.prune(Duration::from_secs(3600)).unwrap(), 0);
        assert_eq!(images.prune(Duration::ZERO).unwrap(), 1);
        assert_eq!(images.get(&sha).unwrap(), None);
    }
}
