//! Attacks (a)–(d) of issue 11 by an insider: a station holding the string's link key (a
//! captured node, id 9) but not the victim's end-to-end key. Its frames pass the link
//! check (they are sealed here with the real link key) and must fail end to end, change
//! nothing, and be counted `bad_e2e_tag`. Beside each forgery, the genuine message (tagged
//! with the right key) is accepted: the tests cannot pass by refusing everything.

use crate::linkauth::{LinkAuth, LinkKeys};
use crate::{
    DropReason, Duration, Gateway, GatewayAuth, GatewayConfig, GatewayEvent, Instant, Node,
    NodeAuth, NodeConfig, PushState,
};
use borelink_auth::{MasterKey, DOWN, UP};
use borelink_proto::{
    Beacon, EndToEndAck, Message, NodeId, ParamAck, ParamBody, ParamOutcome, ParamSet, QuantSample,
    SampleBatch, SampleKind, Samples, Signature, Triad, GATEWAY_ID,
};

const INSIDER: NodeId = 9;

fn master() -> MasterKey {
    MasterKey::from_bytes([42; 32])
}

/// A station sealing with the real link key under `id`: its first frame out is its beacon.
struct Station {
    link: LinkAuth,
    id: NodeId,
    seq: u16,
    epoch: u32,
}

impl Station {
    fn new(id: NodeId) -> Self {
        Station::with_epoch(id, 1)
    }

    /// A station claiming `id` in boot epoch `epoch`.
    fn with_epoch(id: NodeId, epoch: u32) -> Self {
        let keys = LinkKeys {
            send: master().link_key(),
            also_accept: None,
        };
        Station {
            link: LinkAuth::new(id, epoch, keys, 8, Duration::from_secs(20)),
            id,
            seq: 100,
            epoch,
        }
    }

    fn beacon(&mut self) -> Vec<u8> {
        let b = Beacon {
            rank: 16,
            hops: 1,
            parent: Some(GATEWAY_ID),
            seq: 1,
            boot_epoch: self.epoch,
            route_seq: 0,
        };
        let plain = crate::wire::encode(&crate::wire::frame(self.id, None, 0, Message::Beacon(b)));
        self.link.seal(&plain.unwrap()).unwrap()
    }

    /// `msg` unicast to `to`, its end-to-end tag being `e2e` over the message's bytes.
    fn send(&mut self, to: NodeId, msg: &Message, e2e: impl Fn(&[u8]) -> [u8; 8]) -> Vec<u8> {
        let mut body = crate::wire::encode_message(msg).unwrap();
        let tag = e2e(&body);
        body.extend_from_slice(&tag);
        self.seq = self.seq.wrapping_add(1);
        let plain = crate::wire::encode_with_body(self.id, Some(to), self.seq, &body).unwrap();
        self.link.seal(&plain).unwrap()
    }
}

fn up_tag(node: NodeId) -> impl Fn(&[u8]) -> [u8; 8] {
    move |b| master().e2e_key(node).tag(UP, b)
}

fn down_tag(node: NodeId) -> impl Fn(&[u8]) -> [u8; 8] {
    move |b| master().e2e_key(node).tag(DOWN, b)
}

fn gateway() -> Gateway {
    let config = GatewayConfig {
        auth: Some(GatewayAuth {
            master: master(),
            also_accept: None,
        }),
        ..GatewayConfig::default()
    };
    Gateway::new(config, Instant::ZERO)
}

fn batch(origin: NodeId, epoch: u32, first_seq: u32, temp: i32) -> Message {
    Message::Samples(borelink_proto::CompactBatch::standalone(&SampleBatch {
        origin,
        sensor: 0,
        boot_epoch: epoch,
        first_seq,
        timestamp_ms: 0,
        rate_hz: 100,
        kind: SampleKind::Raw,
        accel_params_version: 0,
        gyro_params_version: 0,
        retained_span: None,
        samples: Samples(vec![
            QuantSample {
                temp,
                ..QuantSample::default()
            };
            10
        ]),
    }))
}

fn delivered(g: &mut Gateway) -> Vec<SampleBatch> {
    std::iter::from_fn(|| g.poll_event())
        .filter_map(|e| match e {
            GatewayEvent::Delivered(b) => Some(b),
            _ => None,
        })
        .collect()
}

