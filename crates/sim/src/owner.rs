//! What surrounds the machines: the node owner model (sensor batches, status reports,
//! "validate + persist" of parameter sets and commands by the node's rule book
//! `borelink-params`, boot and
//! crash with only persisted state surviving), the gateway operator (pushes), the fault actions, and the handling of every
//! event the machines emit (accounting, latency, push outcomes).

use crate::checker::StreamKey;
use crate::engine::{Driven, Ev, PushRec, Sim, WINDOW_US};
use crate::scenario::{us, FaultKind, Targets};
use crate::traffic;
use borelink_net::{GatewayEvent, Instant, Node, NodeEvent, PushState};
use borelink_params::{NodeLimits, Validator, Verdict};
use borelink_proto::{
    CommandAck, CommandOutcome, CorrectedReading, NodeStatus, ParamAck, ParamBody, ParamOutcome,
    ParamSet, SampleBatch, SampleKind, Samples, SensorStatus, SignedCommand, Triad,
};
use rand::Rng;
use std::collections::BTreeMap;

/// The one sensor each simulated node carries.
pub(crate) const SENSOR: u8 = 0;

/// Version of the persisted set of the sensor's `triad`; 0 when none.
fn active_version(params: &BTreeMap<(u8, Triad), ParamSet>, triad: Triad) -> u64 {
    params.get(&(SENSOR, triad)).map_or(0, |p| p.body.version)
}

impl Sim {
    fn sample_time_us(&self, j: u64) -> u64 {
        j * 1_000_000 / u64::from(self.sc.traffic.sample_rate_hz)
    }

    /// When batch `k` of a boot completed (its last sample taken).
    pub(crate) fn batch_done_at(&self, boot_at: u64, phase: u64, k: u64) -> u64 {
        let spf = u64::from(self.sc.traffic.samples_per_frame);
        boot_at + phase + self.sample_time_us(k * spf + spf - 1)
    }

    /// (Re)start node `i` with its persisted boot epoch (+1 after a crash).
    pub(crate) fn boot(&mut self, i: usize) {
        let now = self.now;
        if self.st[i].crashes > 0 {
            self.st[i].boot_epoch += 1;
        }
        let cfg = self.node_config(self.st[i].id);
        let node = Node::new(cfg, self.st[i].boot_epoch, Instant(now));
        let period = 1_000_000 / u64::from(self.sc.traffic.sample_rate_hz);
        let phase = self.rng_misc.gen_range(0..period.max(1));
        self.st[i].mac = self.station_mac(i);
        let s = &mut self.st[i];
        s.machine = Some(Box::new(Driven(node)));
        s.first_boot_at.get_or_insert(now);
        s.joined = false;
        s.boot_at = now;
        s.phase_us = phase;
        s.next_seq = 0;
        s.tx_busy = false;
        s.timer_at = None;
        let (id, epoch, inc) = (s.id, s.boot_epoch, s.inc);
        self.boots.insert((id, epoch), (now, phase));
        let first = self.batch_done_at(now, phase, 0);
        self.q.push(first, Ev::Batch { st: i as u32, inc });
        if self.sc.traffic.status_interval_s > 0.0 {
            let jitter = self
                .rng_misc
                .gen_range(0..us(self.sc.traffic.status_interval_s).max(1));
            self.q.push(now + jitter, Ev::Status { st: i as u32, inc });
        }
        self.pump(i);
    }

