//! Fair sharing of a relay's uplink between origins, and the byte bounds of every queue,
//! under saturation.

mod harness;

use borelink_net::GatewayEvent;
use borelink_proto::GATEWAY_ID;
use harness::{ms, secs, World};

fn jain(x: &[f64]) -> f64 {
    let s: f64 = x.iter().sum();
    let s2: f64 = x.iter().map(|v| v * v).sum();
    s * s / (x.len() as f64 * s2)
}

#[test]
fn two_origins_behind_one_relay_share_the_uplink_and_queues_stay_bounded() {
    let mut w = harness::World::new(9_600, 0.0, 31);
    for id in 1..=3 {
        let mut c = w.node_config(id);
        c.uplink_queue_bytes = 4 * 1024;
        w.add_node(c);
    }
    w.link(GATEWAY_ID, 1);
    w.link(1, 2);
    w.link(1, 3);
    w.run_for(secs(10));
    // Origin 2 offers four times what origin 3 does; both exceed the relay's uplink.
    w.set_source(2, ms(100), 64, secs(200));
    w.set_source(3, ms(400), 64, secs(200));
    w.run_for(secs(30));
    let mark = w.gw_events.len();
    let end = w.now + secs(60);
    let mut max_q = 0;
    while w.step(end) {
        max_q = max_q.max(w.node(1).uplink_queue_bytes());
        assert!(w.node(1).uplink_queue_bytes() <= 4 * 1024);
        for id in 2..=3 {
            assert!(w.node(id).uplink_queue_bytes() <= w.node(id).config().uplink_queue_bytes);
        }
    }
    let mut got = [0u64; 2];
    for e in &w.gw_events[mark..] {
        if let GatewayEvent::Delivered(b) = e {
            if b.origin == 2 || b.origin == 3 {
                got[usize::from(b.origin - 2)] += b.samples.0.len() as u64;
            }
        }
    }
    let j = jain(&[got[0] as f64, got[1] as f64]);
    assert!(j >= 0.95, "Jain index {j:.3}, delivered {got:?}");
    assert!(got[0] > 3_000, "the uplink is used: {got:?}");
    assert!(max_q > 2 * 1024, "relay queue was under pressure: {max_q}");
    let relay = w.node(1).stats();
    assert!(
        relay.dropped.queue_full > 0,
        "overflow is counted: {relay:?}"
    );
    // Origins report what their rings evicted; the gateway accounts it.
    let lost_at_origin: u64 = (2..=3)
        .map(|id| w.node(id).stats().samples_lost.ring_overflow)
        .sum();
    assert!(lost_at_origin > 0);
    w.assert_in_order(2);
    w.assert_in_order(3);
}

#[test]
fn origins_of_different_depth_get_equal_shares() {
    // Deep nodes must not starve behind shallow ones: 4 saturating origins in a chain.
    let mut w = World::chain(9_600, 0.0, 32, 4, 1);
    w.run_for(secs(10));
    for id in 1..=4 {
        w.set_source(id, ms(100), 64, secs(200));
    }
    w.run_for(secs(40));
    let mark = w.gw_events.len();
    w.run_for(secs(120));
    let mut got = [0f64; 4];
    for e in &w.gw_events[mark..] {
        if let GatewayEvent::Delivered(b) = e {
            got[usize::from(b.origin - 1)] += b.samples.0.len() as f64;
        }
    }
    let j = jain(&got);
    assert!(j >= 0.95, "Jain index {j:.3}, delivered {got:?}");
}
