//! Debian's headless Chromium driven through chromedriver's W3C WebDriver protocol (JSON over
//! HTTP, spoken with the tests' own HTTP client): open a page, run a script in it, click,
//! take a screenshot. Missing browser: a skip with a message, a failure under CI.

use super::http::request_at;
use serde_json::{Value, json};
use std::net::TcpListener;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const CHROMIUM: &str = "/usr/bin/chromium";
const CHROMEDRIVER: &str = "/usr/bin/chromedriver";

/// A browser session.
pub struct Browser {
    driver: Child,
    addr: String,
    session: String,
}

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

impl Browser {
    /// Starts chromedriver and a headless Chromium of 1280 x 800; `None` (with a message) when
    /// they are not installed, a failure under CI.
    pub fn start() -> Option<Browser> {
        if !std::path::Path::new(CHROMIUM).exists() || !std::path::Path::new(CHROMEDRIVER).exists() {
            assert!(std::env::var_os("CI").is_none(), "under CI Chromium and chromedriver must be installed (.ci/run)");
            eprintln!("SKIPPED: {CHROMIUM} or {CHROMEDRIVER} is not installed");
            return None;
        }
        let port = free_port();
        let driver = Command::new(CHROMEDRIVER)
            .arg(format!("--port={port}"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("chromedriver");
        let addr = format!("127.0.0.1:{port}");
        let deadline = Instant::now() + Duration::from_secs(20);
        while request_at(&addr, "GET", "/status", &[], &[]).is_err() {
            assert!(Instant::now() < deadline, "chromedriver did not answer");
            std::thread::sleep(Duration::from_millis(50));
        }
        let mut b = Browser { driver, addr, session: String::new() };
        let caps = json!({"capabilities": {"alwaysMatch": {"browserName": "chrome", "goog:chromeOptions": {
            "binary": CHROMIUM,
            "args": ["--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--window-size=1280,800"],
        }}}});
        let answer = b.call("POST", "/session", &caps);
        b.session = answer["sessionId"].as_str().unwrap_or_else(|| panic!("no session: {answer}")).to_string();
        Some(b)
    }

    /// One WebDriver command; its `value`.
    fn call(&self, method: &str, path: &str, body: &Value) -> Value {
        let bytes = if body.is_null() { Vec::new() } else { body.to_string().into_bytes() };
        let headers = [("Content-Type", "application/json")];
        let r =
            request_at(&self.addr, method, path, &headers, &bytes).unwrap_or_else(|e| panic!("{method} {path}: {e}"));
        let v: Value = serde_json::from_slice(&r.body).unwrap_or(Value::Null);
        assert!(r.status == 200, "{method} {path}: {} {}", r.status, r.text());
        v.get("value").cloned().unwrap_or(Value::Null)
    }

    fn session_path(&self, rest: &str) -> String {
        format!("/session/{}/{rest}", self.session)
    }

    /// Opens a URL and waits until the page has loaded.
    pub fn open(&self, url: &str) {
        self.call("POST", &self.session_path("url"), &json!({ "url": url }));
    }

    /// Runs a script in the page (`return …;`) and gives its value.
    pub fn eval(&self, script: &str) -> Value {
        self.call("POST", &self.session_path("execute/sync"), &json!({ "script": script, "args": [] }))
    }

    /// Runs a script that navigates (a click, a submit) and waits for the new page to load.
    pub fn navigate_by(&self, script: &str) {
        let before = self.eval("return window.performance.timeOrigin;");
        self.eval(script);
        let deadline = Instant::now() + Duration::from_secs(20);
        loop {
            let now = self.eval("return [window.performance.timeOrigin, document.readyState];");
            if now[0] != before && now[1] == "complete" {
                return;
            }
            assert!(Instant::now() < deadline, "the page did not change after {script}");
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// The window's size.
    pub fn resize(&self, width: u32, height: u32) {
        self.call("POST", &self.session_path("window/rect"), &json!({ "width": width, "height": height }));
    }

    /// A PNG screenshot of the window, written to `path`.
    pub fn screenshot(&self, path: &std::path::Path) -> Vec<u8> {
        let b64 = self.call("GET", &self.session_path("screenshot"), &Value::Null);
        let png = base64_decode(b64.as_str().expect("a base64 screenshot"));
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(path, &png).unwrap();
        png
    }
}

impl Drop for Browser {
    fn drop(&mut self) {
        if !self.session.is_empty() {
            let _ = request_at(&self.addr, "DELETE", &format!("/session/{}", self.session), &[], &[]);
        }
        let _ = self.driver.kill();
        let _ = self.driver.wait();
    }
}

/// Standard base64 (with padding), as WebDriver sends screenshots.
fn base64_decode(text: &str) -> Vec<u8> {
    let value = |c: u8| match c {
        b'A'..=b'Z' => c - b'A',
        b'a'..=b'z' => c - b'a' + 26,
        b'0'..=b'9' => c - b'0' + 52,
        b'+' => 62,
        b'/' => 63,
        _ => panic!("not base64: {c}"),
    };
    let digits: Vec<u8> = text.bytes().filter(|c| *c != b'=' && !c.is_ascii_whitespace()).map(value).collect();
    let mut out = Vec::with_capacity(digits.len() * 3 / 4);
    for chunk in digits.chunks(4) {
        let bits = chunk.iter().enumerate().fold(0u32, |acc, (i, d)| acc | (u32::from(*d) << (18 - 6 * i)));
        out.extend(bits.to_be_bytes()[1..chunk.len()].iter());
    }
    out
}
