//! Hostile input against the real server on 127.0.0.1: more than a thousand malformed requests
//! of more than thirty kinds, seeded, from broken HTTP framing to meta JSON of the wrong shape,
//! images that are not images, bad queries, ids and methods. Every answer is a 4xx (a
//! broken framing may also just be closed), every API answer a JSON problem with its `kind`;
//! no 5xx, no panic or internal error in the server's log, the stored history byte for byte
//! unchanged, and `/healthz` answering after.

mod common;

use common::captures::ph001;
use common::client::{ADMIN, CELL, Client, VIEWER};
use common::http::{Response, multipart, request_at};
use common::{PNG_SIGNATURE, SplitMix, png_chunk};
use serde_json::{Value, json};
use std::io::{Read, Write};

const SEED: u64 = 0x0bad_5eed;
const VARIANTS: usize = 28;

/// One malformed request.
enum Req {
    /// Through the HTTP client: method, path, headers, body.
    Http(&'static str, String, Vec<(&'static str, String)>, Vec<u8>),
    /// Raw bytes on a new connection (broken framing); the write side is then shut.
    Raw(Vec<u8>),
}

/// What every kind may use: a valid meta and images, tokens.
struct Ctx {
    meta: Value,
    laser: Vec<u8>,
    led: Vec<u8>,
}

impl Ctx {
    fn meta_with(&self, f: impl FnOnce(&mut Value)) -> Vec<u8> {
        let mut m = self.meta.clone();
        f(&mut m);
        m.to_string().into_bytes()
    }

    /// A multipart POST of `parts` with the cell's token.
    fn post(&self, parts: &[(&str, &[u8])]) -> Req {
        let (ct, body) = multipart(parts);
        Req::Http("POST", "/v1/inspections".into(), vec![("Content-Type", ct), ("Authorization", CELL.into())], body)
    }

    /// A POST with the valid images and this meta.
    fn post_meta(&self, meta: &[u8]) -> Req {
        self.post(&[("laser", &self.laser), ("led", &self.led), ("meta", meta)])
    }

    /// A POST with the valid meta and this laser image.
    fn post_laser(&self, laser: &[u8]) -> Req {
        self.post(&[("laser", laser), ("led", &self.led), ("meta", &self.meta.to_string().into_bytes())])
    }
}

fn get(path: String, token: &str) -> Req {
    Req::Http("GET", path, vec![("Authorization", token.into())], Vec::new())
}

fn raw(text: &str) -> Req {
    Req::Raw(text.as_bytes().to_vec())
}

