//! Node commands end to end through relays: delivered down like a parameter push, answered
//! up like a parameter ack, retried over lossy hops, handed to the target's owner once, never
//! to a relay's.

mod harness;

use borelink_net::{CommandState, Duration, GatewayEvent, NodeEvent};
use borelink_proto::CommandOutcome;
use harness::World;

fn secs(s: u64) -> Duration {
    Duration::from_secs(s)
}

fn ms(v: u64) -> Duration {
    Duration::from_millis(v)
}

#[test]
fn a_command_reaches_the_deepest_node_through_lossy_relays_once() {
    let mut w = World::chain(57_600, 0.05, 17, 6, 1);
    w.run_for(secs(10));
    for id in 1..=6 {
        w.set_source(id, ms(200), 10, secs(60));
    }
    w.run_for(secs(5));
    let id = w.command(6, 41);
    assert!(w.run_until(secs(60), |w| matches!(
        w.gateway.command_state(id),
        Some(CommandState::Acknowledged(_))
    )));
    match w.gateway.command_state(id) {
        Some(CommandState::Acknowledged(ack)) => {
            assert_eq!((ack.node, ack.seq), (6, 41));
            assert_eq!(ack.outcome, CommandOutcome::Applied);
        }
        other => panic!("{other:?}"),
    }
    // The target's owner saw it exactly once (retries answered from memory); the relays'
    // owners never.
    assert_eq!(w.nodes[&6].commands.len(), 1);
    for relay in 1..=5 {
        assert!(w.nodes[&relay].commands.is_empty(), "relay {relay}");
        assert!(!w.nodes[&relay]
            .events
            .iter()
            .any(|e| matches!(e, NodeEvent::CommandReceived(_))));
    }
    assert!(
        w.nodes[&5]
            .node
            .as_ref()
            .unwrap()
            .stats()
            .frames_forwarded_down
            > 0
    );
    // The progress came as events, ending in the acknowledgement.
    let updates: Vec<&CommandState> = w
        .gw_events
        .iter()
        .filter_map(|e| match e {
            GatewayEvent::CommandUpdate { id: i, state } if *i == id => Some(state),
            _ => None,
        })
        .collect();
    assert_eq!(updates.first().map(|s| s.as_str()), Some("pending"));
    assert_eq!(updates.last().map(|s| s.as_str()), Some("applied"));
    assert_eq!(w.gateway.stats().commands_acknowledged, 1);
    // Pushes are untouched by commands.
    assert!(w.gateway.pushes().is_empty());
}

#[test]
fn a_command_to_a_node_never_heard_fails_at_the_deadline() {
    let mut w = World::chain(57_600, 0.0, 5, 2, 1);
    w.run_for(secs(5));
    let id = w.command(9, 1);
    let deadline = w.gateway.config().push_deadline;
    w.run_for(deadline + secs(1));
    assert!(matches!(
        w.gateway.command_state(id),
        Some(CommandState::Failed { .. })
    ));
    assert_eq!(w.gateway.stats().commands_failed, 1);
}
