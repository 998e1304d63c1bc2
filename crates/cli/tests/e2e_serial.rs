//! End to end over a serial link: a gateway and one node agent joined by a pseudo-terminal
//! pair made by `socat` (installed by `.ci/run`); samples arrive and a push is applied over
//! the byte stream.

mod common;

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use common::{
    accel_version, node, push_wait, samples_stored, status, wait_all_seen, wait_for, Daemons, World,
};

/// `socat -d -d pty,raw,echo=0 pty,raw,echo=0`, killed on drop.
struct Socat {
    child: Child,
    paths: [String; 2],
}

impl Socat {
    fn start() -> Socat {
        let mut child = match Command::new("socat")
            .args(["-d", "-d", "pty,raw,echo=0", "pty,raw,echo=0"])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
        {
            Ok(c) => c,
            Err(e) => panic!(
                "socat is needed for the serial end-to-end test and could not be started ({e}); \
                 .ci/run installs it (apt-get install socat)"
            ),
        };
        let stderr = child.stderr.take().unwrap();
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                // "... N PTY is /dev/pts/7"
                if let Some(i) = line.find("PTY is ") {
                    let _ = tx.send(line[i + 7..].trim().to_string());
                }
            }
        });
        let deadline = Instant::now() + Duration::from_secs(10);
        let mut paths = Vec::new();
        while paths.len() < 2 {
            let left = deadline.saturating_duration_since(Instant::now());
            match rx.recv_timeout(left) {
                Ok(p) => paths.push(p),
                Err(_) => {
                    let _ = child.kill();
                    panic!("socat did not report two ptys within 10 s");
                }
            }
        }
        Socat {
            child,
            paths: [paths[0].clone(), paths[1].clone()],
        }
    }
}

impl Drop for Socat {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn serial_link(path: &str) -> toml::Value {
    let mut t = toml::Table::new();
    t.insert("kind".into(), "serial".into());
    t.insert("path".into(), path.into());
    t.insert("baud".into(), 115200.into());
    toml::Value::Table(t)
}

#[test]
fn gateway_and_node_over_a_pty_pair() {
    let socat = Socat::start();
    let world = World::setup(
        "serial",
        1,
        &["--loss", "0", "--jitter-ms", "0", "--delay-ms", "0"],
    );
    let [a, b] = socat.paths.clone();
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
