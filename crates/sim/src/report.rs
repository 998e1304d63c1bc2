//! The report of a run: assembled from the simulator's counters and the checker's verdict,
//! printed as readable text or as one JSON object. Everything except `wall_seconds` is a
//! pure function of (scenario, seed).

use crate::checker::{Accounting, StreamKey};
use crate::engine::{Sim, WINDOW_US};
use crate::ranges::RangeSet;
use serde::Serialize;
use std::collections::BTreeMap;
use std::fmt::Write as _;

/// A transmitter is "saturated" during a one-second window when it was busy at least this
/// share of the window.
pub const SATURATION_THRESHOLD: f64 = 0.95;

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct LatencyMs {
    pub count: u64,
    pub p50: Option<f64>,
    pub p99: Option<f64>,
    pub max: Option<f64>,
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Pushes {
    pub sent: u64,
    pub applied: u64,
    pub rejected: u64,
    pub failed: u64,
    pub pending: u64,
    pub p50_latency_s: Option<f64>,
    pub p99_latency_s: Option<f64>,
    pub max_latency_s: Option<f64>,
    /// The node whose push took longest to apply.
    pub slowest_target: Option<u16>,
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Goodput {
    /// Windows (of 1 s) in which the top node's transmitter was busy >= 95 %.
    pub saturated_seconds: u64,
    pub threshold: f64,
    /// Payload delivered in saturated windows over the top link's bit rate (null if none).
    pub ratio_while_saturated: Option<f64>,
    /// Payload delivered over the whole run over the top link's bit rate × run time.
    pub ratio_whole_run: f64,
    pub payload_bits_delivered: u64,
    /// Sample payload generated over the top link's bit rate × run time (offered load).
    pub offered_payload_ratio: f64,
    /// Samples per second delivered during saturated windows (what the string sustains).
    pub samples_per_s_while_saturated: Option<f64>,
    pub top_link_bit_rate_bps: u32,
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Hop {
    /// Station id (0 = gateway).
    pub node: u16,
    /// Depth index at the end of the run (0 = gateway).
    pub slot: usize,
    pub depth_m: f64,
    /// Share of the run the station's transmitter was busy.
    pub tx_utilisation: f64,
    /// Busiest one-second window's share.
    pub peak_utilisation_1s: f64,
    pub frames_tx: u64,
    pub bytes_tx: u64,
    pub frames_rx: u64,
    pub crashes: u32,
    pub boot_epoch: u32,
    /// Samples the node holds for resend at the end (`Node::unacked_samples`).
    pub unacked_samples: Option<u64>,
    pub up: bool,
    /// Median latency of this origin's batches, ms.
    pub latency_p50_ms: Option<f64>,
    /// Samples of this origin generated and delivered.
    pub samples_generated: u64,
    pub samples_delivered: u64,
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Frames {
    pub sent: u64,
    pub bytes_sent: u64,
    pub receptions: u64,
    pub lost_channel: u64,
    pub blocked_outage: u64,
    pub blocked_partition: u64,
    pub receiver_down: u64,
    pub aborted_by_crash: u64,
    pub corrupted: u64,
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Faults {
    pub crashes: u64,
    pub outages: u64,
    pub partitions: u64,
    pub loss_changes: u64,
    pub inserts: u64,
}

/// The medium and its MAC (`[link] medium`, `[net] mac`; `air.rs`).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct AirReport {
    /// `"collision-free"` or `"shared"`.
    pub medium: &'static str,
    /// `"none"` or `"csma"`.
    pub mac: &'static str,
    /// Receptions lost to an overlapping frame (at every receiver in range, addressed or
    /// overheard).
    pub collisions: u64,
    /// `collisions` by receiver slot (index 0 = gateway).
    pub collisions_by_hop: Vec<u64>,
    /// Receptions lost because the receiver was transmitting.
    pub half_duplex: u64,
    /// Receptions overlapped but captured (`capture_db`).
    pub captured: u64,
    /// Busy carriers at the end of a MAC backoff (each a deferral).
    pub mac_deferrals: u64,
    /// Frames a MAC sent on a busy carrier after its last backoff.
    pub mac_forced: u64,
}

/// The whole report.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Report {
    pub scenario: String,
    pub seed: u64,
    pub passed: bool,
    pub failures: Vec<String>,
    pub samples_generated: u64,
    pub samples_delivered: u64,
    pub samples_lost: BTreeMap<String, u64>,
    pub samples_in_flight: u64,
    pub samples_unaccounted: u64,
    pub duplicates_delivered: u64,
    pub frames_corrupted_detected: u64,
    pub frames_corrupted_undetected: u64,
    pub latency_ms: LatencyMs,
    pub pushes: Pushes,
    pub fairness_jain: Option<f64>,
    pub goodput_ratio: Option<f64>,
    pub goodput: Goodput,
    pub sim_seconds: f64,
    pub wall_seconds: f64,
    pub events: u64,
    pub last_delivery_s: f64,
    pub hops: Vec<Hop>,
    pub frames: Frames,
    pub drops_node: BTreeMap<String, u64>,
    pub drops_gateway: BTreeMap<String, u64>,
    pub faults: Faults,
    pub parent_changes: u64,
    /// Of `parent_changes`: each boot's first parent (a node joining after it booted).
    pub parent_joins: u64,
    /// Route changes (`parent_changes` − `parent_joins`: switches, detaches and rejoins)
    /// per hour of each node's presence on the string (from its first boot to the end);
    /// `None` for a run without nodes.
    pub parent_changes_per_node_hour: Option<f64>,
    pub statuses_received: u64,
    pub checker: Accounting,
    pub checker_ranges: usize,
    pub air: AirReport,
}

fn ms(us: Option<u64>) -> Option<f64> {
    us.map(|v| v as f64 / 1000.0)
}

fn quantile(sorted: &[u64], q: f64) -> Option<f64> {
    if sorted.is_empty() {
        return None;
    }
    let rank = ((q * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len());
    Some(sorted[rank - 1] as f64 / 1e6)
}

/// Jain's fairness index of `xs` (1 = perfectly fair); None when empty or all zero.
pub fn jain(xs: &[f64]) -> Option<f64> {
    let sum: f64 = xs.iter().sum();
    let sq: f64 = xs.iter().map(|x| x * x).sum();
    if xs.is_empty() || sq == 0.0 {
        return None;
    }
    Some(sum * sum / (xs.len() as f64 * sq))
}

impl Sim {
    /// Assemble the report (call after [`Sim::run`]).
    pub fn report(&self, wall_seconds: f64) -> Report {
        let mut gateway_held: BTreeMap<StreamKey, RangeSet> = BTreeMap::new();
        if let Some(g) = self.st[0].machine.as_deref().and_then(|m| m.gateway()) {
            for info in g.streams() {
                let key = StreamKey {
                    origin: info.origin,
                    epoch: info.boot_epoch,
                    sensor: info.sensor,
                };
                let set = gateway_held.entry(key).or_default();
                for r in &info.held {
                    set.insert(u64::from(r.start), u64::from(r.end));
                }
            }
        }
        let acc = self.checker.finish_with(
            |origin| {
                let i = *self.ids.get(&origin)?;
                self.st[i].node().map(|n| n.unacked_samples())
            },
            &gateway_held,
        );
        let mut failures = acc.failures.clone();
        if self.c.corrupted_undetected > 0 {
            failures.push(format!(
                "{} corrupted frames decoded as valid",
                self.c.corrupted_undetected
            ));
        }
        let mut lat: Vec<u64> = Vec::new();
        let mut slowest: Option<(u64, u16)> = None;
        let (mut applied, mut rejected, mut failed, mut pending) = (0, 0, 0, 0);
        for p in self.pushes.values() {
            match (p.acked, p.failed) {
                (Some((t, true)), _) => {
                    applied += 1;
                    lat.push(t - p.sent_at);
                    if !matches!(slowest, Some((l, _)) if t - p.sent_at <= l) {
                        slowest = Some((t - p.sent_at, p.target));
                    }
                }
                (Some((_, false)), _) => rejected += 1,
                (None, true) => failed += 1,
                (None, false) => pending += 1,
            }
        }
        lat.sort_unstable();
        let rate = f64::from(self.sc.link.bit_rate_bps);
        let sat: Vec<usize> = self
            .top_busy
            .iter()
            .enumerate()
            .filter(|(w, &b)| {
                (*w as u64 + 1) * WINDOW_US <= self.end
                    && f64::from(b) >= SATURATION_THRESHOLD * WINDOW_US as f64
            })
            .map(|(w, _)| w)
            .collect();
        let sat_bits: u64 = sat
            .iter()
            .map(|&w| self.payload_bits.get(w).copied().unwrap_or(0))
            .sum();
        let ratio_sat = (!sat.is_empty()).then(|| sat_bits as f64 / (rate * sat.len() as f64));
        let sim_s = self.end as f64 / 1e6;
        let ratios: Vec<f64> = self
            .generated_per_origin
            .iter()
            .filter(|(_, &g)| g > 0)
            .map(|(o, &g)| self.delivered_per_origin.get(o).copied().unwrap_or(0) as f64 / g as f64)
            .collect();
        let mut hops: Vec<Hop> = self
            .st
            .iter()
            .map(|s| {
                let peak = s.peak_busy.max(s.win_busy).min(WINDOW_US);
                Hop {
                    node: s.id,
                    slot: s.slot,
                    depth_m: self.medium.depth_m(s.slot),
                    tx_utilisation: s.busy_us as f64 / self.end.max(1) as f64,
                    peak_utilisation_1s: peak as f64 / WINDOW_US as f64,
                    frames_tx: s.frames_tx,
                    bytes_tx: s.bytes_tx,
                    frames_rx: s.frames_rx,
                    crashes: s.crashes,
                    boot_epoch: s.boot_epoch,
                    unacked_samples: s.node().map(|n| n.unacked_samples()),
                    up: s.is_up(),
                    latency_p50_ms: ms(self
                        .latency_by_origin
                        .get(&s.id)
                        .and_then(|h| h.quantile(0.5))),
                    samples_generated: self.generated_per_origin.get(&s.id).copied().unwrap_or(0),
                    samples_delivered: self.delivered_per_origin.get(&s.id).copied().unwrap_or(0),
                }
            })
            .collect();
        hops.sort_by_key(|h| h.slot);
        Report {
            scenario: self.sc.name.clone().unwrap_or_default(),
            seed: self.seed,
            passed: failures.is_empty(),
            failures,
            samples_generated: acc.samples_generated,
            samples_delivered: acc.samples_delivered,
            samples_lost: acc.samples_lost.clone(),
            samples_in_flight: acc.samples_in_flight,
            samples_unaccounted: acc.samples_unaccounted,
            duplicates_delivered: acc.duplicates_delivered,
            frames_corrupted_detected: self.c.corrupted_detected,
            frames_corrupted_undetected: self.c.corrupted_undetected,
            latency_ms: LatencyMs {
                count: self.latency.count(),
                p50: ms(self.latency.quantile(0.5)),
                p99: ms(self.latency.quantile(0.99)),
                max: ms((self.latency.count() > 0).then(|| self.latency.max())),
            },
            pushes: Pushes {
                sent: self.pushes.len() as u64,
                applied,
                rejected,
                failed,
                pending,
                p50_latency_s: quantile(&lat, 0.5),
                p99_latency_s: quantile(&lat, 0.99),
                max_latency_s: lat.last().map(|&v| v as f64 / 1e6),
                slowest_target: slowest.map(|(_, t)| t),
            },
            fairness_jain: jain(&ratios),
            goodput_ratio: ratio_sat,
            goodput: Goodput {
                saturated_seconds: sat.len() as u64,
                threshold: SATURATION_THRESHOLD,
                ratio_while_saturated: ratio_sat,
                ratio_whole_run: self.c.samples_delivered_payload_bits as f64 / (rate * sim_s),
                payload_bits_delivered: self.c.samples_delivered_payload_bits,
                offered_payload_ratio: self.c.offered_payload_bits as f64 / (rate * sim_s),
                samples_per_s_while_saturated: (!sat.is_empty()).then(|| {
                    sat.iter()
                        .map(|&w| self.samples_per_window.get(w).copied().unwrap_or(0))
                        .sum::<u64>() as f64
                        / sat.len() as f64
                }),
                top_link_bit_rate_bps: self.sc.link.bit_rate_bps,
            },
            sim_seconds: sim_s,
            wall_seconds,
            events: self.events,
            last_delivery_s: self.c.last_delivery_us as f64 / 1e6,
            hops,
            frames: Frames {
                sent: self.c.frames_sent,
                bytes_sent: self.c.bytes_sent,
                receptions: self.c.receptions,
                lost_channel: self.c.lost_channel,
                blocked_outage: self.c.blocked_outage,
                blocked_partition: self.c.blocked_partition,
                receiver_down: self.c.receiver_down,
                aborted_by_crash: self.c.aborted_by_crash,
                corrupted: self.c.corrupted,
            },
            drops_node: self.c.node_drops.clone(),
            drops_gateway: self.c.gateway_drops.clone(),
            faults: Faults {
                crashes: self.c.crashes,
                outages: self.c.outages,
                partitions: self.c.partitions,
                loss_changes: self.c.loss_changes,
                inserts: self.c.inserts,
            },
            parent_changes: self.c.parent_changes,
            parent_joins: self.c.joins,
            parent_changes_per_node_hour: self.route_changes_per_node_hour(),
            statuses_received: self.c.statuses_received,
            checker: acc,
            checker_ranges: self.checker.range_count(),
            air: self.air_report(),
        }
    }

    fn air_report(&self) -> AirReport {
        let (mac_deferrals, mac_forced) = self.mac_counts();
        let a = self.air.as_ref();
        AirReport {
            medium: self.sc.link.medium.as_str(),
            mac: self.mac_kind.as_str(),
            collisions: a.map_or(0, |a| a.collisions),
            collisions_by_hop: a.map_or_else(Vec::new, |a| a.collisions_by_slot.clone()),
            half_duplex: a.map_or(0, |a| a.half_duplex),
            captured: a.map_or(0, |a| a.captured),
            mac_deferrals,
            mac_forced,
        }
    }
}

impl Sim {
    /// Route changes (each boot's join not counted) per node-hour of presence.
    fn route_changes_per_node_hour(&self) -> Option<f64> {
        let node_us: u64 = self.st[1..]
            .iter()
            .filter_map(|s| s.first_boot_at.map(|t| self.end.saturating_sub(t)))
            .sum();
        let changes = self.c.parent_changes.saturating_sub(self.c.joins);
        (node_us > 0).then(|| changes as f64 / (node_us as f64 / 3.6e9))
    }
}

fn opt(v: Option<f64>, unit: &str) -> String {
    v.map(|v| format!("{v:.1} {unit}"))
        .unwrap_or_else(|| "-".into())
}

impl Report {
    /// The JSON object (pretty-printed).
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_else(|e| format!("{{\"error\":\"{e}\"}}"))
    }

    /// The JSON without `wall_seconds`: equal for equal (scenario, seed).
    pub fn deterministic_json(&self) -> String {
        let mut r = self.clone();
        r.wall_seconds = 0.0;
        r.to_json()
    }

    /// The readable report.
    pub fn to_text(&self) -> String {
        let mut o = String::new();
        let verdict = if self.passed { "PASS" } else { "FAIL" };
        let _ = writeln!(
            o,
            "borelink sim: {} (seed {}): {verdict}",
            self.scenario, self.seed
        );
        let _ = writeln!(
            o,
            "  simulated {:.0} s in {:.2} s wall, {} events",
            self.sim_seconds, self.wall_seconds, self.events
        );
        let _ = writeln!(
            o,
            "samples: generated {}, delivered {}, in flight {}, unaccounted {}, duplicates {}",
            self.samples_generated,
            self.samples_delivered,
            self.samples_in_flight,
            self.samples_unaccounted,
            self.duplicates_delivered
        );
        for (k, v) in &self.samples_lost {
            let _ = writeln!(o, "  lost ({k}): {v}");
        }
        let _ = writeln!(
            o,
            "latency: p50 {}, p99 {}, max {} ({} batches)",
            opt(self.latency_ms.p50, "ms"),
            opt(self.latency_ms.p99, "ms"),
            opt(self.latency_ms.max, "ms"),
            self.latency_ms.count
        );
        let p = &self.pushes;
        let _ = writeln!(
            o,
            "pushes: sent {}, applied {}, rejected {}, failed {}, pending {}; latency p50 {} p99 {} max {}",
            p.sent, p.applied, p.rejected, p.failed, p.pending,
            opt(p.p50_latency_s, "s"), opt(p.p99_latency_s, "s"), opt(p.max_latency_s, "s")
        );
        let g = &self.goodput;
        let _ = writeln!(
            o,
            "goodput: {} while saturated ({} s saturated), {:.3} over the whole run (offered {:.3}); fairness (Jain) {}",
            g.ratio_while_saturated.map(|v| format!("{v:.3}")).unwrap_or_else(|| "n/a".into()),
            g.saturated_seconds,
            g.ratio_whole_run,
            g.offered_payload_ratio,
            self.fairness_jain.map(|v| format!("{v:.3}")).unwrap_or_else(|| "n/a".into())
        );
        let f = &self.frames;
        let _ =
            writeln!(
            o,
            "frames: sent {} ({} B), heard {}, lost {}, corrupted {} (detected {}, undetected {})",
            f.sent, f.bytes_sent, f.receptions, f.lost_channel, f.corrupted,
            self.frames_corrupted_detected, self.frames_corrupted_undetected
        );
        if !self.drops_node.is_empty() || !self.drops_gateway.is_empty() {
            let _ = writeln!(
                o,
                "drops: nodes {:?}, gateway {:?}",
                self.drops_node, self.drops_gateway
            );
        }
        let fa = &self.faults;
        let _ = writeln!(
            o,
            "faults: {} crashes, {} outages, {} partitions, {} loss changes, {} inserts",
            fa.crashes, fa.outages, fa.partitions, fa.loss_changes, fa.inserts
        );
        let _ = writeln!(
            o,
            "routes: {} parent changes ({} joins), {} route changes per node-hour",
            self.parent_changes,
            self.parent_joins,
            self.parent_changes_per_node_hour
                .map(|v| format!("{v:.2}"))
                .unwrap_or_else(|| "n/a".into())
        );
        let a = &self.air;
        if a.medium != "collision-free" || a.mac != "none" {
            let _ = writeln!(
                o,
                "air: {} medium, mac {}: {} collisions (by receiver slot {:?}), {} half duplex, {} captured; mac {} deferrals, {} forced",
                a.medium, a.mac, a.collisions, a.collisions_by_hop, a.half_duplex, a.captured,
                a.mac_deferrals, a.mac_forced
            );
        }
        let _ = writeln!(o, "hops (slot node depth: tx utilisation / peak 1 s):");
        for h in &self.hops {
            let _ = writeln!(
                o,
                "  {:>3} {:>5} {:>7.0} m: {:>5.1} % / {:>5.1} %{}",
                h.slot,
                h.node,
                h.depth_m,
                h.tx_utilisation * 100.0,
                h.peak_utilisation_1s * 100.0,
                if h.up { "" } else { " (down)" }
            );
        }
        for f in &self.failures {
            let _ = writeln!(o, "FAILURE: {f}");
        }
        o
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn jain_index() {
        assert_eq!(jain(&[1.0, 1.0, 1.0]), Some(1.0));
        let j = jain(&[1.0, 0.0]).unwrap();
        assert!((j - 0.5).abs() < 1e-12);
        assert_eq!(jain(&[]), None);
    }
}
