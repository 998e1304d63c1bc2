//! MQTT publication of the gateway (issue 13): the string's samples published from the
//! SQLite store to an MQTT broker after Sparkplug B (`spBv1.0/<group>/<type>/<edge
//! node>/<device>`, QoS 1), store and forward with the broker's acknowledgements recorded
//! (the cursor in `mqtt_cursors`), resumed after a broker outage or a gateway restart.
//!
//! - [`config`]: `[mqtt]` of the gateway config.
//! - [`sparkplug`]: topics, the Sparkplug B payload (prost), metric names.
//! - [`plan`]: the sans-IO planner (what to publish next, what an ack advances, births,
//!   deaths, the backlog bound).
//! - [`records`]: the non-sample records (node status, pushes, calibration results), their
//!   metric names and types.
//! - `source`: the store reads and the cursor; `client`: rumqttc and the loop.
//!
//! `docs/integration.md` is the consumer's description.

pub mod config;
pub mod plan;
pub mod records;
pub mod sparkplug;

mod client;
mod source;

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use tokio::sync::watch;
use tokio::task::JoinHandle;

pub use client::MqttError;
pub use config::MqttConfig;

/// The publisher's counters, read by `/metrics`.
#[derive(Debug, Default)]
pub struct MqttCounters {
    pub connected: AtomicU64,
    pub connections: AtomicU64,
    pub messages_published: AtomicU64,
    pub messages_acked: AtomicU64,
    pub samples_published: AtomicU64,
    pub samples_acked: AtomicU64,
    pub samples_skipped: AtomicU64,
    pub backlog_samples: AtomicU64,
    pub messages_rewound: AtomicU64,
    pub rows_refused: AtomicU64,
    pub cursor: AtomicU64,
    pub status_published: AtomicU64,
    pub status_acked: AtomicU64,
    pub pushes_published: AtomicU64,
    pub pushes_acked: AtomicU64,
    pub calibrations_published: AtomicU64,
    pub calibrations_acked: AtomicU64,
    pub status_cursor: AtomicU64,
    recorded_acked: AtomicU64,
}

impl MqttCounters {
    fn update(&self, plan: &plan::Planner, refused: u64) {
        let s = plan.stats();
        let set = |c: &AtomicU64, v: u64| c.store(v, Ordering::Relaxed);
        set(&self.connected, u64::from(s.connected));
        set(&self.connections, s.connections);
        set(&self.messages_published, s.messages_published);
        set(&self.messages_acked, s.messages_acked);
        set(&self.samples_published, s.samples_published);
        set(&self.samples_acked, s.samples_acked);
        set(&self.samples_skipped, s.samples_skipped);
        set(&self.backlog_samples, s.backlog_samples);
        set(&self.messages_rewound, s.messages_rewound);
        set(&self.rows_refused, refused);
        set(&self.cursor, u64::try_from(s.cursor).unwrap_or(0));
        set(&self.status_published, s.status_published);
        set(&self.status_acked, s.status_acked);
        set(&self.pushes_published, s.pushes_published);
        set(&self.pushes_acked, s.pushes_acked);
        set(&self.calibrations_published, s.calibrations_published);
        set(&self.calibrations_acked, s.calibrations_acked);
        set(
            &self.status_cursor,
            u64::try_from(s.status_cursor).unwrap_or(0),
        );
    }

    fn recorded_acked(&self) -> u64 {
        self.recorded_acked.load(Ordering::Relaxed)
    }

    fn set_recorded_acked(&self, v: u64) {
        self.recorded_acked.store(v, Ordering::Relaxed);
    }

    /// `(name, help, value)` of every counter, for the Prometheus text.
    pub fn rows(&self) -> Vec<(&'static str, &'static str, u64)> {
        let g = |c: &AtomicU64| c.load(Ordering::Relaxed);
        vec![
            (
                "borelink_mqtt_connected",
                "1 while connected to the broker",
                g(&self.connected),
            ),
            (
                "borelink_mqtt_connections_total",
                "broker connections accepted",
                g(&self.connections),
            ),
            (
                "borelink_mqtt_messages_published_total",
                "messages handed to the MQTT client (QoS 1)",
                g(&self.messages_published),
            ),
            (
                "borelink_mqtt_messages_acked_total",
                "messages the broker acknowledged (PUBACK)",
                g(&self.messages_acked),
            ),
            (
                "borelink_mqtt_samples_published_total",
                "samples in published DDATA messages (resends included)",
                g(&self.samples_published),
            ),
            (
                "borelink_mqtt_samples_acked_total",
                "samples in acknowledged DDATA messages (resends included)",
                g(&self.samples_acked),
            ),
            (
                "borelink_mqtt_samples_skipped_total",
                "samples never published: beyond mqtt.max_backlog_samples (still in SQLite)",
                g(&self.samples_skipped),
            ),
            (
                "borelink_mqtt_backlog_samples",
                "samples stored after the cursor at the last read",
                g(&self.backlog_samples),
            ),
            (
                "borelink_mqtt_messages_rewound_total",
                "messages in flight when a connection was lost (republished from the cursor)",
                g(&self.messages_rewound),
            ),
            (
                "borelink_mqtt_rows_refused_total",
                "samples rows that could not be read for publication",
                g(&self.rows_refused),
            ),
            (
                "borelink_mqtt_cursor",
                "highest samples.id acknowledged with everything before it",
                g(&self.cursor),
            ),
            (
                "borelink_mqtt_status_published_total",
                "node status DDATA messages published (resends included)",
                g(&self.status_published),
            ),
            (
                "borelink_mqtt_status_acked_total",
                "node status DDATA messages acknowledged",
                g(&self.status_acked),
            ),
            (
                "borelink_mqtt_pushes_published_total",
                "push DDATA messages published (one per push and state; resends included)",
                g(&self.pushes_published),
            ),
            (
                "borelink_mqtt_pushes_acked_total",
                "push DDATA messages acknowledged",
                g(&self.pushes_acked),
            ),
            (
                "borelink_mqtt_calibrations_published_total",
                "calibration result DDATA messages published (resends included)",
                g(&self.calibrations_published),
            ),
            (
                "borelink_mqtt_calibrations_acked_total",
                "calibration result DDATA messages acknowledged",
                g(&self.calibrations_acked),
            ),
            (
                "borelink_mqtt_status_cursor",
                "highest status_snapshots.id acknowledged with everything before it",
                g(&self.status_cursor),
            ),
        ]
    }
}

/// The store's sample reader for the WITS output (`crate::wits`): one read path.
pub(crate) fn source_for_wits(
    db: &std::path::Path,
) -> Result<source::Source, crate::store::StoreError> {
    source::Source::open(db, "", "")
}

/// Starts the publisher task on the gateway's database. `bd_seq` is Sparkplug's
/// birth-death sequence number of this run (the gateway's boot epoch, modulo 256).
pub fn start(
    cfg: &MqttConfig,
    db: &std::path::Path,
    bd_seq: u64,
    counters: Arc<MqttCounters>,
    stop: watch::Receiver<bool>,
) -> Result<JoinHandle<Result<(), MqttError>>, MqttError> {
    let publisher = client::Publisher::new(cfg, db, bd_seq, counters)?;
    Ok(tokio::spawn(publisher.run(stop)))
}
