//! Multi-hop delivery end to end over the test harness.

mod harness;

use borelink_net::GatewayEvent;
use harness::{ms, secs, World};

#[test]
fn multi_hop_delivery_over_a_perfect_medium() {
    let mut w = World::chain(57_600, 0.0, 1, 5, 1);
    w.run_for(secs(5));
    for id in 1..=5 {
        assert_eq!(w.node(id).hops(), id as u8, "node {id} joined at its depth");
        assert_eq!(w.node(id).parent(), Some(id - 1));
    }
    for id in 1..=5 {
        w.set_source(id, ms(100), 10, secs(20));
    }
    w.run_for(secs(40));
    for id in 1..=5 {
        let generated = u64::from(w.generated(id));
        assert_eq!(generated, 2000);
        assert_eq!(w.delivered(id), generated, "origin {id} delivered all");
        assert_eq!(w.lost(id), 0);
        w.assert_in_order(id);
        assert_eq!(
            w.node(id).unacked_samples(),
            0,
            "origin {id} ring drained by e2e acks"
        );
    }
    assert!(w
        .gw_events
        .iter()
        .any(|e| matches!(e, GatewayEvent::Status(s) if s.node == 5 && s.hops == 5)));
    let st = w.gateway.stream(5, 0).unwrap();
    assert_eq!(st.next_expected, 2000);
    assert!(st.gaps.is_empty());
}