/// The insider claims node 1's very link identity (sender 1, a newer boot epoch) and sends
/// batches of origin 1, tagged under its own key, at the link sequence numbers node 1 uses
/// next. Refused end to end before the link's duplicate filter: node 1's real frames at
/// those link seqs are delivered, not dropped as duplicates, and its link keeps working.
#[test]
fn an_insider_under_a_neighbours_link_identity_does_not_take_its_link_seqs() {
    let mut g = gateway();
    let mut node1 = Station::new(1);
    let mut forger = Station::with_epoch(1, 1_000_000);
    let t = Instant(1_000);
    g.handle_frame(t, &node1.beacon());
    g.handle_frame(t, &forger.beacon());
    for i in 0..20u32 {
        g.handle_frame(t, &forger.send(0, &batch(1, 1, i * 10, 9), up_tag(INSIDER)));
        g.handle_frame(t, &node1.send(0, &batch(1, 1, i * 10, 7), up_tag(1)));
        // The forger's beacons between (its newer epoch) must not lock node 1 out either.
        if i % 5 == 0 {
            g.handle_frame(t, &forger.beacon());
        }
    }
    let got = delivered(&mut g);
    assert_eq!(got.len(), 20, "every real batch delivered");
    assert!(got.iter().all(|b| b.samples.0[0].temp == 7));
    let stats = g.stats();
    assert_eq!(stats.dropped.bad_e2e_tag, 20);
    assert_eq!(stats.dropped.duplicate, 0);
}

/// Attacks (b) and (c): the insider sends, under node 1's id, a batch with
/// `boot_epoch = u32::MAX` and invented samples at node 1's next seqs, tagged under its own
/// key (or untagged). Both are refused end to end; node 1's real batches at those seqs
/// are then stored (not taken for duplicates, not behind an epoch that ended).
#[test]
fn an_insider_cannot_store_batches_under_another_nodes_id() {
    let mut g = gateway();
    let mut insider = Station::new(INSIDER);
    let mut node1 = Station::new(1);
    let t = Instant(1_000);
    g.handle_frame(t, &insider.beacon());
    g.handle_frame(t, &node1.beacon());
    g.handle_frame(t, &node1.send(0, &batch(1, 1, 0, 7), up_tag(1)));
    assert_eq!(delivered(&mut g).len(), 1);
    // (b) a higher epoch under node 1's id; (c) invented samples at its next seqs.
    g.handle_frame(
        t,
        &insider.send(0, &batch(1, u32::MAX, 0, 0), up_tag(INSIDER)),
    );
    g.handle_frame(t, &insider.send(0, &batch(1, 1, 10, 666), up_tag(INSIDER)));
    g.handle_frame(t, &insider.send(0, &batch(1, 1, 20, 666), |_| [0; 8]));
    assert_eq!(g.stats().dropped.bad_e2e_tag, 3);
    assert!(delivered(&mut g).is_empty());
    assert_eq!(g.stream(1, 0).unwrap().boot_epoch, 1);
    // The real batches at those seqs are stored, with their own samples.
    g.handle_frame(t, &node1.send(0, &batch(1, 1, 10, 8), up_tag(1)));
    g.handle_frame(t, &node1.send(0, &batch(1, 1, 20, 9), up_tag(1)));
    let got = delivered(&mut g);
    assert_eq!(
        got.iter().map(|b| b.first_seq).collect::<Vec<_>>(),
        vec![10, 20]
    );
    assert!(got.iter().all(|b| b.samples.0[0].temp != 666));
    assert_eq!(g.stats().duplicate_samples, 0);
    // The insider's own data, under its own key, is accepted: it is a member of the string.
    g.handle_frame(
        t,
        &insider.send(0, &batch(INSIDER, 1, 0, 1), up_tag(INSIDER)),
    );
    assert_eq!(delivered(&mut g).len(), 1);
}

fn set(target: NodeId, version: u64) -> ParamSet {
    ParamSet {
        body: ParamBody {
            target,
            sensor: 0,
            triad: Triad::Accel,
            version,
            m: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            b: [0.0; 3],
            m_per_c: [[0.0; 3]; 3],
            b_per_c: [0.0; 3],
            ref_temp_c: 20.0,
            key_id: [0; 8],
        },
        signature: Signature([0; 32], [0; 32]),
    }
}

/// Attack (a) by an insider who overheard the push (so knows its digest): a `ParamAck`
/// claiming `Applied` under node 1's id, tagged with the insider's key, is refused; the push
/// stays pending; node 1's own ack (here: rejected) is the one recorded.
#[test]
fn an_insider_cannot_acknowledge_a_push_for_another_node() {
    let mut g = gateway();
    let mut insider = Station::new(INSIDER);
    let mut node1 = Station::new(1);
    let t = Instant(1_000);
    g.handle_frame(t, &insider.beacon());
    g.handle_frame(t, &node1.beacon());
    g.handle_frame(t, &node1.send(0, &batch(1, 1, 0, 0), up_tag(1)));
    let s = set(1, 4);
    let id = g.push_params(t, s.clone());
    let ack = |outcome| {
        Message::ParamAck(ParamAck {
            node: 1,
            sensor: 0,
            triad: Triad::Accel,
            version: 4,
            digest: borelink_params::digest(&s.body),
            outcome,
        })
    };
    g.handle_frame(
        t,
        &insider.send(0, &ack(ParamOutcome::Applied), up_tag(INSIDER)),
    );
    assert_eq!(g.stats().dropped.bad_e2e_tag, 1);
    assert!(g.push_state(id).is_some_and(|s| s.is_pending()));
    let rejected = ParamOutcome::Rejected(borelink_proto::RejectReason::IllConditioned);
    g.handle_frame(t, &node1.send(0, &ack(rejected), up_tag(1)));
    assert_eq!(
        g.push_state(id).map(|s| s.as_str()),
        Some(PushState::REJECTED)
    );
}

