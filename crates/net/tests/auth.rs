//! Frame authentication at the machine level (`[auth]` on): a string with keys works as
//! without them; frames without a tag, under another string key or replayed change nothing
//! and are counted by reason; a string survives a key changeover.

mod harness;

use borelink_auth::MasterKey;
use borelink_net::{GatewayAuth, NodeAuth};
use borelink_proto::{
    encode_frame, Frame, Message, QuantSample, SampleBatch, SampleKind, Samples, PROTOCOL_VERSION,
};
use harness::{ms, secs, World};

fn master(seed: u8) -> MasterKey {
    MasterKey::from_bytes([seed; 32])
}

fn forged_batch(origin: u16, epoch: u32, first_seq: u32) -> Frame {
    Frame {
        version: PROTOCOL_VERSION,
        sender: origin,
        receiver: Some(0),
        link_seq: 999,
        message: Message::Samples(borelink_proto::CompactBatch::standalone(&SampleBatch {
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
            samples: Samples(vec![QuantSample::default(); 20]),
        })),
    }
}

#[test]
fn a_lossy_chain_with_auth_loses_nothing_and_refuses_nothing() {
    let mut w = World::new(57_600, 0.10, 11).with_auth(master(1));
    w.string_topology(&[0, 1, 2, 3, 4], 1);
    for id in 1..=4 {
        let c = w.node_config(id);
        assert!(c.auth.is_some());
        w.add_node(c);
    }
    w.run_for(secs(15));
    for id in 1..=4 {
        w.set_source(id, ms(100), 10, secs(30));
    }
    w.run_for(secs(90));
    for id in 1..=4 {
        assert_eq!(w.delivered(id), u64::from(w.generated(id)), "origin {id}");
        assert_eq!(w.lost(id), 0);
        w.assert_in_order(id);
    }
    let g = w.gateway.stats().dropped;
    assert_eq!(
        (g.bad_link_tag, g.missing_tag, g.replay),
        (0, 0, 0),
        "{g:?}"
    );
    for id in 1..=4 {
        let d = w.node(id).stats().dropped;
        assert_eq!(
            (d.bad_link_tag, d.missing_tag, d.replay),
            (0, 0, 0),
            "{id}: {d:?}"
        );
    }
}

/// A string with auth on, node 1 next to the gateway, its data flowing.
fn running_string(seed: u64) -> World {
    let mut w = World::new(57_600, 0.0, seed).with_auth(master(1));
    w.string_topology(&[0, 1, 2], 1);
    for id in 1..=2 {
        let c = w.node_config(id);
        w.add_node(c);
    }
    w.run_for(secs(15));
    for id in 1..=2 {
        w.set_source(id, ms(100), 10, secs(60));
    }
    w.run_for(secs(5));
    assert!(w.delivered(1) > 0 && w.delivered(2) > 0);
    w
}

