//! The API server's bounds on a running gateway: a client that never finishes its headers is
//! cut off after `[http] header_timeout_s`, a connection over `max_connections` is closed at
//! once and counted in `/metrics`, and the `Host` check uses the port the listener really got.

mod common;

use std::net::SocketAddr;
use std::time::{Duration, Instant};

use borelink_gateway::GatewayFileConfig;
use common::{gateway_config, http, temp_dir};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;

/// Reads until the server closes `s` (bounded): how long that took.
async fn closed_after(s: &mut TcpStream, bound: Duration) -> Duration {
    let t0 = Instant::now();
    let mut buf = [0u8; 1024];
    loop {
        match tokio::time::timeout(bound, s.read(&mut buf)).await {
            Ok(Ok(0)) | Ok(Err(_)) => return t0.elapsed(),
            Ok(Ok(_)) => {} // an error answer (408) may come before the close
            Err(_) => panic!("the server kept the connection open for {bound:?}"),
        }
    }
}

fn config(dir: &std::path::Path) -> GatewayFileConfig {
    let (mut c, _) = gateway_config(dir, "127.0.0.1:9".parse().unwrap(), "");
    c.http.header_timeout_s = Some(0.5);
    c.http.max_connections = Some(2);
    c
}

/// A connection that sent one whole request and read its answer: accepted, and holding a
/// slot (HTTP/1.1 keep-alive) until the server closes it.
async fn kept_alive(addr: SocketAddr) -> TcpStream {
    let mut s = TcpStream::connect(addr).await.unwrap();
    let req = format!("GET /api/v1/nodes HTTP/1.1\r\nHost: {addr}\r\n\r\n");
    s.write_all(req.as_bytes()).await.unwrap();
    let mut buf = vec![0u8; 4096];
    let n = tokio::time::timeout(Duration::from_secs(5), s.read(&mut buf))
        .await
        .unwrap()
        .unwrap();
    assert!(
        buf[..n].starts_with(b"HTTP/1.1 200"),
        "{:?}",
        String::from_utf8_lossy(&buf[..n])
    );
    s
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn slow_headers_are_cut_off_and_connections_over_the_limit_are_refused() {
    let dir = temp_dir("http-limits");
    let cfg = config(&dir);
    let gw = borelink_gateway::start(&cfg).await.unwrap();
    let addr = gw.http_addr();
    // The Host check knows the real port: an ordinary request works.
    let (code, body) = http(addr, "GET", "/api/v1/nodes", None).await;
    assert_eq!(code, 200, "{body}");

    // Headers never finished: cut off after about the header timeout.
    let mut slow = TcpStream::connect(addr).await.unwrap();
    slow.write_all(b"GET /api/v1/nodes HTTP/1.1\r\nHost: ")
        .await
        .unwrap();
    let took = closed_after(&mut slow, Duration::from_secs(10)).await;
    assert!(
        took >= Duration::from_millis(400),
        "closed too early: {took:?}"
    );

    // Two kept-alive connections fill the limit; a third is closed at once.
    let mut a = kept_alive(addr).await;
    let mut b = kept_alive(addr).await;
    let mut c = TcpStream::connect(addr).await.unwrap();
    let took = closed_after(&mut c, Duration::from_secs(10)).await;
    assert!(
        took < Duration::from_millis(400),
        "the connection over the limit was not closed at once: {took:?}"
    );
    // The idle two are cut off by the header timeout too, and the slots come back.
    closed_after(&mut a, Duration::from_secs(10)).await;
    closed_after(&mut b, Duration::from_secs(10)).await;
    let deadline = Instant::now() + Duration::from_secs(10);
    let metrics = loop {
        let (code, m) = http(addr, "GET", "/metrics", None).await;
        if code == 200 && m.contains("borelink_http_connections_refused_total 1") {
            break m;
        }
        assert!(
            Instant::now() < deadline,
            "refused connection not counted:\n{m}"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    };
    assert!(metrics.contains("borelink_http_connection_errors_total"));
    gw.shutdown().await.unwrap();
}
