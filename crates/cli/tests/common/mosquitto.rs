//! A real MQTT broker for the tests: Debian's `mosquitto` started on a loopback port of its
//! own, with persistence in the test's directory (so a broker stopped with SIGTERM and
//! started again keeps its sessions and queued messages, as a production broker does), and
//! a subscriber (rumqttc) that collects the gateway's Sparkplug messages.
//!
//! The port: the broker is an external daemon that cannot be handed a bound socket, so the
//! test binds port 0, reads the port and releases it before mosquitto binds it (the one
//! find-then-bind in the tests; the broker's restarts reuse the same port so clients can
//! reconnect). The test needs mosquitto: without it, it fails (`.ci/run` installs it).

use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use borelink_gateway::mqtt::sparkplug::{DataSetValueKind, Metric, MetricValue, Payload};

/// The mosquitto binary, or a failing test that says how to get it.
pub fn mosquitto_bin() -> PathBuf {
    for p in [
        "/usr/sbin/mosquitto",
        "/usr/bin/mosquitto",
        "/usr/local/sbin/mosquitto",
    ] {
        if Path::new(p).exists() {
            return PathBuf::from(p);
        }
    }
    let in_path = Command::new("mosquitto")
        .arg("-h")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok();
    assert!(
        in_path,
        "this test needs the mosquitto broker (apt-get install -y mosquitto; .ci/run does){}",
        if std::env::var_os("CI").is_some() {
            " and CI is set"
        } else {
            ""
        }
    );
    PathBuf::from("mosquitto")
}

/// A mosquitto process the test can stop and start again on the same port.
pub struct Broker {
    pub port: u16,
    /// The TLS listener's port ([`Broker::start_tls`]).
    pub tls_port: Option<u16>,
    dir: PathBuf,
    bin: PathBuf,
    child: Option<Child>,
    starts: u32,
}

impl Broker {
    /// Writes its config under `dir` and starts it.
    pub fn start(dir: &Path) -> Broker {
        Broker::start_with(dir, None)
    }

    /// A broker with a TLS listener too (on [`Broker::tls_port`]) whose certificate, for
    /// `127.0.0.1`, is signed by a CA made here with `openssl`; returns the CA's PEM file.
    /// The plain listener stays for the test's subscriber.
    pub fn start_tls(dir: &Path) -> (Broker, PathBuf) {
        let certs = dir.join("tls");
        std::fs::create_dir_all(&certs).unwrap();
        let openssl = |args: &[&str]| {
            let out = Command::new("openssl")
                .args(args)
                .current_dir(&certs)
                .output();
            let out = out.unwrap_or_else(|e| {
                panic!(
                    "this test needs the openssl command ({e}; .ci/run installs it){}",
                    if std::env::var_os("CI").is_some() {
                        " and CI is set"
                    } else {
                        ""
                    }
                )
            });
            assert!(
                out.status.success(),
                "openssl {args:?}: {}",
                String::from_utf8_lossy(&out.stderr)
            );
        };
        openssl(&[
            "req",
            "-x509",
            "-newkey",
            "rsa:2048",
            "-nodes",
            "-keyout",
            "ca.key",
            "-out",
            "ca.pem",
            "-days",
            "2",
            "-subj",
            "/CN=borelink test CA",
        ]);
        openssl(&[
            "req",
            "-newkey",
            "rsa:2048",
            "-nodes",
            "-keyout",
            "server.key",
            "-out",
            "server.csr",
            "-subj",
            "/CN=127.0.0.1",
        ]);
        std::fs::write(
            certs.join("ext.cnf"),
            "subjectAltName = IP:127.0.0.1\nbasicConstraints = CA:FALSE\n\
             keyUsage = digitalSignature, keyEncipherment\nextendedKeyUsage = serverAuth\n",
        )
        .unwrap();
        openssl(&[
            "x509",
            "-req",
            "-in",
            "server.csr",
            "-CA",
            "ca.pem",
            "-CAkey",
            "ca.key",
            "-CAcreateserial",
            "-out",
            "server.pem",
            "-days",
            "2",
            "-extfile",
            "ext.cnf",
        ]);
        let tls_port = {
            let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
            l.local_addr().unwrap().port()
        };
        let listener = format!(
            "listener {tls_port} 127.0.0.1\ncafile {0}/ca.pem\ncertfile {0}/server.pem\n\
             keyfile {0}/server.key\n",
            certs.display()
        );
        let mut b = Broker::start_with(dir, Some(&listener));
        b.tls_port = Some(tls_port);
        (b, certs.join("ca.pem"))
    }