/// Attacks (b) and (c) of issue 11 from a station without the string key: a batch under
/// node 1's id with `boot_epoch = u32::MAX`, and invented samples under node 1's current
/// epoch and next sequence numbers, sent as plain (CRC) frames and as frames sealed under
/// another string's key. All are dropped at the first hop and counted; node 1's real data
/// is stored as before, nothing is lost.
#[test]
fn forged_batches_without_the_string_key_change_nothing_and_are_counted() {
    let mut w = running_string(5);
    let next = w.delivered(1) as u32;
    let forged = [
        forged_batch(1, u32::MAX, 0),
        forged_batch(1, 1, next),
        forged_batch(1, 1, next + 10),
    ];
    // A stranger's machine: a node with node 1's id and another string's keys.
    let mut stranger = borelink_net::Node::new(
        borelink_net::NodeConfig {
            auth: Some(NodeAuth {
                keys: master(2).node_keys(1),
                also_accept: None,
            }),
            ..borelink_net::NodeConfig::new(1)
        },
        u32::MAX,
        w.now,
    );
    let now = w.now;
    for f in &forged {
        w.gateway.handle_frame(now, &encode_frame(f).unwrap());
    }
    assert_eq!(w.gateway.stats().dropped.missing_tag, 3);
    // Sealed under another string's key: that string's gateway beacons; our node 1 refuses
    // the beacon; the stranger node joins it and sends a batch (epoch u32::MAX) and its
    // beacon, which our gateway refuses.
    let mut stranger_gw = borelink_net::Gateway::new(
        borelink_net::GatewayConfig {
            auth: Some(GatewayAuth {
                master: master(2),
                also_accept: None,
            }),
            ..borelink_net::GatewayConfig::default()
        },
        now,
    );
    let beacon = stranger_gw
        .poll_transmit(now)
        .expect("a gateway beacons at start");
    let n1_before = w.node(1).stats().dropped.bad_link_tag;
    w.nodes
        .get_mut(&1)
        .unwrap()
        .node
        .as_mut()
        .unwrap()
        .handle_frame(now, &beacon.bytes);
    assert_eq!(w.node(1).stats().dropped.bad_link_tag, n1_before + 1);
    stranger.handle_frame(now, &beacon.bytes);
    assert_eq!(stranger.parent(), Some(0));
    if let Message::Samples(b) = &forged[0].message {
        stranger.submit_samples(now, b.resolve(None).unwrap());
    }
    let before = w.gateway.stats().dropped.bad_link_tag;
    let mut sent = 0;
    let mut t = now;
    for _ in 0..50 {
        t = t + ms(100);
        stranger.handle_timeout(t);
        while let Some(tx) = stranger.poll_transmit(t) {
            w.gateway.handle_frame(now, &tx.bytes);
            sent += 1;
        }
    }
    assert!(sent > 0);
    assert_eq!(w.gateway.stats().dropped.bad_link_tag, before + sent);
    w.run_for(secs(120));
    for id in 1..=2 {
        assert_eq!(w.delivered(id), u64::from(w.generated(id)), "origin {id}");
        assert_eq!(w.lost(id), 0);
        w.assert_in_order(id);
    }
    assert_eq!(w.gateway.stream(1, 0).unwrap().boot_epoch, 1);
    let dups = w.gateway.stats().duplicate_samples;
    assert!(
        w.gateway.stats().samples_delivered >= u64::from(w.generated(1)),
        "{dups}"
    );
}

/// Every frame recorded on the medium, replayed to the gateway and to node 2 later (the
/// 16-bit link seqs have moved on): all refused as replays (or unknown senders for the
/// frames of stations a receiver never hears), nothing delivered twice.
#[test]
fn replayed_frames_are_refused_and_counted() {
    let mut w = running_string(6);
    w.record = true;
    w.run_for(secs(10));
    w.record = false;
    w.run_for(secs(60));
    let recorded = std::mem::take(&mut w.recorded);
    assert!(recorded.len() > 100, "{}", recorded.len());
    let delivered: Vec<u64> = (1..=2).map(|id| w.delivered(id)).collect();
    let gw_before = w.gateway.stats();
    let now = w.now;
    let mut to_gateway = 0;
    for (from, bytes) in &recorded {
        if *from == 1 {
            w.gateway.handle_frame(now, bytes);
            to_gateway += 1;
        }
    }
    let gw = w.gateway.stats();
    assert_eq!(gw.dropped.replay - gw_before.dropped.replay, to_gateway);
    assert_eq!(gw.frames_received, gw_before.frames_received);
    w.run_for(secs(30));
    let after: Vec<u64> = (1..=2).map(|id| w.delivered(id)).collect();
    assert_eq!(after, delivered, "nothing new, nothing twice");
    for id in 1..=2 {
        assert_eq!(w.delivered(id), u64::from(w.generated(id)));
        w.assert_in_order(id);
    }
}

