//! `GET /metrics`: the service's counters and its jobs' gauges in the Prometheus text format
//! (version 0.0.4), the format every lab's monitoring scrapes.

use std::collections::BTreeMap;
use std::fmt::Write;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;

use super::jobs::{JobState, JobStore};

#[derive(Default)]
pub struct Metrics {
    /// Responses by status code.
    responses: Mutex<BTreeMap<u16, u64>>,
    /// Body bytes of file responses (shards, manifests).
    bytes_served: AtomicU64,
    /// Jobs whose generate process failed.
    job_failures: AtomicU64,
    /// Internal errors: 5xx responses and failed job bookkeeping.
    errors: AtomicU64,
    /// Request latency histogram, seconds.
    latency: Mutex<Histogram>,
}

/// Upper bounds of the latency buckets, seconds.
const BUCKETS_S: [f64; 10] = [0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 1.0, 5.0];

#[derive(Default)]
struct Histogram {
    counts: [u64; BUCKETS_S.len()],
    count: u64,
    sum_s: f64,
}

impl Metrics {
    pub fn response(&self, status: u16, latency_s: f64) {
        *self.responses.lock().expect("metrics lock").entry(status).or_default() += 1;
        if status >= 500 {
            self.error();
        }
        let mut h = self.latency.lock().expect("metrics lock");
        for (count, bound) in h.counts.iter_mut().zip(BUCKETS_S) {
            if latency_s <= bound {
                *count += 1;
            }
        }
        h.count += 1;
        h.sum_s += latency_s;
    }

    pub fn served(&self, bytes: u64) {
        self.bytes_served.fetch_add(bytes, Ordering::Relaxed);
    }

    pub fn job_failed(&self) {
        self.job_failures.fetch_add(1, Ordering::Relaxed);
    }

    pub fn error(&self) {
        self.errors.fetch_add(1, Ordering::Relaxed);
    }

    pub fn render(&self, jobs: &JobStore) -> String {
        let mut out = String::new();
        let all = jobs.all();
        let mut by_state: BTreeMap<&str, u64> = JobState::ALL.iter().map(|s| (s.name(), 0)).collect();
        let (mut units, mut samples) = (0u64, 0u64);
        for job in &all {
            *by_state.entry(job.state().name()).or_default() += 1;
            units += job.units_done() as u64;
            samples += job.samples();
        }
        gauge(&mut out, "khfarm_jobs", "Jobs by state.");
        for (state, n) in &by_state {
            let _ = writeln!(out, "khfarm_jobs{{state=\"{state}\"}} {n}");
        }
        gauge(&mut out, "khfarm_queue_depth", "Jobs waiting for a worker.");
        let _ = writeln!(out, "khfarm_queue_depth {}", by_state["queued"]);
        gauge(
            &mut out,
            "khfarm_units_done",
            "Work units finished and verified, over all jobs.",
        );
        let _ = writeln!(out, "khfarm_units_done {units}");
        gauge(
            &mut out,
            "khfarm_samples_done",
            "Samples in finished units, over all jobs.",
        );
        let _ = writeln!(out, "khfarm_samples_done {samples}");
        counter(
            &mut out,
            "khfarm_http_responses_total",
            "HTTP responses by status code.",
        );
        for (code, n) in self.responses.lock().expect("metrics lock").iter() {
            let _ = writeln!(out, "khfarm_http_responses_total{{code=\"{code}\"}} {n}");
        }
        counter(&mut out, "khfarm_served_bytes_total", "Body bytes of files served.");
        let _ = writeln!(
            out,
            "khfarm_served_bytes_total {}",
            self.bytes_served.load(Ordering::Relaxed)
        );
        counter(
            &mut out,
            "khfarm_job_failures_total",
            "Job runs whose generate process failed.",
        );
        let _ = writeln!(
            out,
            "khfarm_job_failures_total {}",
            self.job_failures.load(Ordering::Relaxed)
        );
        counter(
            &mut out,
            "khfarm_errors_total",
            "Internal errors (5xx responses, job bookkeeping).",
        );
        let _ = writeln!(out, "khfarm_errors_total {}", self.errors.load(Ordering::Relaxed));
        let h = self.latency.lock().expect("metrics lock");
        let _ = writeln!(out, "# HELP khfarm_http_request_duration_seconds Request latency.");
        let _ = writeln!(out, "# TYPE khfarm_http_request_duration_seconds histogram");
        for (count, bound) in h.counts.iter().zip(BUCKETS_S) {
            let _ = writeln!(
                out,
                "khfarm_http_request_duration_seconds_bucket{{le=\"{bound}\"}} {count}"
            );
        }
        let _ = writeln!(
            out,
            "khfarm_http_request_duration_seconds_bucket{{le=\"+Inf\"}} {}",
            h.count
        );
        let _ = writeln!(out, "khfarm_http_request_duration_seconds_sum {}", h.sum_s);
        let _ = writeln!(out, "khfarm_http_request_duration_seconds_count {}", h.count);
        out
    }
}

fn gauge(out: &mut String, name: &str, help: &str) {
    let _ = writeln!(out, "# HELP {name} {help}\n# TYPE {name} gauge");
}

fn counter(out: &mut String, name: &str, help: &str) {
    let _ = writeln!(out, "# HELP {name} {help}\n# TYPE {name} counter");
}
