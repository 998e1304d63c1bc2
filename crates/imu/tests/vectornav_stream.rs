//! Integration tests of the VN-100 stream parser: arbitrary chunking of valid lines, random
//! garbage (never panics, bounded memory), garbage interleaved with valid lines, and the async
//! source over a pseudo-terminal pair.

use borelink_imu::vectornav::{format_vnimu, VnParser, MAX_LINE};
use borelink_imu::VnImu;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn msg(i: usize) -> VnImu {
    let x = i as f64;
    VnImu {
        mag_gauss: [0.01 * x, -0.2, 0.3],
        accel: [0.001 * x, -0.5, 9.8],
        gyro_deg_s: [0.1, -x * 0.01, 2.0],
        temp_c: 20.0 + 0.1 * x,
        pressure_kpa: 100.0,
    }
}

/// The line format has 3 decimals for accel.
fn close(a: [f64; 3], b: [f64; 3]) {
    for i in 0..3 {
        assert!((a[i] - b[i]).abs() < 1e-9, "{a:?} vs {b:?}");
    }
}

#[test]
fn valid_stream_survives_any_chunking() {
    let stream: String = (0..50).map(|i| format_vnimu(&msg(i))).collect();
    let bytes = stream.as_bytes();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for _ in 0..200 {
        let mut p = VnParser::new();
        let mut out = Vec::new();
        let mut at = 0;
        while at < bytes.len() {
            let n = rng.gen_range(1..=40).min(bytes.len() - at);
            p.feed(&bytes[at..at + n], &mut out);
            at += n;
        }
        assert_eq!(out.len(), 50);
        for (i, r) in out.iter().enumerate() {
            let m = r.as_ref().unwrap();
            close(m.accel, msg(i).accel);
        }
        assert_eq!(p.stats().errors, 0);
    }
}

#[test]
fn random_bytes_never_panic() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let alphabet = b"$VNIMU,*0123456789ABCDEF+-.\r\n";
    for round in 0..300 {
        let mut p = VnParser::new();
        let mut out = Vec::new();
        let len = rng.gen_range(0..4000);
        let bytes: Vec<u8> = (0..len)
            .map(|_| {
                if round % 2 == 0 {
                    rng.gen()
                } else {
                    alphabet[rng.gen_range(0..alphabet.len())]
                }
            })
            .collect();
        for chunk in bytes.chunks(rng.gen_range(1..64)) {
            p.feed(chunk, &mut out);
        }
        // After any garbage, a good line after a line end is parsed.
        let good = format_vnimu(&msg(1));
        out.clear();
        p.feed(format!("\r\n{good}").as_bytes(), &mut out);
        assert!(matches!(out.last(), Some(Ok(_))), "round {round}: {out:?}");
    }
}

#[test]
fn garbage_between_lines_is_reported_and_skipped() {
    let mut s = String::new();
    s.push_str("noise before\r\n");
    s.push_str(&format_vnimu(&msg(0)));
    s.push_str("$VNIMU,1,2,3"); // cut by the next '$'
    s.push_str(&format_vnimu(&msg(1)));
    let mut corrupt = format_vnimu(&msg(2)).into_bytes();
    corrupt[10] ^= 0x01; // flips a digit: checksum mismatch
    s.push_str(core::str::from_utf8(&corrupt).unwrap());
    s.push_str(&"x".repeat(MAX_LINE * 2));
    s.push('$');
    s.push_str(&"9".repeat(MAX_LINE + 10));
    s.push_str(&format_vnimu(&msg(3)));
    let mut p = VnParser::new();
    let mut out = Vec::new();
    p.feed(s.as_bytes(), &mut out);
    let oks: Vec<_> = out.iter().filter_map(|r| r.as_ref().ok()).collect();
    assert_eq!(oks.len(), 3);
    close(oks[2].accel, msg(3).accel);
    let st = p.stats();
    assert_eq!(st.parsed, 3);
    assert_eq!(st.errors, 3); // truncated, checksum, too long
    assert_eq!(st.checksum_errors, 1);
    assert!(st.garbage_bytes >= MAX_LINE as u64 * 2);
}

#[cfg(feature = "serial")]
#[tokio::test]
async fn async_source_over_pty_pair() {
    use borelink_imu::source::VectornavSource;
    use std::time::Duration;
    use tokio::io::AsyncWriteExt;

    let (mut dev, host) = tokio_serial::SerialStream::pair().expect("a pseudo-terminal pair");
    let mut src = VectornavSource::new(host);
    let (done_tx, done_rx) = tokio::sync::oneshot::channel::<()>();
    let writer = tokio::spawn(async move {
        for i in 0..20 {
            dev.write_all(format_vnimu(&msg(i)).as_bytes())
                .await
                .unwrap();
            if i == 5 {
                dev.write_all(b"$VNIMU,garbage*00\r\n").await.unwrap();
            }
        }
        dev.flush().await.unwrap();
        // Keep the device end open until the reader is done (or gone).
        let _ = done_rx.await;
    });
    let got = tokio::time::timeout(Duration::from_secs(5), async {
        let mut v = Vec::new();
        while v.len() < 20 {
            v.push(src.next_sample().await.unwrap());
        }
        v
    })
    .await
    .expect("samples within 5 s");
    for (i, s) in got.iter().enumerate() {
        close(s.accel, msg(i).accel);
        assert!((s.gyro[1] - msg(i).gyro_deg_s[1]).abs() < 1e-4);
    }
    assert_eq!(src.stats().errors, 1);
    let _ = done_tx.send(());
    writer.await.unwrap();
}

#[cfg(feature = "serial")]
#[tokio::test]
async fn missing_port_is_an_open_error() {
    use borelink_imu::config::VectornavConfig;
    use borelink_imu::source::{SourceError, VectornavSource};
    let cfg = VectornavConfig {
        port: "/nonexistent/borelink-vn100".into(),
        baud: 115_200,
    };
    assert!(matches!(
        VectornavSource::open(&cfg),
        Err(SourceError::Open { .. })
    ));
}

#[cfg(feature = "serial")]
#[tokio::test]
async fn open_a_pty_slave_path() {
    use borelink_imu::config::VectornavConfig;
    use borelink_imu::source::VectornavSource;
    use std::time::Duration;
    use tokio::io::AsyncWriteExt;
    use tokio_serial::SerialPort;

    // The device writes on the master; the source opens the slave (kept open here) by path.
    let (mut dev, slave) = tokio_serial::SerialStream::pair().expect("a pseudo-terminal pair");
    let cfg = VectornavConfig {
        port: slave.name().expect("the slave's path"),
        baud: 115_200,
    };
    let mut src = VectornavSource::open(&cfg).unwrap();
    for i in 0..10 {
        dev.write_all(format_vnimu(&msg(i)).as_bytes())
            .await
            .unwrap();
    }
    dev.flush().await.unwrap();
    for i in 0..10 {
        let s = tokio::time::timeout(Duration::from_secs(5), src.next_sample())
            .await
            .expect("sample within 5 s")
            .unwrap();
        close(s.accel, msg(i).accel);
    }
    drop(slave);
}