    pub(crate) fn batch(&mut self, i: usize, inc: u32) {
        if self.st[i].inc != inc || self.sc.traffic.stop_s.is_some_and(|t| self.now >= us(t)) {
            return;
        }
        let spf = self.sc.traffic.samples_per_frame as u32;
        let s = &self.st[i];
        let (id, epoch, first_seq) = (s.id, s.boot_epoch, s.next_seq);
        let samples: Vec<_> = (0..spf)
            .map(|j| traffic::sample(self.seed, id, epoch, SENSOR, first_seq + j))
            .collect();
        self.c.offered_payload_bits += crate::wire::payload_bits(&samples);
        let batch = SampleBatch {
            origin: id,
            sensor: SENSOR,
            boot_epoch: epoch,
            first_seq,
            timestamp_ms: (self.now - s.boot_at) / 1000,
            rate_hz: self.sc.traffic.sample_rate_hz,
            kind: SampleKind::Raw,
            accel_params_version: active_version(&s.params, Triad::Accel),
            gyro_params_version: active_version(&s.params, Triad::Gyro),
            retained_span: None,
            samples: Samples(samples),
        };
        let now = Instant(self.now);
        if let Some(n) = self.st[i].node_mut() {
            n.submit_samples(now, batch);
        } else {
            return;
        }
        self.checker.generated(
            StreamKey {
                origin: id,
                epoch,
                sensor: SENSOR,
            },
            first_seq,
            spf,
        );
        *self.generated_per_origin.entry(id).or_default() += u64::from(spf);
        let s = &mut self.st[i];
        s.next_seq += spf;
        let k = u64::from(s.next_seq / spf);
        let (boot_at, phase) = (s.boot_at, s.phase_us);
        let next = self.batch_done_at(boot_at, phase, k);
        self.q.push(next, Ev::Batch { st: i as u32, inc });
        self.pump(i);
    }

    pub(crate) fn status(&mut self, i: usize, inc: u32) {
        if self.st[i].inc != inc {
            return;
        }
        let now = self.now;
        let s = &self.st[i];
        let Some(n) = s.node() else { return };
        let held = n.unacked_samples();
        let status = NodeStatus {
            node: s.id,
            boot_epoch: s.boot_epoch,
            uptime_s: ((now - s.boot_at) / 1_000_000) as u32,
            parent: None,
            rank: 0,
            hops: 0,
            parent_link_quality: 0,
            queue_bytes: 0,
            frames_dropped: 0,
            max_condition_number: NodeLimits::default().max_condition_number as f32,
            sensors: vec![SensorStatus {
                sensor: SENSOR,
                next_seq: s.next_seq,
                oldest_retained_seq: s
                    .next_seq
                    .saturating_sub(held.min(u64::from(u32::MAX)) as u32),
                accel_params_version: active_version(&s.params, Triad::Accel),
                gyro_params_version: active_version(&s.params, Triad::Gyro),
                corrected: Some(CorrectedReading {
                    accel: [0.0, 0.0, 9.806_65],
                    gyro: [0.0; 3],
                    temp_c: 25.0,
                }),
            }],
        };
        if let Some(n) = self.st[i].node_mut() {
            n.submit_status(Instant(now), status);
        }
        let period = us(self.sc.traffic.status_interval_s);
        self.q.push(now + period, Ev::Status { st: i as u32, inc });
        self.pump(i);
    }

    /// The owner's "validate + persist": the node's rule book (`borelink_params::Validator`,
    /// default limits, one sensor), so an exact re-delivery of the persisted set is
    /// acknowledged again and the same version with another body is `stale_version`.
    pub(crate) fn apply_params(&mut self, i: usize, set: ParamSet) {
        let gateway_key = self.signing_key.verifying_key();
        let s = &mut self.st[i];
        let b = &set.body;
        let validator = Validator {
            node: s.id,
            sensor_count: usize::from(SENSOR) + 1,
            gateway_key: &gateway_key,
            limits: NodeLimits::default(),
        };
        let slot = (b.sensor, b.triad);
        let outcome = match validator.check(&set, s.params.get(&slot)) {
            Ok(Verdict::AlreadyActive) => ParamOutcome::Applied,
            Ok(Verdict::Apply) => {
                s.params.insert(slot, set.clone());
                ParamOutcome::Applied
            }
            Err(refusal) => ParamOutcome::Rejected(refusal.reason()),
        };
        let ack = ParamAck {
            node: s.id,
            sensor: b.sensor,
            triad: b.triad,
            version: b.version,
            digest: borelink_keys::digest(b),
            outcome,
        };
        let now = Instant(self.now);
        if let Some(n) = self.st[i].node_mut() {
            n.param_result(now, ack);
        }
        self.pump(i);
    }

