//! WITS level 0 output of a running gateway (`[wits]` on port 0): a client connected to the
//! address the gateway reports receives `&&`/`!!` framed records with the latest sample of
//! each stream under the documented item numbers (docs/integration.md, "WITS level 0").

mod common;

use std::io::Read;
use std::time::{Duration, Instant};

use common::{gateway_config, temp_dir};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_wits_client_receives_the_latest_reading_of_each_stream() {
    let dir = temp_dir("wits");
    let node = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let (config, _key) = gateway_config(
        &dir,
        node.local_addr().unwrap(),
        "\n[wits]\nbind = \"127.0.0.1:0\"\ninterval_s = 0.05",
    );
    let gw = borelink_gateway::start(&config).await.unwrap();
    let addr = gw.wits_addr().expect("[wits] configured");
    // Two streams' samples, as the store writes them (written here directly).
    {
        let c = rusqlite::Connection::open(&config.db).unwrap();
        c.busy_timeout(Duration::from_secs(5)).unwrap();
        for (origin, seq, az) in [(1, 7, 9.5), (2, 3, 9.7), (1, 8, 9.80665)] {
            c.execute(
                "INSERT INTO samples (origin, sensor, boot_epoch, seq, node_time_ms, gateway_time_ms, kind, \
                 ax, ay, az, gx, gy, gz, temp_c, accel_params_version, gyro_params_version) \
                 VALUES (?1, 0, 4, ?2, 0, 0, 'corrected', 0.1, -0.2, ?3, 0.001, 0.0, 0.0, 31.25, 1, 0)",
                rusqlite::params![origin, seq, az],
            )
            .unwrap();
        }
    }
    // Node 1's latest sample (seq 8) and node 2's, under the documented items.
    const NODE1: &str = "&&\r\n80011\r\n80020\r\n80038\r\n80040.10000\r\n8005-0.20000\r\n\
        80069.80665\r\n80070.00100\r\n80080.00000\r\n80090.00000\r\n801031.25\r\n80111\r\n\
        80124\r\n!!\r\n";
    const NODE2: &str = "&&\r\n80012\r\n80020\r\n80033\r\n";
    let text = tokio::task::spawn_blocking(move || {
        let mut s = std::net::TcpStream::connect(addr).unwrap();
        s.set_read_timeout(Some(Duration::from_millis(200)))
            .unwrap();
        let deadline = Instant::now() + Duration::from_secs(20);
        let mut got = String::new();
        let mut buf = [0u8; 4096];
        // Bounded polling until both records arrived (earlier ticks may show fewer rows).
        while Instant::now() < deadline && !(got.contains(NODE1) && got.contains(NODE2)) {
            if let Ok(n) = s.read(&mut buf) {
                assert!(n > 0, "the server closed the connection");
                got.push_str(std::str::from_utf8(&buf[..n]).unwrap());
            }
        }
        got
    })
    .await
    .unwrap();
    assert!(text.contains(NODE1) && text.contains(NODE2), "{text:?}");
    // Every line is a frame mark or a 4-digit item and its value.
    for line in text.split("\r\n").filter(|l| !l.is_empty()) {
        assert!(
            line == "&&"
                || line == "!!"
                || (line.len() > 4 && line[..4].bytes().all(|b| b.is_ascii_digit())),
            "{line:?}"
        );
    }
    gw.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_serial_line_that_cannot_be_opened_fails_the_start_naming_it() {
    let dir = temp_dir("wits-serial-missing");
    let node = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let missing = dir.join("no-such-tty");
    let (config, _key) = gateway_config(
        &dir,
        node.local_addr().unwrap(),
        &format!("\n[wits]\nserial = {:?}\n", missing.display().to_string()),
    );
    let e = match borelink_gateway::start(&config).await {
        Ok(_) => panic!("started with a missing serial device"),
        Err(e) => e.to_string(),
    };
    assert!(e.contains("no-such-tty") && e.contains("[wits]"), "{e}");
}
