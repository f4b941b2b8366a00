//! Counters and latency histograms for `/metrics` (Prometheus text format 0.0.4).

use std::collections::BTreeMap;
use std::sync::Mutex;

const BUCKETS_S: [f64; 10] = [0.005, 0.01, 0.02, 0.03, 0.05, 0.1, 0.2, 0.5, 1.0, 5.0];

#[derive(Default)]
struct Histogram {
    counts: [u64; BUCKETS_S.len()],
    count: u64,
    sum: f64,
}

/// The service's counters.
#[derive(Default)]
pub struct Metrics {
    requests: Mutex<BTreeMap<(String, u16), u64>>,
    latency: Mutex<BTreeMap<String, Histogram>>,
    outcomes: Mutex<BTreeMap<String, u64>>,
}

impl Metrics {
    /// Counts a request of a route with its status and duration.
    pub fn request(&self, route: &str, status: u16, seconds: f64) {
        if let Ok(mut r) = self.requests.lock() {
            *r.entry((route.to_string(), status)).or_default() += 1;
        }
        if let Ok(mut l) = self.latency.lock() {
            let h = l.entry(route.to_string()).or_default();
            for (i, b) in BUCKETS_S.iter().enumerate() {
                if seconds <= *b {
                    h.counts[i] += 1;
                }
            }
            h.count += 1;
            h.sum += seconds;
        }
    }

    /// Counts an inspection outcome (`pass`, `fail`, `error`).
    pub fn outcome(&self, verdict: &str) {
        if let Ok(mut o) = self.outcomes.lock() {
            *o.entry(verdict.to_string()).or_default() += 1;
        }
    }

    /// The Prometheus text.
    pub fn render(&self) -> String {
        use std::fmt::Write;
        let mut out = String::new();
        out.push_str("# HELP holesight_http_requests_total HTTP requests by route and status.\n# TYPE holesight_http_requests_total counter\n");
        if let Ok(r) = self.requests.lock() {
            for ((route, status), n) in r.iter() {
                let _ = writeln!(out, "holesight_http_requests_total{{route=\"{route}\",status=\"{status}\"}} {n}");
            }
        }
        out.push_str("# HELP holesight_http_request_duration_seconds Request latency by route.\n# TYPE holesight_http_request_duration_seconds histogram\n");
        if let Ok(l) = self.latency.lock() {
            for (route, h) in l.iter() {
                for (b, c) in BUCKETS_S.iter().zip(h.counts) {
                    let _ = writeln!(
                        out,
                        "holesight_http_request_duration_seconds_bucket{{route=\"{route}\",le=\"{b}\"}} {c}"
                    );
                }
                let _ = writeln!(
                    out,
                    "holesight_http_request_duration_seconds_bucket{{route=\"{route}\",le=\"+Inf\"}} {}",
                    h.count
                );
                let _ = writeln!(out, "holesight_http_request_duration_seconds_sum{{route=\"{route}\"}} {}", h.sum);
                let _ = writeln!(out, "holesight_http_request_duration_seconds_count{{route=\"{route}\"}} {}", h.count);
            }
        }
        out.push_str("# HELP holesight_inspections_total Inspections stored by verdict.\n# TYPE holesight_inspections_total counter\n");
        if let Ok(o) = self.outcomes.lock() {
            for v in ["pass", "fail", "error"] {
                let _ =
                    writeln!(out, "holesight_inspections_total{{verdict=\"{v}\"}} {}", o.get(v).copied().unwrap_or(0));
            }
        }
        out
    }
}
