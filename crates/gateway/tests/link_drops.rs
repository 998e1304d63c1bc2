//! Link-level drops in `/metrics`: a running gateway's UDP link on loopback is sent a
//! datagram from a source not in its `peers`, an oversize one and an empty one from its
//! listed peer; `borelink_link_dropped_total{reason}` moves by exactly one for each reason,
//! and each reason is present (at 0) before anything arrives.

mod common;

use std::net::SocketAddr;
use std::time::Duration;

use borelink_link::LinkDrop;
use common::{gateway_config, http, temp_dir};
use tokio::net::UdpSocket;

/// The value of `borelink_link_dropped_total{reason="<reason>"}` in a `/metrics` body.
fn dropped(metrics: &str, reason: LinkDrop) -> Option<u64> {
    let prefix = format!(
        "borelink_link_dropped_total{{reason=\"{}\"}} ",
        reason.as_str()
    );
    metrics
        .lines()
        .find_map(|l| l.strip_prefix(prefix.as_str()))
        .map(|v| v.trim().parse().expect("a counter value"))
}

async fn metrics(addr: SocketAddr) -> String {
    let (code, body) = http(addr, "GET", "/metrics", None).await;
    assert_eq!(code, 200, "{body}");
    body
}

/// Polls `/metrics` (bounded) until `reason` reaches `want`.
async fn wait_dropped(addr: SocketAddr, reason: LinkDrop, want: u64) -> String {
    let deadline = tokio::time::Instant::now() + Duration::from_secs(10);
    loop {
        let m = metrics(addr).await;
        if dropped(&m, reason) == Some(want) {
            return m;
        }
        assert!(
            tokio::time::Instant::now() < deadline,
            "{} did not reach {want}:\n{m}",
            reason.as_str()
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unlisted_oversize_and_empty_datagrams_are_counted_in_metrics() {
    let dir = temp_dir("link-drops");
    let peer = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let stranger = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let (config, _key) = gateway_config(&dir, peer.local_addr().unwrap(), "");
    let gw = borelink_gateway::start(&config).await.unwrap();
    let (http_addr, link) = (gw.http_addr(), gw.link_addr().unwrap());

    let m = metrics(http_addr).await;
    for r in LinkDrop::ALL {
        assert_eq!(dropped(&m, r), Some(0), "{} at start:\n{m}", r.as_str());
    }
    assert!(
        m.contains("# TYPE borelink_link_dropped_total counter"),
        "{m}"
    );

    // From a source not in `peers`: dropped as unlisted, whatever it carries.
    stranger.send_to(b"hello\0", link).await.unwrap();
    wait_dropped(http_addr, LinkDrop::Unlisted, 1).await;

    // From the listed peer: one frame longer than the link's max_frame (no delimiter
    // inside it), then an empty datagram.
    let oversize = vec![0x55u8; borelink_link::DEFAULT_MAX_FRAME + 1];
    peer.send_to(&oversize, link).await.unwrap();
    wait_dropped(http_addr, LinkDrop::Oversize, 1).await;
    peer.send_to(&[], link).await.unwrap();
    let m = wait_dropped(http_addr, LinkDrop::Empty, 1).await;
    // Each datagram moved its own reason only.
    assert_eq!(dropped(&m, LinkDrop::Unlisted), Some(1), "{m}");
    assert_eq!(dropped(&m, LinkDrop::Oversize), Some(1), "{m}");

    gw.shutdown().await.unwrap();
    let _ = std::fs::remove_dir_all(&dir);
}