    /// The owner's handling of a command: the node's rule book
    /// (`Validator::check_command`: key, signature, target, sensor, seq above the last
    /// accepted, which is persisted state and survives crashes), then the ack. The simulator
    /// does not model send modes (its samples are synthetic counts, always `Raw`), so an
    /// accepted `SetOutput` changes nothing else: the command is never dropped silently.
    pub(crate) fn apply_command(&mut self, i: usize, cmd: &SignedCommand) {
        let gateway_key = self.signing_key.verifying_key();
        let s = &mut self.st[i];
        let validator = Validator {
            node: s.id,
            sensor_count: usize::from(SENSOR) + 1,
            gateway_key: &gateway_key,
            limits: NodeLimits::default(),
        };
        let outcome = match validator.check_command(cmd, s.command_seq) {
            Ok(()) => {
                s.command_seq = Some(cmd.body.seq);
                CommandOutcome::Applied
            }
            Err(refusal) => CommandOutcome::Rejected(refusal.reason()),
        };
        let ack = CommandAck {
            node: s.id,
            seq: cmd.body.seq,
            outcome,
        };
        let now = Instant(self.now);
        if let Some(n) = self.st[i].node_mut() {
            n.command_result(now, ack);
        }
        self.pump(i);
    }

    pub(crate) fn node_event(&mut self, i: usize, e: &NodeEvent) {
        match e {
            NodeEvent::ParamsReceived(set) => {
                let delay = us(self.sc.traffic.param_apply_delay_ms / 1000.0);
                if delay == 0 {
                    self.apply_params(i, set.clone());
                } else {
                    let inc = self.st[i].inc;
                    let ev = Ev::ParamApply {
                        st: i as u32,
                        inc,
                        set: Box::new(set.clone()),
                    };
                    self.q.push(self.now + delay, ev);
                }
            }
            NodeEvent::CommandReceived(cmd) => self.apply_command(i, cmd),
            NodeEvent::SamplesLost(lost) => self.checker.lost_samples(lost, true),
            NodeEvent::ParentChanged { parent } => {
                self.c.parent_changes += 1;
                if parent.is_some() && !self.st[i].joined {
                    self.st[i].joined = true;
                    self.c.joins += 1;
                }
            }
            NodeEvent::FrameDropped { reason } => {
                *self
                    .c
                    .node_drops
                    .entry(reason.as_str().to_string())
                    .or_default() += 1;
            }
        }
    }

    pub(crate) fn gateway_event(&mut self, e: &GatewayEvent) {
        match e {
            GatewayEvent::Delivered(b) => self.delivered(b),
            GatewayEvent::SamplesLost(lost) => self.checker.lost_samples(lost, false),
            GatewayEvent::Status(_) => self.c.statuses_received += 1,
            GatewayEvent::PushUpdate { id, state } => {
                let now = self.now;
                if let Some(p) = self.pushes.get_mut(&id.0) {
                    match state {
                        PushState::Pending { .. } => {}
                        PushState::Acknowledged(ack) => {
                            if p.acked.is_none() {
                                p.acked = Some((now, ack.outcome == ParamOutcome::Applied));
                            }
                        }
                        PushState::Failed { .. } => p.failed = true,
                    }
                }
            }
            // The shipped scenarios send no commands; tests read the machine's state.
            GatewayEvent::CommandUpdate { .. } => {}
            GatewayEvent::NodeSeen { .. } => self.c.node_seen += 1,
            GatewayEvent::FrameDropped { reason } => {
                *self
                    .c
                    .gateway_drops
                    .entry(reason.as_str().to_string())
                    .or_default() += 1;
            }
        }
    }

    fn delivered(&mut self, b: &SampleBatch) {
        let n = b.samples.0.len() as u32;
        if n == 0 {
            return;
        }
        let key = StreamKey {
            origin: b.origin,
            epoch: b.boot_epoch,
            sensor: b.sensor,
        };
        let bad = b
            .samples
            .0
            .iter()
            .enumerate()
            .filter(|(j, q)| {
                **q != traffic::sample(
                    self.seed,
                    b.origin,
                    b.boot_epoch,
                    b.sensor,
                    b.first_seq.wrapping_add(*j as u32),
                )
            })
            .count();
        self.checker.corrupted_payload(bad as u64);
        self.checker.delivered(key, b.first_seq, n);
        if let Some(&(boot_at, phase)) = self.boots.get(&(b.origin, b.boot_epoch)) {
            let spf = u64::from(self.sc.traffic.samples_per_frame);
            let last = u64::from(b.first_seq) + u64::from(n) - 1;
            let done = self.batch_done_at(boot_at, phase, last / spf);
            let lat = self.now.saturating_sub(done);
            self.latency.record(lat);
            self.latency_by_origin
                .entry(b.origin)
                .or_default()
                .record(lat);
        }
        let bits = crate::wire::payload_bits(&b.samples.0);
        self.c.samples_delivered_payload_bits += bits;
        let w = (self.now / WINDOW_US) as usize;
        if self.payload_bits.len() <= w {
            self.payload_bits.resize(w + 1, 0);
        }
        self.payload_bits[w] += bits;
        if self.samples_per_window.len() <= w {
            self.samples_per_window.resize(w + 1, 0);
        }
        self.samples_per_window[w] += u64::from(n);
        *self.delivered_per_origin.entry(b.origin).or_default() += u64::from(n);
        self.c.last_delivery_us = self.now;
    }

