//! End to end: the real `borelink gateway` with `[wits] serial = <pty>` (no TCP server)
//! writes WITS level 0 records down a serial line while a node delivers samples: the other
//! end of an in-process pseudo-terminal receives record 80 (the node's latest reading) and
//! record 81 (its status) under the documented item numbers (docs/integration.md).

mod common;

use std::io::Read;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use common::pty::{make_raw, openpty, slave_path};
use common::{wait_all_seen, wait_for, Daemons, World};

#[test]
fn wits_records_of_readings_and_node_status_go_down_a_serial_line() {
    let world = World::setup(
        "wits-serial",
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
    let (master, slave) = openpty();
    make_raw(&slave);
    let path = slave_path(&slave);
    world.edit_config("gateway.toml", |t| {
        let mut w = toml::Table::new();
        w.insert("serial".into(), path.clone().into());
        w.insert("baud".into(), 115_200.into());
        w.insert("interval_s".into(), 0.1.into());
        t.insert("wits".into(), w.into());
    });
    // The far end of the line: everything read, on a thread that ends with the pty.
    let got = Arc::new(Mutex::new(String::new()));
    let g2 = got.clone();
    let mut far = std::fs::File::from(master);
    std::thread::spawn(move || {
        let mut buf = [0u8; 4096];
        while let Ok(n) = far.read(&mut buf) {
            if n == 0 {
                break;
            }
            g2.lock()
                .unwrap()
                .push_str(&String::from_utf8_lossy(&buf[..n]));
        }
    });
    let mut d = Daemons::new(&world);
    d.start("gateway");
    d.start("node-1");
    wait_all_seen(&world, &mut d, Duration::from_secs(45));
    let text = wait_for(
        "record 80 and record 81 of node 1 on the serial line",
        Duration::from_secs(30),
        &mut d,
        || {
            // Whole records only: up to the last end mark.
            let t = got.lock().unwrap().clone();
            let t = t[..t.rfind("!!\r\n").map_or(0, |e| e + 4)].to_string();
            // Once its status report is in: parent the gateway (node 0), one hop.
            (t.contains("&&\r\n80011\r\n80020\r\n") && t.contains("\r\n81030\r\n81041\r\n"))
                .then_some(t)
        },
    );
    // Whole records only between the marks: every line is a mark or a 4-digit item.
    let start = text.find("&&\r\n").unwrap();
    let end = text.rfind("!!\r\n").unwrap() + 4;
    for line in text[start..end].split("\r\n").filter(|l| !l.is_empty()) {
        assert!(
            line == "&&"
                || line == "!!"
                || (line.len() > 4 && line[..4].bytes().all(|b| b.is_ascii_digit())),
            "{line:?}"
        );
    }
    // The latest record 81's items in order, the parent being the gateway one hop away.
    let status = &text[text.rfind("&&\r\n81011\r\n").unwrap()..];
    let status = &status[..status.find("!!\r\n").unwrap()];
    let items: Vec<&str> = status
        .split("\r\n")
        .filter(|l| l.len() > 4)
        .map(|l| &l[..4])
        .collect();
    let want: Vec<String> = (8101..=8113).map(|i: u16| i.to_string()).collect();
    assert_eq!(items, want, "{status:?}");
    assert!(status.contains("\r\n81030\r\n81041\r\n"), "{status:?}");
    assert_eq!(d.terminate("gateway"), Some(0), "{}", d.logs());
    drop(slave);
}
