//! End to end: the real `borelink gateway` publishes over TLS (`mqtts://127.0.0.1:PORT`
//! with `ca_file`) to a mosquitto whose TLS listener has a certificate signed by a CA made
//! in the test (openssl); a subscriber on the broker's plain loopback listener receives the
//! samples and the node's status. The same gateway with `mqtts://` and no CA to trust (the
//! system's roots) never gets a connection accepted.

mod common;

use std::time::Duration;

use common::mosquitto::{record_kind, Broker, Subscriber};
use common::{metrics, wait_all_seen, wait_for, Daemons, World};

const EDGE: &str = "well-tls";

/// The gateway config's `[mqtt]`: `url`, and `ca_file` if given.
fn mqtt(url: String, ca: Option<String>) -> impl FnOnce(&mut toml::Table) {
    move |t: &mut toml::Table| {
        let mut m = toml::Table::new();
        m.insert("url".into(), url.into());
        m.insert("edge_node_id".into(), EDGE.into());
        if let Some(ca) = ca {
            m.insert("ca_file".into(), ca.into());
        }
        t.insert("mqtt".into(), m.into());
    }
}

fn metric(world: &World, name: &str) -> Option<u64> {
    let m = metrics(world.http)?;
    m.lines()
        .find_map(|l| l.strip_prefix(name)?.strip_prefix(' ')?.trim().parse().ok())
}

#[test]
fn the_gateway_publishes_over_tls_to_a_broker_with_a_test_ca() {
    let world = World::setup(
        "mqtt-tls",
        1,
        &[
            "--loss",
            "0",
            "--jitter-ms",
            "0",
            "--delay-ms",
            "0",
            "--rate-hz",
            "20",
        ],
    );
    let (broker, ca) = Broker::start_tls(&world.dir);
    let tls_port = broker.tls_port.unwrap();
    let sub = Subscriber::start(broker.port, "e2e-tls-subscriber");
    world.edit_config(
        "gateway.toml",
        mqtt(
            format!("mqtts://127.0.0.1:{tls_port}"),
            Some(ca.display().to_string()),
        ),
    );
    let mut d = Daemons::new(&world);
    d.start("gateway");
    d.start("node-1");
    wait_all_seen(&world, &mut d, Duration::from_secs(45));
    wait_for(
        "samples and a status record over TLS",
        Duration::from_secs(30),
        &mut d,
        || {
            let status = sub
                .seen
                .lock()
                .unwrap()
                .records
                .iter()
                .any(|(_, p)| record_kind(p) == Some("status"));
            (sub.received(EDGE) > 100 && status).then_some(())
        },
    );
    assert_eq!(metric(&world, "borelink_mqtt_connected"), Some(1));
    assert_eq!(sub.seen.lock().unwrap().bad_payloads, 0);
    assert_eq!(d.terminate("gateway"), Some(0), "{}", d.logs());

    // Without the test CA (the system's roots) the broker's certificate is refused.
    world.edit_config(
        "gateway.toml",
        mqtt(format!("mqtts://127.0.0.1:{tls_port}"), None),
    );
    d.start("gateway");
    wait_for(
        "the gateway's metrics",
        Duration::from_secs(20),
        &mut d,
        || metric(&world, "borelink_mqtt_connections_total"),
    );
    // Bounded: several reconnection attempts (100 ms doubling) happen in 3 s.
    let until = std::time::Instant::now() + Duration::from_secs(3);
    while std::time::Instant::now() < until {
        assert_eq!(
            metric(&world, "borelink_mqtt_connections_total"),
            Some(0),
            "a connection accepted without trusting the test CA"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    assert_eq!(d.terminate("gateway"), Some(0), "{}", d.logs());
    drop(broker);
}
