//! Runtime counters of the gateway process and their Prometheus text rendering
//! (`GET /metrics`, text exposition format 0.0.4).

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;

use borelink_net::DropReason;

use crate::store::{NodeRow, StoreCounters, Totals};

/// The drop reasons known when this was written, so each series exists from the start (at 0);
/// reasons added to `borelink_net` later still appear once counted.
pub const DROP_REASONS: [DropReason; 6] = [
    DropReason::QueueFull,
    DropReason::NoRoute,
    DropReason::RetriesExhausted,
    DropReason::Corrupt,
    DropReason::Duplicate,
    DropReason::Oversize,
];

/// `QueueFull` -> `queue_full`: the label value of a reason (from its name, so it stays right
/// as the enum grows).
pub fn snake_case(debug_name: &str) -> String {
    let mut out = String::with_capacity(debug_name.len() + 4);
    for (i, c) in debug_name.chars().enumerate() {
        if c.is_ascii_uppercase() {
            if i > 0 {
                out.push('_');
            }
            out.push(c.to_ascii_lowercase());
        } else if c.is_ascii_alphanumeric() {
            out.push(c);
        }
    }
    out
}

pub fn drop_reason_name(r: DropReason) -> String {
    snake_case(&format!("{r:?}"))
}

const LOSS_REASONS: [&str; 3] = ["ring_overflow", "origin_restarted", "reorder_overflow"];
const PUSH_STATES: [&str; 4] = ["pending", "applied", "rejected", "failed"];

/// Counters the runtime updates (since process start).
#[derive(Debug, Default)]
pub struct RuntimeMetrics {
    pub frames_received: AtomicU64,
    pub frames_transmitted: AtomicU64,
    pub link_errors: AtomicU64,
    dropped: Mutex<BTreeMap<String, u64>>,
}

impl RuntimeMetrics {
    pub fn frame_dropped(&self, reason: DropReason) {
        let mut d = self.dropped.lock().unwrap_or_else(|p| p.into_inner());
        *d.entry(drop_reason_name(reason)).or_default() += 1;
    }

    pub fn dropped(&self, reason: DropReason) -> u64 {
        let d = self.dropped.lock().unwrap_or_else(|p| p.into_inner());
        d.get(&drop_reason_name(reason)).copied().unwrap_or(0)
    }

    /// Every reason counted so far plus every known reason (at 0).
    pub fn dropped_by_reason(&self) -> BTreeMap<String, u64> {
        let mut all: BTreeMap<String, u64> = DROP_REASONS
            .iter()
            .map(|r| (drop_reason_name(*r), 0))
            .collect();
        let d = self.dropped.lock().unwrap_or_else(|p| p.into_inner());
        for (k, v) in d.iter() {
            all.insert(k.clone(), *v);
        }
        all
    }
}

fn header(out: &mut String, name: &str, kind: &str, help: &str) {
    let _ = writeln!(out, "# HELP {name} {help}");
    let _ = writeln!(out, "# TYPE {name} {kind}");
}

/// Renders everything `/metrics` reports.
pub fn render(
    totals: &Totals,
    nodes: &[NodeRow],
    store: &StoreCounters,
    rt: &RuntimeMetrics,
) -> String {
    let mut o = String::with_capacity(2048);
    let get = |c: &AtomicU64| c.load(Ordering::Relaxed);

    header(
        &mut o,
        "borelink_samples_stored_total",
        "counter",
        "Samples stored in the database (all time).",
    );
    let _ = writeln!(o, "borelink_samples_stored_total {}", totals.samples_stored);
    header(
        &mut o,
        "borelink_duplicate_samples_total",
        "counter",
        "Samples received again and not stored twice (all time).",
    );
    let _ = writeln!(o, "borelink_duplicate_samples_total {}", totals.duplicates);

    header(
        &mut o,
        "borelink_frames_dropped_total",
        "counter",
        "Frames the gateway dropped since start, by reason.",
    );
    for (k, v) in rt.dropped_by_reason() {
        let _ = writeln!(
            o,
            "borelink_frames_dropped_total{{reason=\"{}\"}} {v}",
            escape(&k)
        );
    }
    header(
        &mut o,
        "borelink_samples_lost_total",
        "counter",
        "Samples declared lost for good, by reason (all time).",
    );
    let mut reasons: BTreeMap<&str, u64> = LOSS_REASONS.iter().map(|r| (*r, 0)).collect();
    for (k, v) in &totals.losses_by_reason {
        reasons.insert(k.as_str(), *v);
    }
    for (k, v) in reasons {
        let _ = writeln!(
            o,
            "borelink_samples_lost_total{{reason=\"{}\"}} {v}",
            escape(k)
        );
    }
    header(
        &mut o,
        "borelink_pushes",
        "gauge",
        "Parameter pushes by state (all time).",
    );
    let mut states: BTreeMap<&str, u64> = PUSH_STATES.iter().map(|s| (*s, 0)).collect();
    for (k, v) in &totals.pushes_by_state {
        states.insert(k.as_str(), *v);
    }
    for (k, v) in states {
        let _ = writeln!(o, "borelink_pushes{{state=\"{}\"}} {v}", escape(k));
    }

    header(
        &mut o,
        "borelink_frames_received_total",
        "counter",
        "Frames received on the link since start.",
    );
    let _ = writeln!(
        o,
        "borelink_frames_received_total {}",
        get(&rt.frames_received)
    );
    header(
        &mut o,
        "borelink_frames_transmitted_total",
        "counter",
        "Frames transmitted on the link since start.",
    );
    let _ = writeln!(
        o,
        "borelink_frames_transmitted_total {}",
        get(&rt.frames_transmitted)
    );
    header(
        &mut o,
        "borelink_link_errors_total",
        "counter",
        "Send or receive errors of the link since start.",
    );
    let _ = writeln!(o, "borelink_link_errors_total {}", get(&rt.link_errors));
    header(
        &mut o,
        "borelink_store_write_errors_total",
        "counter",
        "Store records that failed to write since start.",
    );
    let _ = writeln!(
        o,
        "borelink_store_write_errors_total {}",
        get(&store.write_errors)
    );
    header(
        &mut o,
        "borelink_store_commits_total",
        "counter",
        "Store transactions committed since start.",
    );
    let _ = writeln!(o, "borelink_store_commits_total {}", get(&store.commits));

    header(
        &mut o,
        "borelink_node_last_seen_timestamp_seconds",
        "gauge",
        "When each node was last heard (Unix time).",
    );
    for n in nodes {
        let _ = writeln!(
            o,
            "borelink_node_last_seen_timestamp_seconds{{node=\"{}\"}} {:.3}",
            n.id,
            n.last_seen_ms as f64 / 1000.0
        );
    }
    header(
        &mut o,
        "borelink_node_samples_stored_total",
        "counter",
        "Samples stored per node (all time).",
    );
    for n in nodes {
        let _ = writeln!(
            o,
            "borelink_node_samples_stored_total{{node=\"{}\"}} {}",
            n.id, n.samples_stored
        );
    }
    header(
        &mut o,
        "borelink_node_samples_lost_total",
        "counter",
        "Samples declared lost per node (all time).",
    );
    for n in nodes {
        let _ = writeln!(
            o,
            "borelink_node_samples_lost_total{{node=\"{}\"}} {}",
            n.id, n.samples_lost
        );
    }
    o
}

/// Escapes a label value (backslash, quote, newline).
fn escape(v: &str) -> String {
    v.replace('\\', "\\\\")
        .replace('"', "\\\"")
        .replace('\n', "\\n")
}