    fn start_with(dir: &Path, extra_listener: Option<&str>) -> Broker {
        let bin = mosquitto_bin();
        let port = {
            let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
            l.local_addr().unwrap().port()
        };
        let dir = dir.join("mosquitto");
        std::fs::create_dir_all(&dir).unwrap();
        // Run as root, mosquitto would drop to the `mosquitto` user and could not write its
        // persistence file in the test's directory: it stays who started it.
        // SAFETY: plain syscall without arguments.
        let user = if unsafe { libc::geteuid() } == 0 {
            "user root\n"
        } else {
            ""
        };
        std::fs::write(
            dir.join("mosquitto.conf"),
            format!(
                "{user}{}listener {port} 127.0.0.1\nallow_anonymous true\npersistence true\n\
                 persistence_location {}/\nmax_queued_messages 0\nmax_inflight_messages 0\n\
                 log_dest stderr\nlog_type error\nlog_type warning\nlog_type notice\n",
                extra_listener.unwrap_or(""),
                dir.display()
            ),
        )
        .unwrap();
        let mut b = Broker {
            port,
            tls_port: None,
            dir,
            bin,
            child: None,
            starts: 0,
        };
        b.restart();
        b
    }

    pub fn url(&self) -> String {
        format!("mqtt://127.0.0.1:{}", self.port)
    }

