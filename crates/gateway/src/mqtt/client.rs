//! The publisher's edge: one rumqttc client per connection (a fresh client after every loss,
//! so rumqttc holds no replay of its own: what to resend is the planner's decision), the
//! store reads and cursor writes (`mqtt::source`), and the loop feeding the planner
//! (`mqtt::plan`) the connection's events, packet ids, acknowledgements, rows and `now`.

use std::sync::Arc;
use std::time::Duration;

use rumqttc::{AsyncClient, Event, Incoming, LastWill, MqttOptions, Outgoing, QoS, Transport};
use tokio::sync::{mpsc, watch};

use super::config::{parse_url, read_credentials, MqttConfig};
use super::plan::{death, PlanConfig, Planner};
use super::source::Source;
use super::MqttCounters;
use crate::store::unix_ms;

/// Largest MQTT packet the client sends or takes (a full `DDATA` of 100 000 samples fits).
const MAX_PACKET_BYTES: usize = 16 * 1024 * 1024;
/// Wait between connection attempts: doubles from the first to the last.
const RECONNECT_MIN: Duration = Duration::from_millis(100);
const RECONNECT_MAX: Duration = Duration::from_secs(5);

/// Errors that stop the publisher (a broker that is down is not one: it is retried).
#[derive(Debug, thiserror::Error)]
pub enum MqttError {
    #[error("[mqtt] {0}")]
    Config(String),
    #[error("[mqtt] store: {0}")]
    Store(#[from] crate::store::StoreError),
}

/// What one connection's event task reports.
enum Net {
    Connected,
    Sent(u16),
    Acked(u16),
    Lost(String),
}

pub(super) struct Publisher {
    cfg: MqttConfig,
    plan_cfg: PlanConfig,
    options: MqttOptions,
    source: Source,
    counters: Arc<MqttCounters>,
    poll: Duration,
}

impl Publisher {
    pub(super) fn new(
        cfg: &MqttConfig,
        db: &std::path::Path,
        bd_seq: u64,
        counters: Arc<MqttCounters>,
    ) -> Result<Publisher, MqttError> {
        let url = parse_url(&cfg.url).map_err(MqttError::Config)?;
        let plan_cfg = PlanConfig {
            group_id: cfg.group_id.clone(),
            edge_node_id: cfg.edge_node_id.clone(),
            max_batch_samples: cfg.max_batch_samples,
            max_inflight: usize::from(cfg.max_inflight),
            max_backlog_samples: cfg.max_backlog_samples,
            node_lost_ms: (cfg.node_lost_s * 1000.0) as u64,
            bd_seq,
        };
        let mut o = MqttOptions::new(cfg.client_id(), url.host.clone(), url.port);
        o.set_keep_alive(Duration::from_secs_f64(cfg.keep_alive_s))
            .set_clean_session(true)
            .set_inflight(cfg.max_inflight)
            .set_max_packet_size(MAX_PACKET_BYTES, MAX_PACKET_BYTES)
            .set_request_channel_capacity(usize::from(cfg.max_inflight).saturating_add(8));
        let will = death(&plan_cfg, unix_ms_u64());
        o.set_last_will(LastWill::new(
            will.topic,
            will.payload,
            QoS::AtLeastOnce,
            false,
        ));
        if let Some(path) = &cfg.credentials_file {
            let (u, p) = read_credentials(path).map_err(MqttError::Config)?;
            o.set_credentials(u, p);
        }
        if url.tls {
            let transport = match &cfg.ca_file {
                Some(ca) => Transport::tls(
                    std::fs::read(ca)
                        .map_err(|e| MqttError::Config(format!("ca_file {}: {e}", ca.display())))?,
                    None,
                    None,
                ),
                None => Transport::tls_with_default_config(),
            };
            o.set_transport(transport);
        }
        let source = Source::open(db, &cfg.group_id, &cfg.edge_node_id)?;
        Ok(Publisher {
            cfg: cfg.clone(),
            plan_cfg,
            options: o,
            source,
            counters,
            poll: Duration::from_secs_f64(cfg.poll_interval_s),
        })
    }

    /// Runs until `stop` says stop: connect, publish, on loss wait and connect again.
    pub(super) async fn run(mut self, mut stop: watch::Receiver<bool>) -> Result<(), MqttError> {
        let cursor = block(|| self.source.cursor())?;
        let status_cursor = block(|| self.source.status_cursor())?;
        let mut plan =
            Planner::new(self.plan_cfg.clone(), cursor).with_status_cursor(status_cursor);
        tracing::info!(
            url = %self.cfg.url,
            group = %self.cfg.group_id,
            edge_node = %self.cfg.edge_node_id,
            cursor,
            "MQTT publisher started"
        );
        let mut backoff = RECONNECT_MIN;
        loop {
            if *stop.borrow() {
                break;
            }
            let connected = self.connection(&mut plan, &mut stop).await?;
            self.counters.update(&plan, self.source.refused_rows);
            if *stop.borrow() {
                break;
            }
            backoff = if connected {
                RECONNECT_MIN
            } else {
                (backoff * 2).min(RECONNECT_MAX)
            };
            tokio::select! {
                () = tokio::time::sleep(backoff) => {}
                _ = stop.changed() => {}
            }
        }
        tracing::info!(cursor = plan.cursor(), "MQTT publisher stopped");
        Ok(())
    }

