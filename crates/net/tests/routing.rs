//! Routing: repair when a parent goes silent or fails, the insert-at-surface case, and
//! loop-free behaviour when the string is cut.

mod harness;

use borelink_net::NodeEvent;
use harness::{ms, secs, World};

#[test]
fn silent_parent_is_replaced_by_the_backup() {
    let mut w = World::chain(57_600, 0.0, 21, 4, 2);
    w.run_for(secs(30));
    let p3 = w.node(3).parent().unwrap();
    let b3 = w
        .node(3)
        .backup_parent()
        .expect("range 2 gives node 3 a backup parent");
    assert_ne!(p3, b3);
    assert!(w.node(3).rank() > 0);
    // No traffic: only silence (parent_timeout) can reveal the failure.
    w.crash(p3);
    let t0 = w.now;
    let timeout = w.node(3).config().parent_timeout;
    assert!(w.run_until(timeout * 2, |w| w.node(3).parent() != Some(p3)));
    let took = w.now.saturating_duration_since(t0);
    assert!(took <= timeout + secs(6), "repaired after {took:?}");
    let new = w.node(3).parent().unwrap();
    assert!(new != p3 && w.nodes[&new].node.is_some());
    assert!(w.node(3).stats().repairs >= 1);
    assert!(w.nodes[&3]
        .events
        .iter()
        .any(|e| matches!(e, NodeEvent::ParentChanged { parent: Some(p) } if *p == new)));
}

#[test]
fn failing_parent_under_traffic_is_skipped_quickly_and_nothing_is_lost() {
    let mut w = World::chain(57_600, 0.0, 22, 5, 2);
    w.run_for(secs(20));
    for id in 1..=5 {
        w.set_source(id, ms(100), 10, secs(60));
    }
    w.run_for(secs(10));
    let p5 = w.node(5).parent().unwrap();
    w.crash(p5);
    let t0 = w.now;
    assert!(w.run_until(secs(30), |w| w.node(5).parent() != Some(p5)));
    let took = w.now.saturating_duration_since(t0);
    let timeout = w.node(5).config().parent_timeout;
    assert!(
        took < timeout,
        "ARQ failure repaired in {took:?}, before the silence timeout"
    );
    w.run_for(secs(120));
    for id in (1..=5).filter(|id| *id != p5) {
        assert_eq!(w.delivered(id), u64::from(w.generated(id)), "origin {id}");
        w.assert_in_order(id);
    }
}

#[test]
fn node_inserted_at_the_surface_is_absorbed() {
    let mut w = World::chain(57_600, 0.0, 23, 3, 1);
    w.run_for(secs(10));
    for id in 1..=3 {
        w.set_source(id, ms(100), 10, secs(100));
    }
    w.run_for(secs(20));
    // Pipe added: node 10 appears between the gateway and node 1; everybody moves down.
    let c = w.node_config(10);
    w.add_node(c);
    w.string_topology(&[10, 1, 2, 3], 1);
    assert!(w.run_until(secs(40), |w| w.node(1).parent() == Some(10)));
    assert_eq!(w.node(10).parent(), Some(0));
    w.run_for(secs(20));
    assert_eq!(w.node(3).hops(), 4);
    assert!(
        w.gateway.routes().contains(&(3, 10)),
        "downward route relearned: {:?}",
        w.gateway.routes()
    );
    let id = w.push(3, 9);
    assert!(w.run_until(secs(30), |w| matches!(
        w.gateway.push_state(id),
        Some(borelink_net::PushState::Acknowledged(_))
    )));
    w.run_for(secs(120));
    for id in 1..=3 {
        assert_eq!(
            w.delivered(id),
            u64::from(w.generated(id)),
            "origin {id} lost nothing"
        );
        assert_eq!(w.lost(id), 0);
        w.assert_in_order(id);
    }
}

#[test]
fn inserted_node_with_long_range_keeps_the_direct_link() {
    let mut w = World::chain(57_600, 0.0, 24, 3, 2);
    w.run_for(secs(10));
    assert_eq!(w.node(1).parent(), Some(0));
    let c = w.node_config(10);
    w.add_node(c);
    w.string_topology(&[10, 1, 2, 3], 2);
    w.run_for(secs(30));
    assert_eq!(w.node(10).parent(), Some(0));
    assert_eq!(
        w.node(1).parent(),
        Some(0),
        "still in range of the gateway: keeps it"
    );
    // Node 2 now two spacings from the gateway... three: it goes through 10 or 1.
    let p2 = w.node(2).parent().unwrap();
    assert!(p2 == 10 || p2 == 1);
}

#[test]
fn cut_string_orphans_the_subtree_without_counting_to_infinity() {
    let mut w = World::chain(57_600, 0.0, 25, 5, 1);
    w.run_for(secs(10));
    w.crash(1);
    w.run_for(secs(60));
    for id in 2..=5 {
        assert_eq!(w.node(id).parent(), None, "node {id} orphaned");
        assert_eq!(w.node(id).rank(), u16::MAX);
    }
    // No beacons from orphans after the poison, so no loop forms.
    let sent: Vec<u64> = (2..=5).map(|id| w.node(id).stats().beacons_sent).collect();
    w.run_for(secs(60));
    let later: Vec<u64> = (2..=5).map(|id| w.node(id).stats().beacons_sent).collect();
    assert_eq!(sent, later);
    w.restart(1);
    assert!(w.run_until(secs(60), |w| (1..=5)
        .all(|id| w.node(id).parent().is_some())));
    for id in 1..=5 {
        assert_eq!(w.node(id).hops(), id as u8);
    }
}

/// Issue 14: a cut string detaches once and rejoins once per node below the cut. Nodes 4–6
/// die together; with a radio range of three nodes, 7–12 then hear nobody above. The nodes
/// the poison reaches do not attach to each other (route numbers: none of them has heard the
/// gateway since the route died).
#[test]
fn a_cut_string_detaches_once_and_rejoins_once_per_node() {
    let mut w = World::chain(57_600, 0.0, 26, 12, 3);
    assert!(w.run_until(secs(60), |w| (1..=12)
        .all(|id| w.node(id).parent().is_some())));
    w.run_for(secs(30));
    let changes = |w: &World| -> Vec<u64> {
        (7..=12)
            .map(|id| w.node(id).stats().parent_changes)
            .collect()
    };
    let before = changes(&w);
    for id in 4..=6 {
        w.crash(id);
    }
    w.run_for(secs(90));
    for id in 7..=12 {
        assert_eq!(w.node(id).parent(), None, "node {id} orphaned");
    }
    let cut = changes(&w);
    // The nodes in range of the dead ones may try a dying neighbour before they detach
    // (measured: 3, 2, 2, then 1 each below); the rest detach once, on the poison.
    let during: Vec<u64> = before.iter().zip(&cut).map(|(b, c)| c - b).collect();
    assert!(during.iter().all(|&d| (1..=3).contains(&d)), "{during:?}");
    assert!(during[3..].iter().all(|&d| d == 1), "{during:?}");
    assert!(during.iter().sum::<u64>() <= 10, "{during:?}");
    for id in 4..=6 {
        w.restart(id);
    }
    assert!(w.run_until(secs(120), |w| (1..=12)
        .all(|id| w.node(id).parent().is_some())));
    w.run_for(secs(30));
    let healed = changes(&w);
    for (i, (c, h)) in cut.iter().zip(&healed).enumerate() {
        assert!(
            h - c <= 2,
            "node {}: rejoined ({cut:?} -> {healed:?})",
            i + 7
        );
    }
}