    /// A `[[push]]` entry fires: one parameter set per target, then re-arm if periodic.
    pub(crate) fn push(&mut self, p: u32) {
        let spec = self.sc.push[p as usize].clone();
        let targets = match self.sc.push_targets(&spec) {
            Ok(Targets::All) => self.ids.keys().copied().filter(|&id| id != 0).collect(),
            Ok(Targets::List(l)) => l,
            Err(_) => Vec::new(),
        };
        for target in targets {
            if !self.ids.contains_key(&target) {
                continue; // not inserted yet
            }
            let n = self.pushes.len() as u64;
            let triad = if n & 1 == 0 {
                Triad::Accel
            } else {
                Triad::Gyro
            };
            let v = self.push_versions.entry((target, triad)).or_default();
            *v += 1;
            let s = 1.0 + (n % 7) as f32 * 1e-3;
            let body = ParamBody {
                target,
                sensor: SENSOR,
                triad,
                version: *v,
                m: [[s, 0.001, 0.0], [0.0, s, -0.002], [0.0005, 0.0, s]],
                b: [0.01, -0.02, 0.03],
                m_per_c: [[0.0; 3]; 3],
                b_per_c: [0.0; 3],
                ref_temp_c: 25.0,
                key_id: [0; 8],
            };
            let set = borelink_keys::sign(&self.signing_key, body);
            let now = Instant(self.now);
            let Some(g) = self.st[0]
                .machine
                .as_deref_mut()
                .and_then(|m| m.gateway_mut())
            else {
                continue;
            };
            let id = g.push_params(now, set);
            self.pushes.insert(
                id.0,
                PushRec {
                    target,
                    sent_at: self.now,
                    acked: None,
                    failed: false,
                },
            );
            self.pump(0);
        }
        if let Some(every) = spec.every_s {
            let next = self.now + us(every);
            let until = spec.until_s.map(us).unwrap_or(self.end);
            if next <= until {
                self.q.push(next, Ev::Push(p));
            }
        }
    }

    pub(crate) fn fault_start(&mut self, f: u32) {
        let spec = self.faults[f as usize].clone();
        let station = spec.node.and_then(|id| self.ids.get(&id).copied());
        let dur = spec.duration_s.map(us).unwrap_or(0);
        match spec.kind {
            FaultKind::Crash => {
                let Some(i) = station else { return };
                if !self.st[i].is_up() {
                    return; // already down: this crash is a no-op
                }
                self.c.crashes += 1;
                let s = &mut self.st[i];
                self.checker.origin_crashed(s.id, s.boot_epoch);
                s.machine = None;
                s.inc += 1;
                s.crashes += 1;
                s.crashed_at = self.now;
                s.tx_busy = false;
                s.timer_at = None;
                self.q.push(self.now + dur, Ev::Restart { st: i as u32 });
            }
            FaultKind::Outage => {
                let Some(i) = station else { return };
                self.c.outages += 1;
                self.st[i].outages += 1;
                self.q.push(self.now + dur, Ev::FaultEnd(f));
            }
            FaultKind::Partition => {
                let cut = match (spec.depth_m, station) {
                    (Some(d), _) => d,
                    (None, Some(i)) => {
                        self.medium.depth_m(self.st[i].slot) + self.medium.spacing_m / 2.0
                    }
                    (None, None) => return,
                };
                self.c.partitions += 1;
                self.partitions.push((f, cut));
                self.q.push(self.now + dur, Ev::FaultEnd(f));
            }
            FaultKind::Loss => {
                self.c.loss_changes += 1;
                let old = self.medium.loss;
                self.medium.loss = spec.loss.unwrap_or(old);
                if spec.duration_s.is_some() {
                    self.saved_loss.insert(f, old);
                    self.q.push(self.now + dur, Ev::FaultEnd(f));
                }
            }
            FaultKind::Insert => {
                let Some(id) = spec.node else { return };
                if self.ids.contains_key(&id) {
                    return;
                }
                self.c.inserts += 1;
                for s in self.st.iter_mut().skip(1) {
                    s.slot += 1;
                }
                let idx = self.add_node(id, 1);
                self.rebuild_slots();
                self.pump(idx);
            }
        }
    }

