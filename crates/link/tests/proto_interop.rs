//! The link carries the wire format's frames unchanged: `borelink_proto::encode_frame`
//! output goes through UDP and through a pty pair and decodes on the other side; the largest
//! legal frame fits the default bound; a corrupted copy is caught by the frame's CRC.

use std::time::Duration;

use borelink_link::{Impairment, Link, UdpConfig, DEFAULT_MAX_FRAME};
use borelink_proto::{
    decode_datagram, encode_frame, Beacon, Frame, Message, MAX_FRAME_LEN, PROTOCOL_VERSION,
};
use tokio::time::timeout;

const WAIT: Duration = Duration::from_secs(5);

fn beacon(seq: u16) -> Frame {
    Frame {
        version: PROTOCOL_VERSION,
        sender: 3,
        receiver: None,
        link_seq: 0,
        message: Message::Beacon(Beacon {
            rank: 48,
            hops: 3,
            parent: Some(2),
            seq,
            boot_epoch: 5,
            route_seq: 0,
        }),
    }
}

async fn udp_pair(imp: Impairment) -> (Link, Link) {
    let any = "127.0.0.1:0".parse().unwrap();
    let mut c = UdpConfig::new(any, vec![]);
    c.impairment = imp;
    let mut a = Link::udp(&c).await.unwrap();
    let mut b = Link::udp(&UdpConfig::new(any, vec![])).await.unwrap();
    let (aa, ba) = (a.local_addr().unwrap(), b.local_addr().unwrap());
    a.set_peers(vec![ba]).unwrap();
    b.set_peers(vec![aa]).unwrap();
    (a, b)
}

#[test]
fn default_bound_is_the_wire_formats_largest_frame() {
    assert_eq!(DEFAULT_MAX_FRAME, MAX_FRAME_LEN);
}

#[tokio::test]
async fn proto_frames_over_udp() {
    let (a, mut b) = udp_pair(Impairment::default()).await;
    for seq in 0..50 {
        a.send(&encode_frame(&beacon(seq)).unwrap()).await.unwrap();
        let got = timeout(WAIT, b.recv()).await.unwrap().unwrap();
        assert_eq!(decode_datagram(&got).unwrap(), beacon(seq));
    }
    // The largest legal frame length passes the default bound.
    a.send(&vec![1u8; MAX_FRAME_LEN]).await.unwrap();
    assert_eq!(
        timeout(WAIT, b.recv()).await.unwrap().unwrap().len(),
        MAX_FRAME_LEN
    );
}

#[tokio::test]
async fn corrupted_copies_fail_the_crc() {
    let imp = Impairment {
        corrupt: 1.0,
        seed: 2,
        ..Default::default()
    };
    let (a, mut b) = udp_pair(imp).await;
    for seq in 0..100 {
        a.send(&encode_frame(&beacon(seq)).unwrap()).await.unwrap();
        let got = timeout(WAIT, b.recv()).await.unwrap().unwrap();
        assert!(
            decode_datagram(&got).is_err(),
            "one flipped bit went unnoticed"
        );
    }
}

#[tokio::test]
async fn proto_frames_over_a_pty_pair() {
    let (x, y) = tokio_serial::SerialStream::pair().expect("a pseudo-terminal pair");
    let a = Link::from_stream(x, DEFAULT_MAX_FRAME, &Impairment::default()).unwrap();
    let mut b = Link::from_stream(y, DEFAULT_MAX_FRAME, &Impairment::default()).unwrap();
    let s = a.sender();
    let tx = tokio::spawn(async move {
        for seq in 0..100 {
            s.send(&encode_frame(&beacon(seq)).unwrap()).await.unwrap();
        }
    });
    for seq in 0..100 {
        let got = timeout(WAIT, b.recv()).await.unwrap().unwrap();
        assert_eq!(decode_datagram(&got).unwrap(), beacon(seq));
    }
    tx.await.unwrap();
}