    /// Starts the (stopped) broker again and waits until it accepts connections.
    pub fn restart(&mut self) {
        assert!(self.child.is_none(), "broker already running");
        self.starts += 1;
        let log = std::fs::File::options()
            .create(true)
            .append(true)
            .open(self.dir.join("mosquitto.log"))
            .unwrap();
        let child = Command::new(&self.bin)
            .arg("-c")
            .arg(self.dir.join("mosquitto.conf"))
            .stdin(Stdio::null())
            .stdout(log.try_clone().unwrap())
            .stderr(log)
            .spawn()
            .expect("start mosquitto");
        self.child = Some(child);
        let deadline = Instant::now() + Duration::from_secs(20);
        let addr = std::net::SocketAddr::from(([127, 0, 0, 1], self.port));
        loop {
            if TcpStream::connect_timeout(&addr, Duration::from_millis(200)).is_ok() {
                return;
            }
            if let Some(st) = self.child.as_mut().unwrap().try_wait().unwrap() {
                panic!("mosquitto exited ({st}): {}", self.log());
            }
            assert!(
                Instant::now() < deadline,
                "mosquitto did not listen: {}",
                self.log()
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// SIGTERM (mosquitto writes its persistence file) and reaped.
    pub fn stop(&mut self) {
        let mut c = self.child.take().expect("broker running");
        // SAFETY: plain syscall on the pid of an unreaped child the test owns.
        unsafe {
            libc::kill(c.id() as i32, libc::SIGTERM);
        }
        let deadline = Instant::now() + Duration::from_secs(10);
        while c.try_wait().unwrap().is_none() {
            if Instant::now() > deadline {
                let _ = c.kill();
                break;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = c.wait();
    }

    /// SIGKILL: no shutdown, no persistence written (what it had acknowledged and not yet
    /// delivered or saved is the broker's loss, see `docs/integration.md`).
    pub fn kill9(&mut self) {
        let mut c = self.child.take().expect("broker running");
        c.kill().unwrap();
        c.wait().unwrap();
    }

    pub fn log(&self) -> String {
        std::fs::read_to_string(self.dir.join("mosquitto.log")).unwrap_or_default()
    }
}

impl Drop for Broker {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// One decoded samples `DDATA`.
#[derive(Clone, Debug)]
pub struct Batch {
    pub topic: String,
    pub origin: u64,
    pub sensor: u64,
    pub boot_epoch: u64,
    pub first_seq: u64,
    pub count: u64,
    /// The `seq` column of its data set.
    pub seqs: Vec<u64>,
}

/// What the subscriber saw.
#[derive(Debug, Default)]
pub struct Seen {
    pub batches: Vec<Batch>,
    /// Every topic received, in order (births, deaths, data).
    pub topics: Vec<String>,
    pub connects: u32,
    pub bad_payloads: u32,
    /// The first samples `DDATA` messages as received (topic, payload), for other decoders.
    pub raw: Vec<(String, Vec<u8>)>,
    /// The first record `DDATA` messages as received.
    pub raw_records: Vec<(String, Vec<u8>)>,
    /// Record `DDATA` messages (node status, pushes, calibration results), decoded.
    pub records: Vec<(String, Payload)>,
    /// Each device's `DBIRTH` metric declarations (name, datatype), the latest per topic's
    /// device.
    pub births: std::collections::BTreeMap<String, Vec<(String, u32)>>,
    /// `DDATA` metrics not declared by the device's last `DBIRTH` (Sparkplug says none).
    pub undeclared: Vec<String>,
}

/// A `DDATA` of a record: its folder (`status`, `push`, `calibration`).
pub fn record_kind(p: &Payload) -> Option<&'static str> {
    ["status", "push", "calibration"].into_iter().find(|k| {
        let folder = format!("{k}/");
        p.metrics
            .iter()
            .any(|m| m.name.as_deref().is_some_and(|n| n.starts_with(&folder)))
    })
}

/// A record's metric as an unsigned integer.
pub fn record_u64(p: &Payload, name: &str) -> Option<u64> {
    p.metric(name).and_then(Metric::as_u64)
}

/// A record's metric as a string.
pub fn record_str(p: &Payload, name: &str) -> Option<String> {
    match p.metric(name).and_then(|m| m.value.as_ref()) {
        Some(MetricValue::StringValue(s)) => Some(s.clone()),
        _ => None,
    }
}

fn declarations(p: &Payload) -> Vec<(String, u32)> {
    p.metrics
        .iter()
        .filter_map(|m| Some((m.name.clone()?, m.datatype?)))
        .collect()
}

fn metric_u64(p: &Payload, name: &str) -> Option<u64> {
    p.metric(name).and_then(Metric::as_u64)
}

/// Decodes a `DDATA` of samples.
pub fn decode_batch(topic: &str, bytes: &[u8]) -> Option<Batch> {
    let p = Payload::from_bytes(bytes).ok()?;
    let seqs = match p.metric("samples").and_then(|m| m.value.as_ref()) {
        Some(MetricValue::DatasetValue(ds)) => ds
            .rows
            .iter()
            .map(
                |r| match r.elements.first().and_then(|e| e.value.as_ref()) {
                    Some(DataSetValueKind::LongValue(v)) => Some(*v),
                    _ => None,
                },
            )
            .collect::<Option<Vec<u64>>>()?,
        _ => return None,
    };
    Some(Batch {
        topic: topic.to_string(),
        origin: metric_u64(&p, "origin")?,
        sensor: metric_u64(&p, "sensor")?,
        boot_epoch: metric_u64(&p, "boot_epoch")?,
        first_seq: metric_u64(&p, "first_seq")?,
        count: metric_u64(&p, "count")?,
        seqs,
    })
}

/// A persistent-session subscriber to `spBv1.0/#` (QoS 1) on its own thread; it reconnects
/// by itself while the broker is down (bounded by the test's lifetime: it stops when
/// dropped).
pub struct Subscriber {
    pub seen: Arc<Mutex<Seen>>,
    stop: Arc<std::sync::atomic::AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Subscriber {
    pub fn start(port: u16, client_id: &str) -> Subscriber {
        use rumqttc::{Client, Event, Incoming, MqttOptions, QoS};
        let mut o = MqttOptions::new(client_id, "127.0.0.1", port);
        o.set_clean_session(false)
            .set_keep_alive(Duration::from_secs(5))
            .set_max_packet_size(16 << 20, 16 << 20);
        let (client, mut conn) = Client::new(o, 64);
        let seen = Arc::new(Mutex::new(Seen::default()));
        let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let (s2, stop2) = (seen.clone(), stop.clone());
        let thread = std::thread::spawn(move || {
            while !stop2.load(std::sync::atomic::Ordering::Relaxed) {
                match conn.recv_timeout(Duration::from_millis(200)) {
                    Ok(Ok(Event::Incoming(Incoming::ConnAck(a)))) => {
                        s2.lock().unwrap().connects += 1;
                        if !a.session_present {
                            let _ = client.try_subscribe("spBv1.0/#", QoS::AtLeastOnce);
                        }
                    }
                    Ok(Ok(Event::Incoming(Incoming::Publish(p)))) => {
                        let mut s = s2.lock().unwrap();
                        s.topics.push(p.topic.clone());
                        let device = p.topic.rsplit('/').next().unwrap_or("").to_string();
                        let edge_device = p.topic.splitn(4, '/').nth(3).unwrap_or("").to_string();
                        let decoded = Payload::from_bytes(&p.payload).ok();
                        if p.topic.contains("/DBIRTH/") {
                            match &decoded {
                                Some(d) => {
                                    s.births.insert(edge_device.clone(), declarations(d));
                                }
                                None => s.bad_payloads += 1,
                            }
                        }
                        if p.topic.contains("/DDATA/") {
                            if let Some(d) = &decoded {
                                let born = s.births.get(&edge_device).cloned().unwrap_or_default();
                                for m in declarations(d) {
                                    if !born.contains(&m) {
                                        s.undeclared.push(format!("{device}: {}", m.0));
                                    }
                                }
                            }
                            match decode_batch(&p.topic, &p.payload) {
                                Some(b) => {
                                    if s.raw.len() < 16 {
                                        s.raw.push((p.topic.clone(), p.payload.to_vec()));
                                    }
                                    s.batches.push(b)
                                }
                                None => match decoded.filter(|d| record_kind(d).is_some()) {
                                    Some(d) => {
                                        if s.raw_records.len() < 16 {
                                            s.raw_records
                                                .push((p.topic.clone(), p.payload.to_vec()));
                                        }
                                        s.records.push((p.topic.clone(), d))
                                    }
                                    None => s.bad_payloads += 1,
                                },
                            }
                        }
                    }
                    Ok(Ok(_)) => {}
                    Ok(Err(_)) => std::thread::sleep(Duration::from_millis(100)),
                    Err(_) => {}
                }
            }
        });
        Subscriber {
            seen,
            stop,
            thread: Some(thread),
        }
    }

    /// Distinct samples received per stream `(origin, sensor, boot_epoch)` for an edge node
    /// (topics `.../DDATA/<edge>/...`), in first-seen order.
    pub fn streams(&self, edge: &str) -> std::collections::BTreeMap<(u64, u64, u64), Vec<u64>> {
        let s = self.seen.lock().unwrap();
        let mut seen = std::collections::BTreeSet::new();
        let mut out: std::collections::BTreeMap<_, Vec<u64>> = Default::default();
        let tag = format!("/DDATA/{edge}/");
        for b in s.batches.iter().filter(|b| b.topic.contains(&tag)) {
            let k = (b.origin, b.sensor, b.boot_epoch);
            for &q in &b.seqs {
                if seen.insert((k, q)) {
                    out.entry(k).or_default().push(q);
                }
            }
        }
        out
    }

    /// Samples received for `edge` in total, duplicates included.
    pub fn received(&self, edge: &str) -> u64 {
        let tag = format!("/DDATA/{edge}/");
        let s = self.seen.lock().unwrap();
        s.batches
            .iter()
            .filter(|b| b.topic.contains(&tag))
            .map(|b| b.seqs.len() as u64)
            .sum()
    }
}

impl Drop for Subscriber {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}