type Kind = (&'static str, fn(&Ctx, &mut SplitMix) -> Req);

/// Broken HTTP framing, below the API.
fn framing_kinds() -> Vec<Kind> {
    vec![
        ("garbage request line", |_, r| Req::Raw([r.bytes(40), b"\r\n\r\n".to_vec()].concat())),
        ("unknown HTTP version", |_, r| {
            raw(&format!("GET /healthz HTTP/{}.{}\r\n\r\n", r.below(2, 10), r.below(0, 9)))
        }),
        ("header line without a colon", |_, r| raw(&format!("GET /healthz HTTP/1.1\r\nHost x{}\r\n\r\n", r.next()))),
        ("header name with a space", |_, r| raw(&format!("GET /healthz HTTP/1.1\r\nBad Name{}: x\r\n\r\n", r.next()))),
        ("header of over 128 KiB", |_, r| {
            raw(&format!("GET /healthz HTTP/1.1\r\nX-Big: {}\r\n\r\n", "a".repeat(r.below(131_072, 400_000) as usize)))
        }),
        ("thousands of headers", |_, r| {
            let headers: String = (0..r.below(1000, 3000)).map(|i| format!("X-H{i}: v\r\n")).collect();
            raw(&format!("GET /healthz HTTP/1.1\r\n{headers}\r\n"))
        }),
        ("non-numeric Content-Length", |_, r| {
            raw(&format!("POST /v1/inspections HTTP/1.1\r\nContent-Length: {}x\r\n\r\nabc", r.below(1, 99)))
        }),
        ("two different Content-Lengths", |_, r| {
            let n = r.below(1, 50);
            raw(&format!("POST /v1/inspections HTTP/1.1\r\nContent-Length: {n}\r\nContent-Length: {}\r\n\r\n", n + 1))
        }),
        ("Content-Length with chunked", |_, r| {
            let n = r.below(5, 50);
            raw(&format!(
                "POST /v1/inspections HTTP/1.1\r\nContent-Length: {n}\r\nTransfer-Encoding: chunked\r\n\r\n0\r\n\r\n"
            ))
        }),
        ("bad chunk size", |_, r| {
            raw(&format!("POST /v1/inspections HTTP/1.1\r\nTransfer-Encoding: chunked\r\n\r\nz{}\r\nabc\r\n", r.next()))
        }),
        ("body shorter than its Content-Length", |ctx, r| {
            let cut = r.below(10, 2000) as usize;
            let (ct, body) = multipart(&[("meta", &ctx.meta.to_string().into_bytes())]);
            let head = format!(
                "POST /v1/inspections HTTP/1.1\r\nAuthorization: {CELL}\r\nContent-Type: {ct}\r\nContent-Length: {}\r\n\r\n",
                body.len() + cut
            );
            Req::Raw([head.as_bytes(), &body].concat())
        }),
        ("control and non-UTF-8 bytes in the path", |_, r| {
            Req::Raw([b"GET /v1/inspections/".to_vec(), r.bytes(6), b" HTTP/1.1\r\n\r\n".to_vec()].concat())
        }),
    ]
}

/// Bodies of POST /v1/inspections that are not a multipart body with its three parts.
fn body_kinds() -> Vec<Kind> {
    vec![
        ("POST without a content type", |ctx, _| {
            Req::Http(
                "POST",
                "/v1/inspections".into(),
                vec![("Authorization", CELL.into())],
                ctx.meta.to_string().into(),
            )
        }),
        ("POST as JSON", |ctx, _| {
            let headers = vec![("Authorization", CELL.into()), ("Content-Type", "application/json".into())];
            Req::Http("POST", "/v1/inspections".into(), headers, ctx.meta.to_string().into())
        }),
        ("multipart without a boundary", |ctx, _| {
            let (_, body) = multipart(&[("meta", &ctx.meta.to_string().into_bytes())]);
            let headers = vec![("Authorization", CELL.into()), ("Content-Type", "multipart/form-data".into())];
            Req::Http("POST", "/v1/inspections".into(), headers, body)
        }),
        ("multipart with another boundary", |ctx, r| {
            let (_, body) = multipart(&[("laser", &ctx.laser), ("meta", &ctx.meta.to_string().into_bytes())]);
            let ct = format!("multipart/form-data; boundary=other-{}", r.next());
            Req::Http(
                "POST",
                "/v1/inspections".into(),
                vec![("Authorization", CELL.into()), ("Content-Type", ct)],
                body,
            )
        }),
        ("multipart cut short", |ctx, r| {
            let meta = ctx.meta.to_string().into_bytes();
            let (ct, body) = multipart(&[("laser", b"x"), ("led", b"y"), ("meta", &meta)]);
            let cut = r.below(1, body.len() as u64 - 12) as usize;
            Req::Http(
                "POST",
                "/v1/inspections".into(),
                vec![("Authorization", CELL.into()), ("Content-Type", ct)],
                body[..cut].to_vec(),
            )
        }),
        ("a part missing", |ctx, r| {
            let meta = ctx.meta.to_string().into_bytes();
            let mut parts = vec![("laser", &ctx.laser[..]), ("led", &ctx.led[..]), ("meta", &meta[..])];
            parts.remove(r.below(0, 3) as usize);
            ctx.post(&parts)
        }),
        ("a part twice", |ctx, r| {
            let meta = ctx.meta.to_string().into_bytes();
            let mut parts = vec![("laser", &ctx.laser[..]), ("led", &ctx.led[..]), ("meta", &meta[..])];
            parts.push(parts[r.below(0, 3) as usize]);
            ctx.post(&parts)
        }),
        ("an unknown part", |ctx, r| {
            let name = format!("part{}", r.next());
            let meta = ctx.meta.to_string().into_bytes();
            ctx.post(&[("laser", &ctx.laser), ("led", &ctx.led), ("meta", &meta), (&name, b"x")])
        }),
    ]
}

/// Meta parts that are not the spec's object.
fn meta_kinds() -> Vec<Kind> {
    vec![
        ("meta not JSON", |ctx, r| {
            let n = r.below(1, 300) as usize;
            ctx.post_meta(&r.bytes(n))
        }),
        ("meta as an array", |ctx, r| {
            ctx.post_meta(json!([format!("r{}", r.next()), "c1", "S1", "PH001"]).to_string().as_bytes())
        }),
        ("meta field of the wrong type", |ctx, r| {
            let field = *r.pick(&["request_id", "cell", "part_serial", "feature", "joints"]);
            ctx.post_meta(&ctx.meta_with(|m| m[field] = json!([1, 2])))
        }),
        ("meta with an unknown field", |ctx, r| {
            ctx.post_meta(&ctx.meta_with(|m| m[format!("x{}", r.next())] = json!(1)))
        }),
        ("meta without request_id or feature", |ctx, r| {
            let field = *r.pick(&["request_id", "feature"]);
            ctx.post_meta(&ctx.meta_with(|m| drop(m.as_object_mut().unwrap().remove(field))))
        }),
        ("meta with joints and a flange pose", |ctx, _| {
            let pose = json!({"position_mm": [700.0, 0.0, 400.0], "rotation_vector": [0.0, 0.0, 0.0]});
            ctx.post_meta(&ctx.meta_with(|m| m["flange_pose"] = pose))
        }),
        ("a name too long, blank or with a control character", |ctx, r| {
            let field = *r.pick(&["request_id", "cell", "part_serial"]);
            let value = match r.below(0, 3) {
                0 => "n".repeat(r.below(201, 100_000) as usize),
                1 => " ".repeat(r.below(0, 4) as usize),
                _ => format!("S{}\u{7}\n", r.next()),
            };
            ctx.post_meta(&ctx.meta_with(|m| m[field] = json!(value)))
        }),
        ("unknown feature", |ctx, r| {
            let name = r.pick(&["<script>alert(1)</script>", "PH001\u{0}", "../../etc", "Ω≈ç√"]).to_string();
            let name = format!("{name}{}", r.next());
            ctx.post_meta(&ctx.meta_with(|m| m["feature"] = json!(name)))
        }),
        ("a joint missing or unknown", |ctx, r| {
            ctx.post_meta(&ctx.meta_with(|m| {
                let joints = m["joints"].as_object_mut().unwrap();
                let first = joints.keys().next().unwrap().clone();
                let value = joints.remove(&first).unwrap();
                if r.next() % 2 == 0 {
                    joints.insert(format!("joint_{}", r.next()), value);
                }
            }))
        }),
        ("a joint beyond its limits", |ctx, r| {
            let value = *r.pick(&[4.0, -7.0, 1e300, -1e300, 1e15]);
            ctx.post_meta(
                &ctx.meta_with(|m| *m["joints"].as_object_mut().unwrap().values_mut().next().unwrap() = json!(value)),
            )
        }),
        ("a number beyond f64", |ctx, r| {
            let text =
                ctx.meta.to_string().replacen("\"joints\":{", &format!("\"joints\":{{\"x{}\":1e999,", r.next()), 1);
            ctx.post_meta(text.as_bytes())
        }),
        ("a flange pose of the wrong shape or size", |ctx, r| {
            let pose = r
                .pick(&[
                    json!({"position_mm": [1.0, 2.0], "rotation_vector": [0.0, 0.0, 0.0]}),
                    json!({"position_mm": [1e308, 0.0, 0.0], "rotation_vector": [0.0, 0.0, 0.0]}),
                    json!({"position_mm": [700.0, 0.0, 400.0], "rotation_vector": [1e308, 1e308, 0.0]}),
                    json!({"position_mm": "here", "rotation_vector": [0.0, 0.0, 0.0]}),
                ])
                .clone();
            ctx.post_meta(&ctx.meta_with(|m| {
                m.as_object_mut().unwrap().remove("joints");
                m["flange_pose"] = pose;
            }))
        }),
    ]
}

/// Images that are not the sensor's images.
fn image_kinds() -> Vec<Kind> {
    vec![
        ("laser not an image", |ctx, r| {
            let n = r.below(1, 5000) as usize;
            ctx.post_laser(&r.bytes(n))
        }),
        ("a truncated PNG", |ctx, r| ctx.post_laser(&ctx.laser[..r.below(100, ctx.laser.len() as u64 / 2) as usize])),
        ("a PNG declaring a huge size", |ctx, r| {
            let (w, h) = (r.below(20_000, 1 << 31) as u32, r.below(20_000, 1 << 31) as u32);
            let mut ihdr = w.to_be_bytes().to_vec();
            ihdr.extend_from_slice(&h.to_be_bytes());
            ihdr.extend_from_slice(&[8, 0, 0, 0, 0]);
            let png = [&PNG_SIGNATURE[..], &png_chunk(b"IHDR", &ihdr), &png_chunk(b"IEND", &[])].concat();
            ctx.post_laser(&png)
        }),
        ("a body over the limit", |ctx, r| ctx.post_laser(&vec![r.next() as u8; 5 << 20])),
    ]
}

/// Queries, ids, routes, methods and tokens the API refuses.
fn api_kinds() -> Vec<Kind> {
    vec![
        ("no or an unknown token", |ctx, r| {
            let meta = ctx.meta.to_string().into_bytes();
            let (ct, body) = multipart(&[("laser", &ctx.laser), ("led", &ctx.led), ("meta", &meta)]);
            let mut headers = vec![("Content-Type", ct)];
            if r.next() % 2 == 0 {
                headers.push(("Authorization", format!("Bearer guess-{}", r.next())));
            }
            Req::Http("POST", "/v1/inspections".into(), headers, body)
        }),
        ("a role that may not", |_, r| {
            if r.next() % 2 == 0 {
                get("/v1/inspections".into(), CELL)
            } else {
                Req::Http(
                    "DELETE",
                    "/v1/features/PH001/baseline".into(),
                    vec![("Authorization", VIEWER.into())],
                    Vec::new(),
                )
            }
        }),
        ("history with a bad query", |_, r| {
            let q = r.pick(&[
                "limit=-1",
                "limit=abc",
                "limit=99999999999999999999",
                "verdict=maybe",
                "since=yesterday",
                "until=2026-13-45T00:00:00Z",
                "colour=red",
                "cursor=%00",
                "cursor=abc",
                "limit=",
            ]);
            get(format!("/v1/inspections?{q}&n={}", r.below(0, 9)), VIEWER)
        }),
        ("an inspection id not canonical", |_, r| {
            let id = r.pick(&["+1", "01", "1.0", "-1", "1e3", "99999999999999999999", "abc", "%20"]);
            get(format!("/v1/inspections/{id}"), VIEWER)
        }),
        ("an image of no such kind", |_, r| {
            let which = r.pick(&["passwd", "..%2F..%2Fetc%2Fpasswd", "LASER", "overlay.png", "%00"]);
            get(format!("/v1/inspections/1/images/{which}"), VIEWER)
        }),
        ("statistics or spc with bad parameters", |_, r| {
            let path = r.pick(&[
                "/v1/features/PH999/stats",
                "/v1/features/PH001/stats?since=never",
                "/v1/features/PH001/spc?rules=we-9",
                "/v1/features/PH001/spc?characteristic=colour",
                "/v1/features/%3Cscript%3E/spc",
                "/v1/alerts?recent=-4",
            ]);
            get(path.to_string(), VIEWER)
        }),
        ("a baseline with a bad body", |_, r| {
            let body = r.pick(&[
                "{",
                "[]",
                "{\"from_id\": \"one\"}",
                "{\"since\": \"soon\"}",
                "{\"from_id\": 5, \"to_id\": 1}",
            ]);
            let headers = vec![("Authorization", ADMIN.into()), ("Content-Type", "application/json".into())];
            Req::Http("PUT", "/v1/features/PH001/baseline".into(), headers, body.as_bytes().to_vec())
        }),
        ("a method the route does not take", |_, r| {
            let (method, path) = *r.pick(&[
                ("DELETE", "/v1/inspections"),
                ("PATCH", "/v1/inspections/1"),
                ("PUT", "/healthz"),
                ("POST", "/v1/features"),
            ]);
            Req::Http(method, path.into(), vec![("Authorization", ADMIN.into())], Vec::new())
        }),
        ("no such route", |_, r| get(format!("/v2/{}", r.next()), VIEWER)),
    ]
}

/// Sends raw bytes, shuts the write side, reads what comes back (bounded).
fn send_raw(addr: &str, bytes: &[u8]) -> Vec<u8> {
    let mut s = std::net::TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(std::time::Duration::from_secs(20))).unwrap();
    let _ = s.write_all(bytes);
    let _ = s.shutdown(std::net::Shutdown::Write);
    let mut answer = Vec::new();
    let _ = s.read_to_end(&mut answer);
    answer
}