/// A node joined under a gateway with the real keys, holding unacknowledged samples.
fn node_with_unacked_samples() -> (Node, Station) {
    let config = NodeConfig {
        auth: Some(NodeAuth {
            keys: master().node_keys(1),
            also_accept: None,
        }),
        ..NodeConfig::new(1)
    };
    let mut n = Node::new(config, 1, Instant::ZERO);
    let mut gw = gateway();
    let t = Instant(1_000);
    let beacon = gw.poll_transmit(t).unwrap();
    n.handle_frame(t, &beacon.bytes);
    assert_eq!(n.parent(), Some(GATEWAY_ID));
    if let Message::Samples(b) = batch(1, 1, 0, 0) {
        n.submit_samples(t, b.resolve(None).unwrap());
    }
    while n.poll_transmit(t).is_some() {}
    assert_eq!(n.unacked_samples(), 10);
    let mut insider = Station::new(INSIDER);
    n.handle_frame(t, &insider.beacon());
    (n, insider)
}

/// Attack (d): an `EndToEndAck` for node 1's samples, sent by the insider (under its own
/// key, or untagged), does not release them; the gateway's (under node 1's key, DOWN)
/// does. Direction is bound: node 1's own UP tag replayed as a downlink tag fails too.
#[test]
fn an_insider_cannot_make_a_node_drop_unacknowledged_samples() {
    let (mut n, mut insider) = node_with_unacked_samples();
    let t = Instant(2_000);
    let ack = Message::EndToEndAck(EndToEndAck {
        origin: 1,
        sensor: 0,
        boot_epoch: 1,
        cumulative: 10,
        sack: vec![],
    });
    n.handle_frame(t, &insider.send(1, &ack, down_tag(INSIDER)));
    n.handle_frame(t, &insider.send(1, &ack, up_tag(1)));
    n.handle_frame(t, &insider.send(1, &ack, |_| [0; 8]));
    assert_eq!(n.stats().dropped.bad_e2e_tag, 3);
    assert_eq!(n.unacked_samples(), 10);
    let events: Vec<_> = std::iter::from_fn(|| n.poll_event()).collect();
    assert!(events.contains(&crate::NodeEvent::FrameDropped {
        reason: DropReason::BadE2eTag
    }));
    // The genuine ack (any station may relay it: the tag is what counts).
    n.handle_frame(t, &insider.send(1, &ack, down_tag(1)));
    assert_eq!(n.unacked_samples(), 0);
}

/// Downlink parameter sets follow the same rule: a set for node 1 that the insider tags
/// never reaches the owner (it would be refused by its signature anyway; the tag stops it
/// first); the gateway-tagged one does.
#[test]
fn a_node_takes_only_gateway_tagged_downlink() {
    let (mut n, mut insider) = node_with_unacked_samples();
    let t = Instant(2_000);
    let msg = Message::Params(set(1, 2));
    n.handle_frame(t, &insider.send(1, &msg, down_tag(INSIDER)));
    let got = |n: &mut Node| {
        std::iter::from_fn(|| n.poll_event())
            .filter(|e| matches!(e, crate::NodeEvent::ParamsReceived(_)))
            .count()
    };
    assert_eq!(got(&mut n), 0);
    assert_eq!(n.stats().dropped.bad_e2e_tag, 1);
    n.handle_frame(t, &insider.send(1, &msg, down_tag(1)));
    assert_eq!(got(&mut n), 1);
}