/// Rotation without losing the string (docs/security.md, "Rotation"): mid-changeover, the
/// gateway sends under the old master and accepts the new one, node 1 already sends under
/// its new keys (accepting the old), node 2 still under the old ones (accepting the new):
/// every link works and nothing is lost. After the changeover, a node left on the old
/// keys alone is refused.
#[test]
fn a_string_mid_key_changeover_loses_nothing() {
    let (old, new) = (master(1), master(9));
    let mut w = World::new(57_600, 0.05, 21).with_auth(old.clone());
    w.gateway = borelink_net::Gateway::new(
        borelink_net::GatewayConfig {
            auth: Some(GatewayAuth {
                master: old.clone(),
                also_accept: Some(new.clone()),
            }),
            ..w.gateway.config().clone()
        },
        w.now,
    );
    w.string_topology(&[0, 1, 2], 1);
    let mut c1 = w.node_config(1);
    c1.auth = Some(NodeAuth {
        keys: new.node_keys(1),
        also_accept: Some(old.node_keys(1)),
    });
    let mut c2 = w.node_config(2);
    c2.auth = Some(NodeAuth {
        keys: old.node_keys(2),
        also_accept: Some(new.node_keys(2)),
    });
    w.add_node(c1);
    w.add_node(c2);
    w.run_for(secs(15));
    for id in 1..=2 {
        w.set_source(id, ms(100), 10, secs(30));
    }
    w.run_for(secs(90));
    for id in 1..=2 {
        assert!(w.generated(id) > 0);
        assert_eq!(w.delivered(id), u64::from(w.generated(id)), "origin {id}");
        w.assert_in_order(id);
    }
    assert_eq!(w.gateway.stats().dropped.bad_link_tag, 0);
    // After the changeover (only the new master): a node still on the old keys is refused.
    let mut after = borelink_net::Gateway::new(
        borelink_net::GatewayConfig {
            auth: Some(GatewayAuth {
                master: new,
                also_accept: None,
            }),
            ..borelink_net::GatewayConfig::default()
        },
        w.now,
    );
    let frames = frames_of_a_node_keyed_by(&old, 2, w.now);
    for f in &frames {
        after.handle_frame(w.now, f);
    }
    // Its beacons fail the tag; its other frames come from a sender never authenticated.
    let d = after.stats().dropped;
    assert!(d.bad_link_tag >= 1, "{d:?}");
    assert_eq!(
        d.bad_link_tag + d.unknown_sender,
        frames.len() as u64,
        "{d:?}"
    );
    assert_eq!(after.stats().frames_received, 0);
}

/// Frames of node `id` holding `master`'s derived keys (joined to a gateway of that master,
/// a batch submitted): what a station keyed for another string, or for a retired key,
/// sends.
fn frames_of_a_node_keyed_by(
    master: &MasterKey,
    id: u16,
    now: borelink_net::Instant,
) -> Vec<Vec<u8>> {
    let mut gw = borelink_net::Gateway::new(
        borelink_net::GatewayConfig {
            auth: Some(GatewayAuth {
                master: master.clone(),
                also_accept: None,
            }),
            ..borelink_net::GatewayConfig::default()
        },
        now,
    );
    let mut node = borelink_net::Node::new(
        borelink_net::NodeConfig {
            auth: Some(NodeAuth {
                keys: master.node_keys(id),
                also_accept: None,
            }),
            ..borelink_net::NodeConfig::new(id)
        },
        1,
        now,
    );
    let beacon = gw.poll_transmit(now).expect("a gateway beacons at start");
    node.handle_frame(now, &beacon.bytes);
    assert_eq!(node.parent(), Some(0));
    if let Message::Samples(b) = forged_batch(id, 1, 0).message {
        node.submit_samples(now, b.resolve(None).unwrap());
    }
    let mut out = Vec::new();
    let mut t = now;
    for _ in 0..50 {
        t = t + ms(100);
        node.handle_timeout(t);
        while let Some(tx) = node.poll_transmit(t) {
            out.push(tx.bytes);
        }
    }
    assert!(!out.is_empty());
    out
}
