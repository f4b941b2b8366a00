//! A throwaway PostgreSQL cluster for the tests: `initdb` and `pg_ctl` from the system's
//! packages (on PATH or under /usr/lib/postgresql), on 127.0.0.1 with an ephemeral port,
//! one per test process, made at first use and torn down when the process ends (a watcher
//! stops it and removes its folder). PostgreSQL refuses to run as root: as root (CI) the
//! server runs as the `postgres` user the package creates, through `runuser`. Each test takes
//! a fresh database of its own.
//!
//! Absent PostgreSQL skips a test with a message; under `CI` it is a failure.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::OnceLock;
use std::sync::atomic::{AtomicUsize, Ordering};

/// A running cluster.
pub struct Cluster {
    bin: PathBuf,
    dir: PathBuf,
    /// Its port on 127.0.0.1.
    pub port: u16,
}

/// The folder of `initdb`, `pg_ctl` and `createdb`: beside `initdb` on PATH, else the newest
/// under /usr/lib/postgresql.
fn bin_dir() -> Option<PathBuf> {
    let on_path = std::env::var_os("PATH")
        .and_then(|paths| std::env::split_paths(&paths).map(|p| p.join("initdb")).find(|p| p.is_file()));
    if let Some(initdb) = on_path {
        let real = std::fs::canonicalize(&initdb).unwrap_or(initdb);
        return real.parent().map(Path::to_path_buf);
    }
    let mut versions: Vec<(u32, PathBuf)> = std::fs::read_dir("/usr/lib/postgresql")
        .ok()?
        .filter_map(|e| {
            let e = e.ok()?;
            let v = e.file_name().to_string_lossy().parse().ok()?;
            let bin = e.path().join("bin");
            bin.join("initdb").is_file().then_some((v, bin))
        })
        .collect();
    versions.sort();
    versions.pop().map(|(_, bin)| bin)
}

fn is_root() -> bool {
    Command::new("id").arg("-u").output().is_ok_and(|o| String::from_utf8_lossy(&o.stdout).trim() == "0")
}

/// A command of the server's side, as the `postgres` user when we are root.
fn server_command(bin: &Path, tool: &str) -> Command {
    let mut c = if is_root() {
        let mut c = Command::new("runuser");
        c.args(["-u", "postgres", "--"]).arg(bin.join(tool));
        c
    } else {
        Command::new(bin.join(tool))
    };
    // The `postgres` user may not enter the test's folder (a checkout under /root).
    c.current_dir("/");
    c
}

fn run(mut c: Command, what: &str) {
    let out = c.stdin(Stdio::null()).output().unwrap_or_else(|e| panic!("{what}: {e}"));
    assert!(
        out.status.success(),
        "{what} failed: {}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").and_then(|l| l.local_addr()).expect("a free port").port()
}