/// A relay holding the string key resends an authentic status of node 1's current epoch
/// after a newer one: refused as stale (counted `duplicate`); the newer report stands.
#[test]
fn a_replayed_older_status_is_refused() {
    use borelink_proto::NodeStatus;
    let mut g = gateway();
    let mut insider = Station::new(INSIDER);
    let mut node1 = Station::new(1);
    let t = Instant(1_000);
    g.handle_frame(t, &insider.beacon());
    g.handle_frame(t, &node1.beacon());
    let status = |uptime_s| {
        Message::Status(NodeStatus {
            node: 1,
            boot_epoch: 1,
            uptime_s,
            parent: Some(0),
            rank: 16,
            hops: 1,
            parent_link_quality: 200,
            queue_bytes: 0,
            frames_dropped: 0,
            sensors: vec![],
            max_condition_number: 1e4,
        })
    };
    let statuses = |g: &mut Gateway| {
        std::iter::from_fn(|| g.poll_event())
            .filter_map(|e| match e {
                GatewayEvent::Status(s) => Some(s.uptime_s),
                _ => None,
            })
            .collect::<Vec<_>>()
    };
    g.handle_frame(t, &node1.send(0, &status(10), up_tag(1)));
    g.handle_frame(t, &node1.send(0, &status(20), up_tag(1)));
    assert_eq!(statuses(&mut g), vec![10, 20]);
    let dups = g.stats().dropped.duplicate;
    // The insider relays the authentic uptime-10 report again (tag and all).
    g.handle_frame(t, &insider.send(0, &status(10), up_tag(1)));
    assert_eq!(statuses(&mut g), Vec::<u32>::new());
    assert_eq!(g.stats().dropped.duplicate, dups + 1);
    g.handle_frame(t, &insider.send(0, &status(20), up_tag(1)));
    g.handle_frame(t, &node1.send(0, &status(30), up_tag(1)));
    assert_eq!(statuses(&mut g), vec![20, 30], "equal uptime is not older");
}

/// The cost of `[auth]` on a 10-sample still batch (header as in proto's `wire_size`:
/// sender 7 → 6, link seq 1234, origin 9, epoch 3, first seq 100 000): the CRC-32C (4 B)
/// becomes counter (2 B) + link tag (4 B), and the end-to-end tag adds 8 B, so 10 B a
/// frame (COBS may add one more). Prints the mean over 200 noise draws
/// (`cargo test --release -p borelink-net --lib auth_overhead -- --nocapture`).
#[test]
fn auth_overhead_on_a_ten_sample_still_batch_is_ten_bytes() {
    let mut x = 0x2545_f491_4f6c_dd1du64;
    let mut noise = |amp: i32| {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        (x % (2 * amp as u64 + 1)) as i32 - amp
    };
    let (mut plain_total, mut sealed_total) = (0usize, 0usize);
    let keys = master().node_keys(9);
    for _ in 0..200 {
        let samples = (0..10)
            .map(|_| QuantSample {
                accel: [noise(40), noise(40), 16_384 + noise(40)],
                gyro: [noise(12), noise(12), noise(12)],
                temp: 4137,
            })
            .collect();
        let batch = SampleBatch {
            origin: 9,
            sensor: 0,
            boot_epoch: 3,
            first_seq: 100_000,
            timestamp_ms: 3_600_000,
            rate_hz: 20,
            kind: SampleKind::Raw,
            accel_params_version: 2,
            gyro_params_version: 2,
            retained_span: None,
            samples: Samples(samples),
        };
        // Steady state: the gateway holds the stream's context (anchored half an hour in),
        // the first sample's time is derived (the wire-size bench's frame).
        let anchor = borelink_proto::StreamContext {
            anchor_seq: 64_000,
            anchor_ms: 1_800_000,
            ..borelink_proto::StreamContext::of(&batch)
        };
        let msg = Message::Samples(borelink_proto::CompactBatch::compress(
            &batch, &anchor, 1, false,
        ));
        let body = crate::wire::encode_message(&msg).unwrap();
        let plain = crate::wire::encode_with_body(7, Some(6), 1234, &body).unwrap();
        let mut tagged = body.clone();
        tagged.extend_from_slice(&keys.e2e.tag(UP, &body));
        let mut link = LinkAuth::new(
            7,
            3,
            LinkKeys {
                send: keys.link.clone(),
                also_accept: None,
            },
            4,
            Duration::from_secs(20),
        );
        let with_tags = crate::wire::encode_with_body(7, Some(6), 1234, &tagged).unwrap();
        let sealed = link.seal(&with_tags).unwrap();
        let extra = sealed.len() - plain.len();
        assert!((10..=11).contains(&extra), "{extra}");
        plain_total += plain.len();
        sealed_total += sealed.len();
    }
    let (p, s) = (plain_total as f64 / 2000.0, sealed_total as f64 / 2000.0);
    println!("10-sample still batch: {p:.2} B/sample without auth, {s:.2} B/sample with auth");
    assert!(s - p >= 1.0 && s - p <= 1.1);
    // Issue 11's budget with authentication on (the header diet, docs/PERFORMANCE.md).
    assert!(s <= 8.5, "{s:.2} B/sample with auth");
}
