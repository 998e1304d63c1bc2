//! End to end over a serial link: a gateway and one node agent on the two slave paths of a
//! pseudo-terminal pair joined in-process (`common::pty::PtyLink`, no external tool); samples
//! arrive and a push is applied over the byte stream.

mod common;

use std::time::Duration;

use common::pty::PtyLink;
use common::{
    accel_version, node, push_wait, samples_stored, status, wait_all_seen, wait_for, Daemons, World,
};

fn serial_link(path: &str) -> toml::Value {
    let mut t = toml::Table::new();
    t.insert("kind".into(), "serial".into());
    t.insert("path".into(), path.into());
    t.insert("baud".into(), 115200.into());
    toml::Value::Table(t)
}

#[test]
fn gateway_and_node_over_a_pty_pair() {
    let ptys = PtyLink::new();
    let world = World::setup(
        "serial",
        1,
        &["--loss", "0", "--jitter-ms", "0", "--delay-ms", "0"],
    );
    let [a, b] = ptys.paths.clone();
    world.edit_config("gateway.toml", |t| {
        t.insert("link".into(), serial_link(&a));
    });
    world.edit_config("node-1.toml", |t| {
        t.insert("link".into(), serial_link(&b));
    });
    let mut d = Daemons::new(&world);
    d.start("gateway");
    d.start("node-1");
    wait_all_seen(&world, &mut d, Duration::from_secs(45));
    wait_for(
        "samples over the serial link",
        Duration::from_secs(30),
        &mut d,
        || (samples_stored(&world) > 50).then_some(()),
    );
    let params = world.dir.join("p.toml");
    std::fs::write(
        &params,
        "format = \"borelink-params/1\"\nm = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]\nb = [0.1, 0.1, 0.1]\n",
    )
    .unwrap();
    let out = push_wait(&world, "1", &params);
    assert!(
        out.status.success(),
        "push over serial: {}\n{}",
        String::from_utf8_lossy(&out.stderr),
        d.logs()
    );
    assert_eq!(accel_version(&node(&status(&world), 1).unwrap()), Some(1));
    d.assert_running();
    assert_eq!(d.terminate("node-1"), Some(0));
    assert_eq!(d.terminate("gateway"), Some(0));
    let lost = common::check_accounting(&world.db());
    assert!(!lost.is_empty());
}
