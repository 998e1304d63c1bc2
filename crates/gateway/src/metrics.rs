//! Runtime counters of the gateway process and their Prometheus text rendering
//! (`GET /metrics`, text exposition format 0.0.4). Label values are the stable `as_str()`
//! names of `borelink_net`'s reasons and push states and of `borelink_link`'s drop reasons;
//! every known one is present from the start.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Mutex, OnceLock};

use borelink_link::{LinkDrop, LinkSender, LinkStats};

use borelink_net::{DropReason, LossReason, PushState};

use crate::store::{NodeRow, StoreCounters, Totals};

/// Counters the runtime updates (since process start).
#[derive(Debug, Default)]
pub struct RuntimeMetrics {
    pub frames_received: AtomicU64,
    pub frames_transmitted: AtomicU64,
    pub link_errors: AtomicU64,
    dropped: Mutex<BTreeMap<&'static str, u64>>,
    /// The link's counters are read from it at render time (set once the link is open).
    link: OnceLock<LinkSender>,
    /// The HTTP server loop's counters (shared with `api::serve`).
    pub http: std::sync::Arc<crate::api::serve::ServeCounters>,
    /// The MQTT publisher's counters (all 0 without `[mqtt]`).
    pub mqtt: std::sync::Arc<crate::mqtt::MqttCounters>,
}

impl RuntimeMetrics {
    /// Reports the counters of `link` from now on (the first link attached stays).
    pub fn attach_link(&self, link: LinkSender) {
        let _ = self.link.set(link);
    }

    /// The attached link's counters (all zero before a link is attached).
    pub fn link_stats(&self) -> LinkStats {
        self.link.get().map(LinkSender::stats).unwrap_or_default()
    }

    pub fn frame_dropped(&self, reason: DropReason) {
        let mut d = self.dropped.lock().unwrap_or_else(|p| p.into_inner());
        *d.entry(reason.as_str()).or_default() += 1;
    }

    pub fn dropped(&self, reason: DropReason) -> u64 {
        let d = self.dropped.lock().unwrap_or_else(|p| p.into_inner());
        d.get(reason.as_str()).copied().unwrap_or(0)
    }

    /// Every known reason, counted so far or at 0.
    pub fn dropped_by_reason(&self) -> BTreeMap<&'static str, u64> {
        let mut all: BTreeMap<&'static str, u64> =
            DropReason::ALL.iter().map(|r| (r.as_str(), 0)).collect();
        let d = self.dropped.lock().unwrap_or_else(|p| p.into_inner());
        for (k, v) in d.iter() {
            all.insert(k, *v);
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
            escape(k)
        );
    }
    header(
        &mut o,
        "borelink_samples_lost_total",
        "counter",
        "Samples declared lost for good, by reason (all time).",
    );
    let mut reasons: BTreeMap<&str, u64> =
        LossReason::ALL.iter().map(|r| (r.as_str(), 0)).collect();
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
    let mut states: BTreeMap<&str, u64> = PushState::NAMES.iter().map(|s| (*s, 0)).collect();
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
        "borelink_link_dropped_total",
        "counter",
        "Datagrams or stream chunks the link dropped before they became frames since start, by reason.",
    );
    let link = rt.link_stats();
    for r in LinkDrop::ALL {
        let _ = writeln!(
            o,
            "borelink_link_dropped_total{{reason=\"{}\"}} {}",
            escape(r.as_str()),
            link.dropped(r)
        );
    }
    header(
        &mut o,
        "borelink_http_connections_refused_total",
        "counter",
        "HTTP API connections closed at once because the connection limit was reached, since start.",
    );
    let _ = writeln!(
        o,
        "borelink_http_connections_refused_total {}",
        get(&rt.http.refused_connections)
    );
    header(
        &mut o,
        "borelink_http_connection_errors_total",
        "counter",
        "HTTP API connections that ended in an error (header or body timeout, broken client), since start.",
    );
    let _ = writeln!(
        o,
        "borelink_http_connection_errors_total {}",
        get(&rt.http.connection_errors)
    );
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
    let health = store.health();
    header(
        &mut o,
        "borelink_store_write_failing",
        "gauge",
        "1 while the disk refuses the store's writes (full, I/O error): nothing more is acknowledged end to end until it writes again.",
    );
    let _ = writeln!(
        o,
        "borelink_store_write_failing {}",
        u8::from(health.failing.is_some())
    );
    header(
        &mut o,
        "borelink_store_write_failures_total",
        "counter",
        "Store writes the disk refused (full, I/O error) since start.",
    );
    let _ = writeln!(
        o,
        "borelink_store_write_failures_total {}",
        health.storage_failures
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
    // The MQTT publisher (docs/integration.md, "Backlog"); a gauge ends without `_total`.
    for (name, help, v) in rt.mqtt.rows() {
        let kind = if name.ends_with("_total") {
            "counter"
        } else {
            "gauge"
        };
        header(&mut o, name, kind, &format!("MQTT: {help}."));
        let _ = writeln!(o, "{name} {v}");
    }
    o
}

/// Escapes a label value (backslash, quote, newline).
fn escape(v: &str) -> String {
    v.replace('\\', "\\\\")
        .replace('"', "\\\"")
        .replace('\n', "\\n")
}
