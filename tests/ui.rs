//! The web pages in a real browser: headless Chromium through chromedriver against the real
//! server on 127.0.0.1 (tokens configured, so the login form and its cookie are used) and a
//! fresh SQLite file seeded with rendered captures of PH001: 24 parts whose flange pose moves
//! the hole by seeded micrometres, one part 80 µm off (a Western Electric rule 1 violation),
//! one refused capture (a black laser image) and one part whose serial is `<script>`. Each
//! page is checked against the JSON API and written as a screenshot to
//! `target/ui-screenshots/`.

mod common;

use common::browser::Browser;
use common::captures::ph001;
use common::client::{CELL, Client};
use common::{SplitMix, root};
use serde_json::{Value, json};

const PARTS: usize = 24;
const OUTLIER: usize = 17;
const HOSTILE_SERIAL: &str = "<script>document.title='owned'</script>";

fn post(client: &Client, k: usize, serial: &str, offset_mm: [f64; 3], laser: Option<&[u8]>) -> Value {
    let c = ph001();
    let pose = k % common::captures::POSES;
    let meta = json!({"request_id": format!("ui-{k}"), "cell": "cell-7", "part_serial": serial, "feature": "PH001",
        "flange_pose": c.flange_pose(pose, offset_mm)});
    let laser = laser.unwrap_or(&c.laser[pose]);
    let r = client.post(&[("laser", laser), ("led", &c.led[pose]), ("meta", meta.to_string().as_bytes())], CELL);
    assert!(r.status == 201 || r.status == 422, "{serial}: {} {}", r.status, r.text());
    r.json()
}

/// The seeded history; returns the id of the refused inspection.
fn seed(client: &Client) -> i64 {
    let mut rng = SplitMix(0x0051_5eed);
    for k in 0..PARTS {
        let noise = |r: &mut SplitMix| (r.next() % 2001) as f64 / 1e6 - 0.001;
        let dx = if k == OUTLIER { 0.080 } else { noise(&mut rng) };
        post(client, k, &format!("P-{k:03}"), [dx, noise(&mut rng), 0.0], None);
    }
    post(client, PARTS, HOSTILE_SERIAL, [0.0; 3], None);
    let black = holesight::vision::Gray::new(1300, 1030, 3.0, 255.0).to_png_8bit();
    post(client, PARTS + 1, "P-black", [0.0; 3], Some(&black))["inspection_id"].as_i64().unwrap()
}

fn screenshot(browser: &Browser, name: &str) {
    let png = browser.screenshot(&root().join("target/ui-screenshots").join(format!("{name}.png")));
    assert!(png.len() > 10_000, "{name}: a screenshot of {} bytes is blank", png.len());
}

fn login(browser: &Browser, base: &str) {
    browser.open(&format!("{base}/ui/"));
    assert_eq!(browser.eval("return location.pathname;"), "/ui/login", "without the cookie: the login form");
    screenshot(browser, "login");
    browser.navigate_by(
        "document.querySelector('input[name=token]').value = 'viewer-secret'; document.querySelector('form').submit();",
    );
    assert_eq!(browser.eval("return location.pathname;"), "/ui/");
    let cookie_visible = browser.eval("return document.cookie;");
    assert_eq!(cookie_visible, "", "the token cookie is HttpOnly");
}

fn overview(browser: &Browser, client: &Client) {
    let counts = client.get("/v1/features/PH001/stats").json();
    let expected = format!("{} / {} / {}", counts["pass"], counts["fail"], counts["error"]);
    let row = browser.eval(
        "return [...document.querySelectorAll('#features tr')].map(r => [...r.cells].map(c => c.textContent.trim()))\
         .find(r => r[0] === 'PH001');",
    );
    assert_eq!(row[3], expected.as_str(), "PH001's counts in the period: {row}");
    assert_eq!(row[2], expected.as_str(), "all of them today: {row}");
    let cells =
        browser.eval("return [...document.querySelectorAll('#cells tr')].slice(1).map(r => r.cells[1].textContent);");
    let newest = client.get("/v1/inspections?limit=1").json()["items"][0]["id"].as_i64().unwrap();
    assert_eq!(cells, json!([format!("#{newest} PH001")]), "the one cell and its newest inspection");
    screenshot(browser, "overview");
}

fn history(browser: &Browser, client: &Client, base: &str) {
    browser.open(&format!("{base}/ui/inspections"));
    let rows = |b: &Browser| b.eval("return document.querySelectorAll('#history tr').length - 1;").as_i64().unwrap();
    let all = client.get("/v1/inspections?limit=1000").json()["items"].as_array().unwrap().len() as i64;
    assert_eq!(rows(browser), all);
    let paged = client.get("/ui/inspections?limit=5");
    assert!(
        paged.status == 400 && paged.text().contains("limit and format are for /v1/inspections"),
        "{}",
        paged.text()
    );
    screenshot(browser, "history");
    browser.navigate_by("document.querySelector('select[name=verdict]').value = 'error'; document.querySelector('form.filters button').click();");
    let errors = client.get("/v1/inspections?verdict=error").json()["items"].as_array().unwrap().len() as i64;
    assert_eq!((rows(browser), errors), (1, 1), "the filter click shows the refused capture only");
    let csv = browser.eval("return document.querySelector('#csv').getAttribute('href');");
    let refused_row = client.get("/v1/inspections?verdict=error").json()["items"][0]["id"].as_i64().unwrap();
    assert_eq!(
        csv,
        format!("/ui/inspections.csv?verdict=error&cursor={}", refused_row + 1).as_str(),
        "pinned to the rows shown"
    );
}

