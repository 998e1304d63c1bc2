//! End to end: the string's frame-authentication master key rotated while the daemons
//! restart one at a time (docs/security.md, "Frame key rotation without losing the
//! string"): (1) every station restarted with the new generation *accepted*
//! (`accept_master_key`, `accept_key`), (2) each restarted sending with the new one and
//! accepting the old, (3) each restarted with the new one only. After every restart the
//! station is heard again; at the end the string works under the new key alone and every
//! stream is whole (no gap, nothing declared lost).

mod common;

use std::time::Duration;

use common::{
    check_accounting, control, frames_dropped, get_json, hand_params, losses, metrics, node,
    node_dropped, push_wait, run_cli, wait_all_seen, wait_for, Daemons, World,
};
use serde_json::Value;

/// Refusals by the authentication checks (`bad_link_tag`, `bad_e2e_tag`, `missing_tag`) at
/// the gateway (`/metrics`, since its start) and at both nodes (control `status`).
fn auth_refusals(world: &World) -> Option<u64> {
    let reasons = ["bad_link_tag", "bad_e2e_tag", "missing_tag"];
    let m = metrics(world.http)?;
    let mut n: u64 = reasons.iter().map(|r| frames_dropped(&m, r)).sum();
    for i in 1..=2 {
        let status = control(world.control_addr(&format!("node-{i}.toml")), "status")?;
        n += reasons
            .iter()
            .map(|r| node_dropped(&status, r))
            .sum::<u64>();
    }
    Some(n)
}

fn nodes(world: &World) -> Option<Value> {
    get_json(world.http, "/api/v1/nodes")
}

fn stored(world: &World, id: u64) -> Option<(u64, u64)> {
    let v = nodes(world)?;
    let n = node(&v, id)?;
    Some((n["boot_epoch"].as_u64()?, n["samples_stored"].as_u64()?))
}

/// Restarts `name` (with its config as edited) and waits until every node is heard with
/// new samples stored after the restart.
fn restart(world: &World, d: &mut Daemons, name: &str) {
    let before: Vec<(u64, u64)> = (1..=2).map(|i| stored(world, i).unwrap()).collect();
    d.terminate(name);
    d.start(name);
    wait_for(
        &format!("every node delivering after {name}'s restart"),
        Duration::from_secs(60),
        d,
        || {
            (1..=2u64)
                .all(|i| {
                    stored(world, i).is_some_and(|(epoch, n)| {
                        let (e0, n0) = before[i as usize - 1];
                        // A restarted node starts a new epoch (its count starts again).
                        if epoch != e0 {
                            n >= 20
                        } else {
                            n >= n0 + 20
                        }
                    })
                })
                .then_some(())
        },
    );
    // At every moment every receiver accepted what it heard: nothing refused by the
    // authentication checks anywhere (a station on keys its neighbours do not accept
    // would be counted here).
    let refused = wait_for("the counters", Duration::from_secs(10), d, || {
        auth_refusals(world)
    });
    assert_eq!(refused, 0, "frames refused after {name}'s restart");
}

fn set_auth(world: &World, file: &str, key: &str, send: &str, accept: Option<&str>) {
    world.edit_config(file, |t| {
        let auth = t["auth"].as_table_mut().unwrap();
        auth.insert(key.into(), send.into());
        let accept_key = if key == "master_key" {
            "accept_master_key"
        } else {
            "accept_key"
        };
        match accept {
            Some(a) => {
                auth.insert(accept_key.into(), a.into());
            }
            None => {
                auth.remove(accept_key);
            }
        }
    });
}

#[test]
fn master_key_rotation_with_restarting_daemons_loses_nothing() {
    let world = World::setup(
        "rotation",
        2,
        &["--loss", "0", "--jitter-ms", "0", "--delay-ms", "0"],
    );
    let mut d = Daemons::new(&world);
    d.start("gateway");
    d.start_all_nodes(2);
    wait_all_seen(&world, &mut d, Duration::from_secs(60));

    // The new generation: a master and every node's keys derived from it.
    let out = run_cli(
        &["keygen", "--auth-master", "--out", "keys2"],
        &world.dir,
        Duration::from_secs(20),
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for i in 1..=2 {
        let out = run_cli(
            &[
                "keygen",
                "--node-key",
                &i.to_string(),
                "--master",
                "keys2/auth-master.key",
                "--out",
                &format!("keys2/node-{i}.key"),
            ],
            &world.dir,
            Duration::from_secs(20),
        );
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let stations = ["node-1", "node-2", "gateway"];
    let key_of = |name: &str, gen: &str| {
        if name == "gateway" {
            format!("{gen}/auth-master.key")
        } else {
            format!("{gen}/{name}.key")
        }
    };
    let file = |name: &str| format!("{name}.toml");
    let field = |name: &str| {
        if name == "gateway" {
            "master_key"
        } else {
            "key"
        }
    };
    // (1) Accept the new generation, one station at a time.
    for s in stations {
        set_auth(
            &world,
            &file(s),
            field(s),
            &key_of(s, "keys"),
            Some(&key_of(s, "keys2")),
        );
        restart(&world, &mut d, s);
    }
    // (2) Send with the new generation, accept the old.
    for s in stations {
        set_auth(
            &world,
            &file(s),
            field(s),
            &key_of(s, "keys2"),
            Some(&key_of(s, "keys")),
        );
        restart(&world, &mut d, s);
    }
    // (3) The new generation only.
    for s in stations {
        set_auth(&world, &file(s), field(s), &key_of(s, "keys2"), None);
        restart(&world, &mut d, s);
    }
    // The string works under the new key alone (the last restarts above delivered with
    // it): no station names the old generation any more.
    for s in stations {
        let t: toml::Table =
            toml::from_str(&std::fs::read_to_string(world.dir.join(file(s))).unwrap()).unwrap();
        let auth = t["auth"].as_table().unwrap();
        assert_eq!(auth.len(), 1, "{s}: {auth:?}");
        assert!(
            auth[field(s)].as_str().unwrap().starts_with("keys2/"),
            "{s}: {auth:?}"
        );
    }
    // Downlink under the new key: a push applied and acknowledged.
    let params = hand_params(&world, "accel.toml");
    let out = push_wait(&world, "2", &params);
    assert!(
        out.status.success(),
        "push under the new key: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    d.terminate("gateway");
    check_accounting(&world.db());
    let lost = losses(&world.db());
    assert!(lost.is_empty(), "samples declared lost: {lost:?}");
}