fn start() -> Cluster {
    let bin = bin_dir().expect("PostgreSQL's initdb");
    let dir = std::env::temp_dir().join(format!("holesight-pg-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let mut initdb = server_command(&bin, "initdb");
    initdb.arg("-D").arg(&dir).args(["-U", "holesight", "--auth=trust", "-E", "UTF8", "--no-sync", "--locale=C"]);
    run(initdb, "initdb");
    let log = dir.join("server.log");
    let mut last = String::new();
    for _ in 0..5 {
        let port = free_port();
        let mut ctl = server_command(&bin, "pg_ctl");
        ctl.arg("-D").arg(&dir).arg("-l").arg(&log).args(["-w", "-t", "60", "-o"]).arg(format!(
            "-p {port} -k {} -c listen_addresses=127.0.0.1 -c fsync=off -c synchronous_commit=off \
             -c full_page_writes=off -c max_connections=200",
            dir.display()
        ));
        ctl.arg("start");
        let out = ctl.stdin(Stdio::null()).output().expect("pg_ctl");
        if out.status.success() {
            watch(&bin, &dir);
            return Cluster { bin, dir, port };
        }
        last = format!("{}{}", String::from_utf8_lossy(&out.stderr), std::fs::read_to_string(&log).unwrap_or_default());
    }
    panic!("PostgreSQL did not start: {last}");
}

/// Stops the cluster and removes its folder once this process has ended.
fn watch(bin: &Path, dir: &Path) {
    let script = format!(
        "while [ -d /proc/{pid} ]; do sleep 0.5; done; {ctl} -D {dir} -m immediate stop >/dev/null 2>&1; rm -rf {dir}",
        pid = std::process::id(),
        ctl = bin.join("pg_ctl").display(),
        dir = dir.display(),
    );
    let mut c = if is_root() {
        let mut c = Command::new("runuser");
        c.args(["-u", "postgres", "--", "sh", "-c", &script]);
        c
    } else {
        let mut c = Command::new("sh");
        c.args(["-c", &script]);
        c
    };
    // Not waited for on purpose: it outlives this process, whose end it waits for.
    #[allow(clippy::zombie_processes)]
    c.current_dir("/")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("the cluster's watcher");
}

/// The cluster of this process; `None` (with a message) when PostgreSQL is not installed,
/// a failure under CI.
pub fn cluster() -> Option<&'static Cluster> {
    static CLUSTER: OnceLock<Option<Cluster>> = OnceLock::new();
    CLUSTER
        .get_or_init(|| {
            if bin_dir().is_none() {
                if std::env::var_os("CI").is_some() {
                    panic!("PostgreSQL (initdb, pg_ctl) is missing: under CI the PostgreSQL tests must run");
                }
                eprintln!("SKIPPED: PostgreSQL (initdb) is not installed");
                return None;
            }
            Some(start())
        })
        .as_ref()
}

impl Cluster {
    /// A fresh, empty database; its URL.
    pub fn database(&self, name: &str) -> String {
        static N: AtomicUsize = AtomicUsize::new(0);
        let db = format!("{name}_{}", N.fetch_add(1, Ordering::Relaxed));
        let mut c = Command::new(self.bin.join("createdb"));
        c.args(["-h", "127.0.0.1", "-p", &self.port.to_string(), "-U", "holesight", &db]);
        run(c, "createdb");
        self.url(&db)
    }

    /// The server's log so far.
    pub fn log(&self) -> String {
        std::fs::read_to_string(self.dir.join("server.log")).unwrap_or_default()
    }

    /// The URL of a database of the cluster.
    pub fn url(&self, db: &str) -> String {
        format!("postgres://holesight@127.0.0.1:{}/{db}", self.port)
    }

    /// Runs SQL in a database with `psql`; its output (tuples only, unaligned).
    pub fn psql(&self, url: &str, sql: &str) -> String {
        let out = Command::new(self.bin.join("psql"))
            .args(["-X", "-q", "-t", "-A", "-v", "ON_ERROR_STOP=1", url, "-c", sql])
            .output()
            .expect("psql");
        assert!(out.status.success(), "psql {sql}: {}", String::from_utf8_lossy(&out.stderr));
        String::from_utf8_lossy(&out.stdout).trim().to_string()
    }
}

/// The backends the service tests run on.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Backend {
    /// A SQLite file.
    Sqlite,
    /// A database of the test cluster.
    Postgres,
}

/// A database to test on: `--database`'s value, and the SQLite file when it is one.
#[derive(Debug, Clone)]
pub struct TestDb {
    /// What `--database` is given.
    pub arg: String,
    /// The SQLite file.
    pub file: Option<PathBuf>,
}

impl Backend {
    /// A fresh database of this backend (a SQLite file under `dir`); `None` when PostgreSQL is
    /// absent outside CI.
    pub fn fresh(&self, dir: &Path, name: &str) -> Option<TestDb> {
        match self {
            Backend::Sqlite => {
                let file = dir.join("data").join(format!("{name}.db"));
                Some(TestDb { arg: file.display().to_string(), file: Some(file) })
            }
            Backend::Postgres => Some(TestDb { arg: cluster()?.database(name), file: None }),
        }
    }
}