fn inspection(browser: &Browser, base: &str, refused: i64) {
    browser.open(&format!("{base}/ui/inspections/1"));
    let loaded = |b: &Browser| {
        for _ in 0..200 {
            let v = b.eval("const i = document.querySelector('#overlay'); return [i.complete, i.naturalWidth];");
            if v[0] == true {
                return v[1].as_i64().unwrap();
            }
            std::thread::sleep(std::time::Duration::from_millis(50));
        }
        panic!("the overlay did not load");
    };
    assert!(loaded(browser) > 0, "the overlay image is shown");
    screenshot(browser, "inspection");
    browser.open(&format!("{base}/ui/inspections/{refused}"));
    let reason = browser.eval("return document.querySelector('#refusal').textContent;");
    assert!(reason.as_str().unwrap().contains("laser_image_black"), "{reason}");
    assert!(loaded(browser) > 0, "the overlay of what a refused capture saw");
    screenshot(browser, "inspection-refused");
}

fn feature(browser: &Browser, client: &Client, base: &str) {
    let spc = client.get("/v1/features/PH001/spc?characteristic=dev_x_mm").json();
    let points = spc["characteristics"][0]["points"].as_array().unwrap().len();
    assert!(spc["violations"].as_array().unwrap().iter().any(|v| v["rule"] == "we-1"), "the seeded outlier: {spc}");
    browser.open(&format!("{base}/ui/features/PH001"));
    let chart = "svg.chart[data-characteristic=dev_x_mm]";
    let shown = browser.eval(&format!("return document.querySelectorAll('{chart} > circle.point').length;"));
    assert_eq!(shown.as_u64(), Some(points as u64));
    let marked = browser.eval(&format!("return document.querySelectorAll('{chart} > circle.violation').length;"));
    assert!(marked.as_u64().unwrap() >= 1, "the violation is marked");
    let drawn = browser
        .eval(&format!("return document.querySelector('{chart} > circle.violation').getBoundingClientRect().width;"));
    assert!(drawn.as_f64().unwrap() > 0.0, "the ring is drawn, not only in the document");
    screenshot(browser, "feature");
    browser.eval(&format!("document.querySelector('{chart}').scrollIntoView(); return null;"));
    screenshot(browser, "feature-chart");
}

/// The hole map of the outlier part: its arrow is its in-plane deviation, on the scale where
/// the dashed zone (30 px) is the position tolerance's radius (0.1 mm).
fn part_map(browser: &Browser, client: &Client, base: &str) {
    let serial = format!("P-{OUTLIER:03}");
    let row = &client.get(&format!("/v1/inspections?part_serial={serial}")).json()["items"][0];
    let d = &row["deviations"];
    let (dev_x, dev_y) = (d["dx_mm"].as_f64().unwrap(), d["dy_mm"].as_f64().unwrap());
    browser.open(&format!("{base}/ui/parts/{serial}"));
    let arrow = browser.eval(
        "const l = document.querySelector('#holemap line.deviation'); \
         return ['x1', 'y1', 'x2', 'y2'].map(a => Number(l.getAttribute(a)));",
    );
    let a: Vec<f64> = arrow.as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
    let px_per_mm = 30.0 / 0.1;
    assert!((a[2] - a[0] - dev_x * px_per_mm).abs() < 0.11, "x: {arrow} for dev_x {dev_x}");
    assert!((a[1] - a[3] - dev_y * px_per_mm).abs() < 0.11, "y up: {arrow} for dev_y {dev_y}");
    assert!(dev_x > 0.07, "the 80 µm outlier: {row}");
    screenshot(browser, "part-map");
}

fn hostile_serial(browser: &Browser, base: &str) {
    let path: String = HOSTILE_SERIAL.bytes().map(|b| format!("%{b:02X}")).collect();
    browser.open(&format!("{base}/ui/parts/{path}"));
    let shown =
        browser.eval("return [document.querySelector('h1').textContent, document.title, document.scripts.length];");
    assert_eq!(shown[0], format!("Part {HOSTILE_SERIAL}").as_str(), "the serial shown as text");
    assert_eq!(
        (shown[1].as_str(), shown[2].as_i64()),
        (Some(format!("Part {HOSTILE_SERIAL} · holesight").as_str()), Some(0))
    );
    screenshot(browser, "part");
    browser.resize(800, 1100);
    browser.open(&format!("{base}/ui/inspections"));
    let overflow = browser.eval("return document.documentElement.scrollWidth - window.innerWidth;");
    assert!(overflow.as_i64().unwrap() <= 0, "a tablet-sized window needs no sideways scrolling: {overflow}");
    screenshot(browser, "history-tablet");
}

#[test]
fn the_pages_in_a_browser_show_what_the_api_returns() {
    let Some(browser) = Browser::start() else { return };
    let dir = common::temp_dir("ui");
    let client = Client::start(&dir, dir.join("h.db"), "");
    let refused = seed(&client);
    let base = format!("http://{}", client.server.addr);
    login(&browser, &base);
    overview(&browser, &client);
    history(&browser, &client, &base);
    inspection(&browser, &base, refused);
    feature(&browser, &client, &base);
    part_map(&browser, &client, &base);
    hostile_serial(&browser, &base);
}
