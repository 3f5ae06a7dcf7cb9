//! Prometheus metrics (OpenMetrics text at `GET /metrics`).

use prometheus_client::encoding::EncodeLabelSet;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::metrics::histogram::{exponential_buckets, Histogram};
use prometheus_client::registry::{Registry, Unit};

pub const CONTENT_TYPE: &str = "application/openmetrics-text; version=1.0.0; charset=utf-8";

#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct RequestLabels {
    /// [`route_of`] the path.
    pub route: &'static str,
    /// [`method_of`] the method.
    pub method: &'static str,
    pub status: u16,
}

#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct RouteLabels {
    pub route: &'static str,
}

#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct StageLabels {
    pub stage: &'static str,
}

fn latency_histogram() -> Histogram {
    // 0.5 ms … ~8 s.
    Histogram::new(exponential_buckets(0.0005, 2.0, 15))
}

fn stage_histogram() -> Histogram {
    // 50 µs … ~0.8 s.
    Histogram::new(exponential_buckets(0.00005, 2.0, 15))
}

pub struct Metrics {
    registry: Registry,
    pub requests: Family<RequestLabels, Counter>,
    pub duration: Family<RouteLabels, Histogram, fn() -> Histogram>,
    pub stages: Family<StageLabels, Histogram, fn() -> Histogram>,
    pub glb_bytes: Histogram,
    pub in_flight: Gauge,
    pub jobs_in_flight: Gauge,
    pub overload_rejections: Counter,
}

impl Default for Metrics {
    fn default() -> Self {
        Metrics::new()
    }
}

impl Metrics {
    pub fn new() -> Metrics {
        let mut registry = Registry::default();
        let requests = Family::<RequestLabels, Counter>::default();
        let duration = Family::<RouteLabels, Histogram, fn() -> Histogram>::new_with_constructor(latency_histogram);
        let stages = Family::<StageLabels, Histogram, fn() -> Histogram>::new_with_constructor(stage_histogram);
        // 64 KiB … 32 MiB.
        let glb_bytes = Histogram::new(exponential_buckets(65536.0, 2.0, 10));
        let in_flight = Gauge::default();
        let jobs_in_flight = Gauge::default();
        let overload_rejections = Counter::default();
        registry.register("http_requests", "HTTP requests by route, method and status", requests.clone());
        registry.register_with_unit(
            "http_request_duration",
            "Time from request head to response head, by route",
            Unit::Seconds,
            duration.clone(),
        );
        registry.register_with_unit(
            "synthesis_stage",
            "Wall time of each stage of a synthesis or transfer",
            Unit::Seconds,
            stages.clone(),
        );
        registry.register_with_unit("glb", "Size of each .glb response", Unit::Bytes, glb_bytes.clone());
        registry.register("http_requests_in_flight", "HTTP requests being served", in_flight.clone());
        registry.register(
            "synthesis_jobs_in_flight",
            "Synthesis jobs running on a worker (at most FACESYNTH_WORKERS)",
            jobs_in_flight.clone(),
        );
        registry.register(
            "overload_rejections",
            "Requests refused with 503 because every concurrency slot was taken",
            overload_rejections.clone(),
        );
        Metrics { registry, requests, duration, stages, glb_bytes, in_flight, jobs_in_flight, overload_rejections }
    }

    pub fn stage(&self, stage: &'static str, seconds: f64) {
        self.stages.get_or_create(&StageLabels { stage }).observe(seconds);
    }

    pub fn encode(&self) -> String {
        let mut text = String::new();
        // Writing into a String cannot fail.
        let _ = prometheus_client::encoding::text::encode(&mut text, &self.registry);
        text
    }
}

/// The method as a label: one of the nine standard methods (RFC 9110 and PATCH), or
/// `other` for every extension method (bounded label cardinality: the method is the
/// client's choice, any token of any length).
pub fn method_of(method: &axum::http::Method) -> &'static str {
    match method.as_str() {
        "GET" => "GET",
        "HEAD" => "HEAD",
        "POST" => "POST",
        "PUT" => "PUT",
        "DELETE" => "DELETE",
        "CONNECT" => "CONNECT",
        "OPTIONS" => "OPTIONS",
        "TRACE" => "TRACE",
        "PATCH" => "PATCH",
        _ => "other",
    }
}

/// The route template a path belongs to (bounded label cardinality).
pub fn route_of(path: &str) -> &'static str {
    match path {
        "/v1/synthesize" => "/v1/synthesize",
        "/v1/transfer" => "/v1/transfer",
        "/v1/model" => "/v1/model",
        "/healthz" => "/healthz",
        "/readyz" => "/readyz",
        "/metrics" => "/metrics",
        "/openapi.yaml" => "/openapi.yaml",
        "/" => "/",
        p if p.starts_with("/v1/examples/") && !p["/v1/examples/".len()..].contains('/') => "/v1/examples/{id}",
        _ => "other",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn families_encode_with_the_documented_names() {
        let m = Metrics::new();
        m.requests.get_or_create(&RequestLabels { route: "/healthz", method: "GET", status: 200 }).inc();
        m.duration.get_or_create(&RouteLabels { route: "/healthz" }).observe(0.001);
        m.stage("shape", 0.002);
        m.glb_bytes.observe(1e6);
        m.overload_rejections.inc();
        let text = m.encode();
        for name in [
            r#"http_requests_total{route="/healthz",method="GET",status="200"} 1"#,
            r#"http_request_duration_seconds_bucket{le="0.001",route="/healthz"} 1"#,
            r#"synthesis_stage_seconds_count{stage="shape"} 1"#,
            "glb_bytes_count 1",
            "http_requests_in_flight 0",
            "overload_rejections_total 1",
        ] {
            assert!(text.contains(name), "{name} missing from\n{text}");
        }
    }

    #[test]
    fn routes_are_templated() {
        assert_eq!(route_of("/v1/examples/S001"), "/v1/examples/{id}");
        assert_eq!(route_of("/v1/examples/S001/x"), "other");
        assert_eq!(route_of("/nope"), "other");
        assert_eq!(route_of("/v1/synthesize/"), "other");
        assert_eq!(route_of(&format!("/{}", "x".repeat(2000))), "other");
    }

    #[test]
    fn only_the_standard_methods_are_labels() {
        use axum::http::Method;
        for m in [
            Method::GET,
            Method::HEAD,
            Method::POST,
            Method::PUT,
            Method::DELETE,
            Method::CONNECT,
            Method::OPTIONS,
            Method::TRACE,
            Method::PATCH,
        ] {
            assert_eq!(method_of(&m), m.as_str());
        }
        let long = "M".repeat(2000);
        for m in ["M123", "get", "PROPFIND", "QUERY", long.as_str()] {
            assert_eq!(method_of(&Method::from_bytes(m.as_bytes()).unwrap()), "other", "{m}");
        }
    }
}