fn status_of(raw: &[u8]) -> Option<u16> {
    std::str::from_utf8(raw.get(..12)?).ok()?.split_whitespace().nth(1)?.parse().ok()
}

/// Checks one answer; `Err` says what is wrong.
fn judge(addr: &str, req: &Req) -> Result<u16, String> {
    match req {
        Req::Raw(bytes) => match status_of(&send_raw(addr, bytes)) {
            None => Ok(0), // closed without an answer: allowed for broken framing
            Some(s) if (400..500).contains(&s) => Ok(s),
            Some(s) => Err(format!("status {s}")),
        },
        Req::Http(method, path, headers, body) => {
            let headers: Vec<(&str, &str)> = headers.iter().map(|(k, v)| (*k, v.as_str())).collect();
            let r: Response = request_at(addr, method, path, &headers, body).map_err(|e| format!("no answer: {e}"))?;
            if !(400..500).contains(&r.status) {
                return Err(format!("status {}: {}", r.status, r.text()));
            }
            let problem: Value =
                serde_json::from_slice(&r.body).map_err(|_| format!("{} not JSON: {}", r.status, r.text()))?;
            match problem["kind"].as_str() {
                Some(kind) if !kind.is_empty() => Ok(r.status),
                _ => Err(format!("{} without a kind: {}", r.status, r.text())),
            }
        }
    }
}

