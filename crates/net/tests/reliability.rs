//! End-to-end reliability: lossy hops, a relay crash, and parameter pushes.

mod harness;

use borelink_net::{GatewayEvent, LossReason, LostSamples, PushState};
use borelink_proto::ParamOutcome;
use harness::{ms, secs, World};

#[test]
fn lossy_hops_lose_nothing_end_to_end() {
    let mut w = World::chain(57_600, 0.10, 7, 6, 1);
    w.run_for(secs(10));
    for id in 1..=6 {
        w.set_source(id, ms(100), 10, secs(30));
    }
    w.run_for(secs(90));
    for id in 1..=6 {
        assert_eq!(w.delivered(id), u64::from(w.generated(id)), "origin {id}");
        assert_eq!(w.lost(id), 0);
        w.assert_in_order(id);
    }
    let s = w.node(6).stats();
    assert!(
        s.retransmissions > 0,
        "loss forced link retransmissions: {s:?}"
    );
}

#[test]
fn relay_crash_loses_nothing_thanks_to_e2e_resend() {
    // 9600 bit/s so the relay holds a backlog when it dies.
    let mut w = World::chain(9_600, 0.0, 3, 4, 1);
    w.run_for(secs(10));
    for id in 3..=4 {
        w.set_source(id, ms(100), 6, secs(40));
    }
    w.run_for(secs(10));
    // Crash the relay (node 2) while frames it acknowledged sit in its queue.
    assert!(w.run_until(secs(10), |w| w.node(2).uplink_queue_bytes() > 300));
    let backlog = w.node(2).queue_bytes();
    w.crash(2);
    w.run_for(secs(25));
    assert_eq!(w.node(3).parent(), None, "node 3 has no other way up");
    w.restart(2);
    w.run_for(secs(120));
    for id in 3..=4 {
        assert_eq!(
            w.delivered(id),
            u64::from(w.generated(id)),
            "origin {id} lost nothing though relay died with {backlog} bytes queued"
        );
        assert_eq!(w.lost(id), 0);
        w.assert_in_order(id);
        assert!(w.node(id).stats().e2e_resends > 0);
        assert_eq!(w.node(id).unacked_samples(), 0);
    }
    assert!(w.gw_events.iter().any(|e| matches!(
        e,
        GatewayEvent::NodeSeen {
            node: 2,
            boot_epoch: 2
        }
    )));
}

#[test]
fn origin_restart_closes_old_epoch_with_accounted_loss() {
    let mut w = World::chain(9_600, 0.0, 5, 2, 1);
    w.reconfigure(2, |c| c.status_interval = secs(1));
    w.run_for(secs(5));
    w.set_source(2, ms(100), 20, secs(100));
    w.run_for(secs(10));
    // Origin 2 dies with unacknowledged samples in its ring.
    assert!(w.node(2).unacked_samples() > 0);
    let before = w.generated(2);
    w.crash(2);
    w.run_for(secs(2));
    w.restart(2);
    w.run_for(secs(10));
    let lost_restart: u64 = w
        .gw_events
        .iter()
        .map(|e| match e {
            GatewayEvent::SamplesLost(LostSamples {
                origin: 2,
                boot_epoch: 1,
                count,
                reason: LossReason::OriginRestarted,
                ..
            }) => u64::from(*count),
            _ => 0,
        })
        .sum();
    let delivered_epoch1: u64 = w
        .gw_events
        .iter()
        .map(|e| match e {
            GatewayEvent::Delivered(b) if b.origin == 2 && b.boot_epoch == 1 => {
                b.samples.0.len() as u64
            }
            _ => 0,
        })
        .sum();
    assert!(lost_restart > 0);
    // Everything the origin reported producing (status each second) is accounted for.
    let accounted = delivered_epoch1 + lost_restart;
    assert!(
        accounted <= u64::from(before) && accounted + 2 * 200 >= u64::from(before),
        "{delivered_epoch1} + {lost_restart} vs {before}"
    );
    w.assert_in_order(2);
    assert!(w.gateway.stats().samples_lost.origin_restarted == lost_restart);
}

#[test]
fn push_to_the_deepest_node_is_applied_over_lossy_hops() {
    let mut w = World::chain(57_600, 0.05, 11, 12, 1);
    w.run_for(secs(10));
    for id in 1..=12 {
        w.set_source(id, ms(200), 10, secs(60));
    }
    w.run_for(secs(5));
    let id = w.push(12, 3);
    let start = w.now;
    assert!(w.run_until(secs(60), |w| matches!(
        w.gateway.push_state(id),
        Some(PushState::Acknowledged(_))
    )));
    let took = w.now.saturating_duration_since(start);
    assert!(took < secs(30), "push took {took:?}");
    match w.gateway.push_state(id) {
        Some(PushState::Acknowledged(ack)) => assert_eq!(ack.outcome, ParamOutcome::Applied),
        other => panic!("{other:?}"),
    }
    assert_eq!(
        w.nodes[&12].applied.len(),
        1,
        "applied once; retries are deduplicated"
    );
    assert!(w
        .gw_events
        .iter()
        .any(|e| matches!(e, GatewayEvent::PushUpdate { id: i, state: PushState::Pending { attempts: 1 } } if *i == id)));
}

#[test]
fn push_to_an_unreachable_node_stays_pending_then_fails() {
    let mut w = World::chain(57_600, 0.0, 2, 3, 1);
    w.run_for(secs(5));
    w.crash(3);
    let id = w.push(3, 1);
    w.run_for(secs(100));
    assert!(matches!(
        w.gateway.push_state(id),
        Some(PushState::Pending { .. })
    ));
    // Node comes back before the deadline: the push completes.
    w.restart(3);
    assert!(w.run_until(secs(120), |w| matches!(
        w.gateway.push_state(id),
        Some(PushState::Acknowledged(_))
    )));
    // A push to a node that never answers fails at the deadline.
    w.crash(3);
    let id2 = w.push(3, 2);
    w.run_for(secs(310));
    assert!(matches!(
        w.gateway.push_state(id2),
        Some(PushState::Failed { .. })
    ));
    assert_eq!(w.gateway.stats().pushes_failed, 1);
}