    /// One connection, until it is lost or `stop`. Returns whether it was ever up.
    async fn connection(
        &mut self,
        plan: &mut Planner,
        stop: &mut watch::Receiver<bool>,
    ) -> Result<bool, MqttError> {
        let cap = usize::from(self.cfg.max_inflight).saturating_add(8);
        let (client, mut eventloop) = AsyncClient::new(self.options.clone(), cap);
        let (tx, mut rx) = mpsc::channel(cap.saturating_mul(4));
        let events = tokio::spawn(async move {
            loop {
                let n = match eventloop.poll().await {
                    Ok(Event::Incoming(Incoming::ConnAck(_))) => Net::Connected,
                    Ok(Event::Incoming(Incoming::PubAck(a))) => Net::Acked(a.pkid),
                    Ok(Event::Outgoing(Outgoing::Publish(pkid))) => Net::Sent(pkid),
                    Ok(_) => continue,
                    Err(e) => Net::Lost(e.to_string()),
                };
                let lost = matches!(n, Net::Lost(_));
                if tx.send(n).await.is_err() || lost {
                    break;
                }
            }
        });
        let mut up = false;
        let mut tick = tokio::time::interval(self.poll);
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        let result = loop {
            tokio::select! {
                biased;
                _ = stop.changed() => {
                    if *stop.borrow() {
                        if up {
                            // A clean stop: say so (the will covers a crash).
                            let d = plan.death(unix_ms_u64());
                            let _ = client.try_publish(d.topic, QoS::AtLeastOnce, false, d.payload);
                            let _ = client.try_disconnect();
                            let _ = tokio::time::timeout(Duration::from_secs(2), async {
                                while let Some(n) = rx.recv().await {
                                    if let Net::Acked(p) = n { plan.acked(p); }
                                    if matches!(n, Net::Lost(_)) { break; }
                                }
                            }).await;
                            self.record(plan)?;
                        }
                        break Ok(up);
                    }
                }
                n = rx.recv() => match n {
                    Some(Net::Connected) => {
                        up = true;
                        plan.connected(unix_ms_u64());
                        tracing::info!(url = %self.cfg.url, cursor = plan.cursor(), "MQTT connected");
                    }
                    Some(Net::Sent(p)) => plan.sent(p),
                    Some(Net::Acked(p)) => plan.acked(p),
                    Some(Net::Lost(e)) => {
                        if up {
                            tracing::warn!(error = %e, "MQTT connection lost");
                        } else {
                            tracing::debug!(error = %e, "MQTT broker not reachable");
                        }
                        break Ok(up);
                    }
                    None => break Ok(up),
                },
                _ = tick.tick() => {}
            }
            if up {
                if let Err(e) = self.step(plan, &client).await {
                    break Err(e);
                }
            }
        };
        events.abort();
        if up {
            plan.disconnected();
            tracing::warn!(url = %self.cfg.url, cursor = plan.cursor(), "MQTT connection lost; resuming from the cursor");
        }
        self.record(plan)?;
        result
    }

    /// Reads what the planner wants, publishes what it allows, records the cursor.
    async fn step(&mut self, plan: &mut Planner, client: &AsyncClient) -> Result<(), MqttError> {
        // Acknowledged records first: the store must not offer them again below.
        self.record(plan)?;
        if let Some((after, limit)) = plan.wants_records() {
            let records = block(|| self.source.read_records(after, limit))?;
            plan.records(unix_ms_u64(), records);
        }
        if let Some((after, limit)) = plan.wants_rows() {
            let (rows, max_id) = block(|| self.source.read(after, limit))?;
            plan.rows(unix_ms_u64(), rows, max_id);
        }
        while let Some(m) = plan.poll_publish(unix_ms_u64()) {
            if let Err(e) = client.try_publish(m.topic, QoS::AtLeastOnce, false, m.payload) {
                // Only when the event loop is gone: the connection's loss follows.
                tracing::warn!(error = %e, "MQTT publish refused by the client");
                break;
            }
        }
        self.record(plan)?;
        self.counters.update(plan, self.source.refused_rows);
        Ok(())
    }

    fn record(&mut self, plan: &mut Planner) -> Result<(), MqttError> {
        let marks = plan.take_marks();
        if !marks.is_empty() {
            block(|| self.source.record_marks(&marks))?;
        }
        if let Some(c) = plan.take_status_cursor() {
            block(|| self.source.record_status(c))?;
        }
        if let Some(c) = plan.take_cursor() {
            let acked = plan.stats().samples_acked;
            let delta = acked.saturating_sub(self.counters.recorded_acked());
            block(|| self.source.record(c, delta))?;
            self.counters.set_recorded_acked(acked);
        }
        Ok(())
    }
}

fn unix_ms_u64() -> u64 {
    u64::try_from(unix_ms()).unwrap_or(0)
}

/// Runs a short SQLite call on this worker thread, telling tokio it blocks.
fn block<T>(f: impl FnOnce() -> T) -> T {
    tokio::task::block_in_place(f)
}