#[test]
fn over_a_thousand_malformed_requests_of_over_thirty_kinds_change_nothing() {
    let c = ph001();
    let dir = common::temp_dir("hostile");
    let log = dir.join("server.log");
    let client = Client::start_logged(&dir, dir.join("h.db"), "", &log);
    let meta: Value = serde_json::from_slice(&c.meta(0, "r-good", "c1", "S1")).unwrap();
    let stored =
        client.post(&[("laser", &c.laser[0]), ("led", &c.led[0]), ("meta", &meta.to_string().into_bytes())], CELL);
    assert_eq!(stored.status, 201, "{}", stored.text());
    let history_before = client.get("/v1/inspections?limit=100").body;
    let mut bad_meta = meta.clone();
    bad_meta["request_id"] = json!("r-hostile");
    let ctx = Ctx { meta: bad_meta, laser: c.laser[1].clone(), led: c.led[1].clone() };
    let kinds: Vec<Kind> = [framing_kinds(), body_kinds(), meta_kinds(), image_kinds(), api_kinds()].concat();
    let mut rng = SplitMix(SEED);
    let (mut sent, mut failures) = (0, Vec::new());
    for (name, make) in &kinds {
        for _ in 0..VARIANTS {
            let req = make(&ctx, &mut rng);
            sent += 1;
            if let Err(e) = judge(&client.server.addr, &req) {
                failures.push(format!("{name}: {e}"));
            }
        }
    }
    println!("hostile: seed {SEED:#x}, {sent} requests of {} kinds, {} wrong answers", kinds.len(), failures.len());
    assert!(kinds.len() >= 30 && sent > 1000);
    assert!(
        failures.is_empty(),
        "{} wrong answers:\n{}",
        failures.len(),
        failures[..failures.len().min(20)].join("\n")
    );
    assert_eq!(client.call("GET", "/healthz", None, None, &[]).status, 200);
    assert_eq!(client.get("/v1/inspections?limit=100").body, history_before, "the stored history changed");
    let text = std::fs::read_to_string(&log).unwrap();
    for bad in ["panicked", "internal error"] {
        assert!(!text.contains(bad), "the server's log says {bad:?}:\n{text}");
    }
}
