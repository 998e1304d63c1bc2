//! `borelink push --wait` across a gateway that goes away: it keeps polling the same push id
//! through a restart (`--reconnect-for`) and exits 6 only when the gateway stays away.
//! The gateway is a scripted HTTP/1.1 stand-in on a loopback port, so the test controls
//! exactly when it is reachable.

mod common;

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{TcpListener, TcpStream};
use std::time::{Duration, Instant};

use common::{run_cli, TempDir};

/// Answer one HTTP request on `listener` with `body` (JSON, `Connection: close`); returns
/// the request line. Gives up after `patience`.
fn answer_one(listener: &TcpListener, body: &str, patience: Duration) -> Option<String> {
    listener.set_nonblocking(true).unwrap();
    let deadline = Instant::now() + patience;
    let stream = loop {
        match listener.accept() {
            Ok((s, _)) => break s,
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                if Instant::now() > deadline {
                    return None;
                }
                std::thread::sleep(Duration::from_millis(10));
            }
            Err(e) => panic!("accept: {e}"),
        }
    };
    stream.set_nonblocking(false).unwrap();
    stream
        .set_read_timeout(Some(Duration::from_secs(5)))
        .unwrap();
    Some(respond(stream, body))
}

fn respond(mut stream: TcpStream, body: &str) -> String {
    let mut reader = BufReader::new(stream.try_clone().unwrap());
    let mut request_line = String::new();
    reader.read_line(&mut request_line).unwrap();
    let mut content_length = 0usize;
    for _ in 0..100 {
        let mut line = String::new();
        if reader.read_line(&mut line).unwrap() == 0 || line == "\r\n" {
            break;
        }
        if let Some(v) = line.to_ascii_lowercase().strip_prefix("content-length:") {
            content_length = v.trim().parse().unwrap_or(0);
        }
    }
    let mut discard = vec![0u8; content_length];
    reader.read_exact(&mut discard).unwrap();
    let reply = format!(
        "HTTP/1.1 200 OK\r\ncontent-type: application/json\r\ncontent-length: {}\r\nconnection: close\r\n\r\n{body}",
        body.len()
    );
    stream.write_all(reply.as_bytes()).unwrap();
    request_line.trim().to_string()
}

/// A listener on a loopback port chosen by the kernel (bound once and kept: no window in
/// which another process can take the port), and that port.
fn listener() -> (TcpListener, u16) {
    let l = TcpListener::bind("127.0.0.1:0").unwrap();
    let port = l.local_addr().unwrap().port();
    (l, port)
}

fn param_file(dir: &TempDir) -> std::path::PathBuf {
    let path = dir.path.join("params.toml");
    std::fs::write(
        &path,
        "format = \"borelink-params/1\"\ntriad = \"accel\"\nm = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]\nb = [0.0, 0.0, 0.0]\n",
    )
    .unwrap();
    path
}

fn push_args(port: u16, reconnect_for: &str, file: &std::path::Path) -> Vec<String> {
    [
        "push",
        "--gateway",
        &format!("http://127.0.0.1:{port}"),
        "--node",
        "3",
        "--sensor",
        "0",
        "--triad",
        "accel",
        "--wait",
        "--timeout",
        "30",
        "--reconnect-for",
        reconnect_for,
        file.to_str().unwrap(),
    ]
    .iter()
    .map(|s| s.to_string())
    .collect()
}

/// The stand-in accepts the push and reports it pending once, then goes away (its answers
/// are the API contract's JSON, `borelink_api::{PushAccepted, PushInfo}`).
fn accept_then_vanish(listener: TcpListener) {
    let post = answer_one(
        &listener,
        r#"{"push_id": 7, "node": 3, "sensor": 0, "triad": "accel", "version": 3, "key_id": "0011223344556677", "state": "pending"}"#,
        Duration::from_secs(20),
    );
    assert!(post.unwrap().starts_with("POST /api/v1/nodes/3/params"));
    let get = answer_one(
        &listener,
        r#"{"id": 7, "node": 3, "sensor": 0, "triad": "accel", "version": 3, "state": "pending", "reason": null, "attempts": 1, "created_ms": 1, "updated_ms": 2, "finished_ms": null}"#,
        Duration::from_secs(20),
    );
    assert!(get.unwrap().starts_with("GET /api/v1/pushes/7"));
    drop(listener);
}

#[test]
fn push_wait_rides_out_a_gateway_restart() {
    let dir = TempDir::new("push-reconnect");
    let file = param_file(&dir);
    let (listener, port) = listener();
    let server = std::thread::spawn(move || {
        accept_then_vanish(listener);
        // Down for two seconds, then back on the same port with the push applied.
        std::thread::sleep(Duration::from_secs(2));
        let listener = TcpListener::bind(("127.0.0.1", port)).unwrap();
        let get = answer_one(
            &listener,
            r#"{"id": 7, "node": 3, "sensor": 0, "triad": "accel", "version": 3, "state": "applied", "reason": null, "attempts": 2, "created_ms": 1, "updated_ms": 2, "finished_ms": 2}"#,
            Duration::from_secs(20),
        );
        assert!(get.unwrap().starts_with("GET /api/v1/pushes/7"));
    });
    let args = push_args(port, "20", &file);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let out = run_cli(&args, &dir.path, Duration::from_secs(40));
    server.join().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(
        out.status.code(),
        Some(0),
        "stdout: {stdout}\nstderr: {stderr}"
    );
    assert!(stderr.contains("retrying"), "{stderr}");
    assert!(stdout.contains("reachable again"), "{stdout}");
    assert!(stdout.contains("push 7: applied"), "{stdout}");
}

#[test]
fn push_wait_gives_up_with_exit_6_when_the_gateway_stays_away() {
    let dir = TempDir::new("push-vanish");
    let file = param_file(&dir);
    let (listener, port) = listener();
    let server = std::thread::spawn(move || accept_then_vanish(listener));
    let args = push_args(port, "1", &file);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let started = Instant::now();
    let out = run_cli(&args, &dir.path, Duration::from_secs(40));
    server.join().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(6), "stderr: {stderr}");
    assert!(stderr.contains("unreachable"), "{stderr}");
    assert!(started.elapsed() < Duration::from_secs(20));
}
