//! Counters and latency histograms for `/metrics`, kept and written by `prometheus-client` in
//! the Prometheus text format 0.0.4 (content type
//! [`prometheus_client::encoding::prometheus_text::CONTENT_TYPE`]).

use prometheus_client::encoding::EncodeLabelSet;
use prometheus_client::encoding::prometheus_text;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::histogram::Histogram;
use prometheus_client::registry::Registry;

/// Upper bounds of the latency buckets, s.
const BUCKETS_S: [f64; 10] = [0.005, 0.01, 0.02, 0.03, 0.05, 0.1, 0.2, 0.5, 1.0, 5.0];

/// The verdicts that are always exported, 0 until the first one.
const VERDICTS: [&str; 3] = ["pass", "fail", "error"];

/// The labels of a request counter, in the order they are written.
#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
struct RequestLabels {
    /// Method and route template, `GET /v1/features`.
    route: String,
    /// HTTP status.
    status: u16,
}

/// The label of a latency histogram.
#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
struct RouteLabels {
    /// Method and route template.
    route: String,
}

/// The label of an outcome counter.
#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
struct VerdictLabels {
    /// `pass`, `fail` or `error`.
    verdict: String,
}

/// A histogram with the service's latency buckets (a `fn`, so that the family can make one).
fn latency_histogram() -> Histogram {
    Histogram::new(BUCKETS_S)
}

/// The service's counters.
pub struct Metrics {
    registry: Registry,
    requests: Family<RequestLabels, Counter>,
    latency: Family<RouteLabels, Histogram, fn() -> Histogram>,
    outcomes: Family<VerdictLabels, Counter>,
}

impl Default for Metrics {
    fn default() -> Self {
        let requests = Family::<RequestLabels, Counter>::default();
        let latency = Family::<RouteLabels, Histogram, fn() -> Histogram>::new_with_constructor(latency_histogram);
        let outcomes = Family::<VerdictLabels, Counter>::default();
        for verdict in VERDICTS {
            // Creating the series is the point; the guard it returns is released at once.
            let _ = outcomes.get_or_create(&VerdictLabels { verdict: verdict.into() });
        }
        let mut registry = Registry::default();
        // The encoder appends `_total` to counters itself.
        registry.register("holesight_http_requests", "HTTP requests by route and status", requests.clone());
        registry.register("holesight_http_request_duration_seconds", "Request latency by route", latency.clone());
        registry.register("holesight_inspections", "Inspections stored by verdict", outcomes.clone());
        Self { registry, requests, latency, outcomes }
    }
}

impl Metrics {
    /// Counts a request of a route (`GET /v1/features`) with its status and duration, s.
    pub fn request(&self, route: &str, status: u16, seconds: f64) {
        self.requests.get_or_create(&RequestLabels { route: route.into(), status }).inc();
        self.latency.get_or_create(&RouteLabels { route: route.into() }).observe(seconds);
    }

    /// Counts an inspection outcome (`pass`, `fail`, `error`).
    pub fn outcome(&self, verdict: &str) {
        self.outcomes.get_or_create(&VerdictLabels { verdict: verdict.into() }).inc();
    }

    /// The Prometheus text (format 0.0.4).
    pub fn render(&self) -> String {
        let mut out = String::new();
        // Writing into a `String` cannot fail.
        let _ = prometheus_text::encode(&mut out, &self.registry);
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lines_starting<'a>(text: &'a str, prefix: &str) -> Vec<&'a str> {
        text.lines().filter(|l| l.starts_with(prefix)).collect()
    }

    #[test]
    fn the_series_keep_their_names_and_labels() {
        let m = Metrics::default();
        m.request("GET /v1/features", 200, 0.004);
        m.request("POST /v1/inspections", 409, 0.05);
        m.outcome("fail");
        m.outcome("fail");
        let text = m.render();
        assert!(
            text.contains("holesight_http_requests_total{route=\"GET /v1/features\",status=\"200\"} 1\n"),
            "{text}"
        );
        assert!(text.contains("holesight_http_requests_total{route=\"POST /v1/inspections\",status=\"409\"} 1\n"));
        assert!(text.contains("holesight_inspections_total{verdict=\"fail\"} 2\n"), "{text}");
        assert!(text.contains("holesight_inspections_total{verdict=\"pass\"} 0\n"), "{text}");
        assert!(text.contains("holesight_inspections_total{verdict=\"error\"} 0\n"), "{text}");
        assert!(text.contains("# TYPE holesight_http_requests_total counter\n"), "{text}");
        assert!(text.contains("# TYPE holesight_http_request_duration_seconds histogram\n"), "{text}");
        assert!(!text.contains("_total_total") && !text.contains("# EOF"), "{text}");
    }

    #[test]
    fn the_outcomes_are_there_before_the_first_inspection() {
        let text = Metrics::default().render();
        for v in VERDICTS {
            assert!(text.contains(&format!("holesight_inspections_total{{verdict=\"{v}\"}} 0\n")), "{text}");
        }
    }

    #[test]
    fn quotes_backslashes_and_newlines_in_a_route_are_escaped() {
        let m = Metrics::default();
        m.request("GET /a\"b\\c\nd", 404, 0.001);
        let text = m.render();
        assert!(text.contains(r#"holesight_http_requests_total{route="GET /a\"b\\c\nd",status="404"} 1"#), "{text}");
        assert!(text.contains(r#"holesight_http_request_duration_seconds_count{route="GET /a\"b\\c\nd"} 1"#), "{text}");
        // Every sample stays on one line: a name, labels, one value.
        for line in text.lines().filter(|l| !l.starts_with('#')) {
            assert!(line.starts_with("holesight_"), "{line:?}");
        }
    }

    #[test]
    fn histogram_buckets_are_cumulative() {
        let m = Metrics::default();
        for s in [0.001, 0.004, 0.015, 0.3, 0.3, 2.0, 7.0] {
            m.request("GET /healthz", 200, s);
        }
        let text = m.render();
        let buckets = lines_starting(&text, "holesight_http_request_duration_seconds_bucket{route=\"GET /healthz\"");
        let le_counts: Vec<(&str, u64)> = buckets
            .iter()
            .map(|l| {
                let le = l.split("le=\"").nth(1).unwrap().split('"').next().unwrap();
                (le, l.rsplit(' ').next().unwrap().parse().unwrap())
            })
            .collect();
        let expected = [
            ("0.005", 2),
            ("0.01", 2),
            ("0.02", 3),
            ("0.03", 3),
            ("0.05", 3),
            ("0.1", 3),
            ("0.2", 3),
            ("0.5", 5),
            ("1", 5),
            ("5", 6),
            ("+Inf", 7),
        ];
        assert_eq!(le_counts, expected, "{text}");
        assert!(text.contains("holesight_http_request_duration_seconds_count{route=\"GET /healthz\"} 7\n"), "{text}");
        let sum: f64 = lines_starting(&text, "holesight_http_request_duration_seconds_sum{route=\"GET /healthz\"}")[0]
            .rsplit(' ')
            .next()
            .unwrap()
            .parse()
            .unwrap();
        assert!((sum - 9.62).abs() < 1e-9, "{sum}");
    }
}