    pub(crate) fn fault_end(&mut self, f: u32) {
        let spec = &self.faults[f as usize];
        match spec.kind {
            FaultKind::Outage => {
                if let Some(&i) = spec.node.and_then(|id| self.ids.get(&id)) {
                    self.st[i].outages = self.st[i].outages.saturating_sub(1);
                }
            }
            FaultKind::Partition => self.partitions.retain(|&(g, _)| g != f),
            FaultKind::Loss => {
                if let Some(old) = self.saved_loss.remove(&f) {
                    self.medium.loss = old;
                }
            }
            FaultKind::Crash | FaultKind::Insert => {}
        }
    }
}

#[cfg(test)]
mod tests {
    use crate::{Scenario, Sim};
    use borelink_net::CommandState;
    use borelink_proto::{CommandBody, CommandOutcome, NodeCommand, RejectReason, SampleKind};

    const SCENARIO: &str = r#"
name = "commands"
seed = 3
duration_s = 40

[string]
nodes = 3
spacing_m = 30
radio_range_m = 65

[link]
bit_rate_bps = 57600
latency_ms = 5
loss = 0.0
bit_error_rate = 0.0

[traffic]
sample_rate_hz = 20
samples_per_frame = 10
"#;

    fn body(target: u16, seq: u64, sensor: u8) -> CommandBody {
        CommandBody {
            target,
            seq,
            command: NodeCommand::SetOutput {
                sensor,
                kind: SampleKind::Corrected,
            },
            key_id: [0; 8],
        }
    }

    /// Commands sent at start to the deepest node through the simulated string: each is
    /// answered by the node owner through the same rule book as a node daemon.
    #[test]
    fn simulated_nodes_answer_commands_with_the_rule_book() {
        let sc = Scenario::from_toml(SCENARIO).unwrap();
        let mut sim = Sim::new(&sc, 3).unwrap();
        let key = sim.signing_key.clone();
        let stranger = borelink_keys::SigningKey::from_bytes(&[9; 32]);
        let sends = [
            borelink_keys::sign_command(&key, body(3, 5, 0)),
            borelink_keys::sign_command(&stranger, body(3, 6, 0)),
            borelink_keys::sign_command(&key, body(3, 4, 0)),
            borelink_keys::sign_command(&key, body(3, 7, 1)),
        ];
        let g = sim.st[0]
            .machine
            .as_deref_mut()
            .and_then(|m| m.gateway_mut())
            .unwrap();
        let ids: Vec<_> = sends
            .into_iter()
            .map(|c| g.send_command(borelink_net::Instant::ZERO, c))
            .collect();
        sim.run().unwrap();
        let g = sim.st[0]
            .machine
            .as_deref_mut()
            .and_then(|m| m.gateway_mut())
            .unwrap();
        let outcome = |id| match g.command_state(id) {
            Some(CommandState::Acknowledged(ack)) => ack.outcome,
            other => panic!("{other:?}"),
        };
        assert_eq!(outcome(ids[0]), CommandOutcome::Applied);
        assert_eq!(
            outcome(ids[1]),
            CommandOutcome::Rejected(RejectReason::UnknownKey)
        );
        assert_eq!(
            outcome(ids[2]),
            CommandOutcome::Rejected(RejectReason::StaleVersion)
        );
        assert_eq!(
            outcome(ids[3]),
            CommandOutcome::Rejected(RejectReason::UnknownSensor)
        );
        let i = sim.ids[&3];
        assert_eq!(sim.st[i].command_seq, Some(5));
    }
}
