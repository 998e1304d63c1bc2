//! Calibration service unit tests: rig strings, the tcp rig driver against loopback fake
//! controllers, batch conversion and the sample tap.

use std::time::Duration;

use borelink_proto::{QuantSample, SampleBatch, SampleKind, Samples, Triad};
use tokio::io::{AsyncBufReadExt, AsyncWriteExt, BufReader};
use tokio::net::TcpListener;

use super::rig::{drive_tcp, Rig, TcpTimeouts};
use borelink_capture::{Instant, MeasuredClock};

use super::samples::{capture_samples, params_version, sample_node_time, tap};

#[test]
fn rig_strings_parse_once_and_print_as_given() {
    assert_eq!("prompt".parse::<Rig>(), Ok(Rig::Prompt));
    assert_eq!(Rig::Prompt.as_str(), "prompt");
    let r: Rig = "tcp://127.0.0.1:7901".parse().unwrap();
    assert_eq!(
        r,
        Rig::Tcp {
            text: "tcp://127.0.0.1:7901".into(),
            host: "127.0.0.1".into(),
            port: 7901
        }
    );
    assert_eq!(r.as_str(), "tcp://127.0.0.1:7901");
    let r: Rig = "tcp://[::1]:80".parse().unwrap();
    assert!(matches!(r, Rig::Tcp { ref host, port: 80, .. } if host == "::1"));
    let r: Rig = "tcp://rig.lab:9000".parse().unwrap();
    assert!(matches!(r, Rig::Tcp { ref host, .. } if host == "rig.lab"));
    for bad in [
        "",
        "Prompt",
        "tcp://",
        "tcp://host",
        "tcp://:80",
        "tcp://h:0",
        "tcp://h:70000",
        "tcp://h:x",
        "tcp://a b:1",
        "tcp://[::1:1",
        "udp://h:1",
        "tcp://h/x:1",
    ] {
        let e = bad.parse::<Rig>().unwrap_err().to_string();
        assert!(e.contains("expected \"prompt\""), "{bad}: {e}");
    }
}

/// How a fake rig controller answers.
#[derive(Clone, Copy)]
enum Fake {
    /// `ok` to everything.
    Ok,
    /// `err no such sensor` to lines starting with `pose`.
    ErrOnPose,
    /// Never answers.
    Silent,
    /// Closes the first connection after reading a line; then `ok`.
    DropFirst,
}

/// A loopback rig controller; its address and the lines it received.
async fn fake_controller(
    behaviour: Fake,
) -> (
    std::net::SocketAddr,
    tokio::sync::mpsc::UnboundedReceiver<String>,
) {
    let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let (tx, rx) = tokio::sync::mpsc::unbounded_channel();
    tokio::spawn(async move {
        for conn in 0..4 {
            let Ok((s, _)) = listener.accept().await else {
                return;
            };
            let tx = tx.clone();
            tokio::spawn(async move {
                let (rd, mut wr) = s.into_split();
                let mut lines = BufReader::new(rd).lines();
                while let Ok(Some(line)) = lines.next_line().await {
                    let _ = tx.send(line.clone());
                    let reply = match behaviour {
                        Fake::Ok => "ok".to_string(),
                        Fake::ErrOnPose if line.starts_with("pose") => {
                            "err no such sensor".to_string()
                        }
                        Fake::ErrOnPose => "ok {\"x\":1}".to_string(),
                        Fake::Silent => {
                            tokio::time::sleep(Duration::from_secs(30)).await;
                            return;
                        }
                        Fake::DropFirst if conn == 0 => return,
                        Fake::DropFirst => "ok".to_string(),
                    };
                    if wr.write_all(format!("{reply}\n").as_bytes()).await.is_err() {
                        return;
                    }
                }
            });
        }
    });
    (addr, rx)
}

fn lines() -> Vec<String> {
    vec!["still 0".into(), "pose 0 90 0 0".into()]
}

fn fast() -> TcpTimeouts {
    TcpTimeouts {
        connect: Duration::from_secs(2),
        reply: Duration::from_millis(300),
    }
}

fn received(rx: &mut tokio::sync::mpsc::UnboundedReceiver<String>) -> Vec<String> {
    let mut out = Vec::new();
    while let Ok(l) = rx.try_recv() {
        out.push(l);
    }
    out
}

#[tokio::test]
async fn tcp_rig_sends_every_line_and_waits_for_ok() {
    let (addr, mut rx) = fake_controller(Fake::Ok).await;
    drive_tcp("127.0.0.1", addr.port(), &lines(), fast())
        .await
        .unwrap();
    assert_eq!(received(&mut rx), lines());
}

#[tokio::test]
async fn tcp_rig_err_reply_fails_with_the_controllers_message() {
    let (addr, mut rx) = fake_controller(Fake::ErrOnPose).await;
    let e = drive_tcp("127.0.0.1", addr.port(), &lines(), fast())
        .await
        .unwrap_err();
    assert!(
        e.contains("refused \"pose 0 90 0 0\": no such sensor"),
        "{e}"
    );
    // Not retried: each line was sent once.
    assert_eq!(received(&mut rx), lines());
}

#[tokio::test]
async fn tcp_rig_unreachable_fails_after_one_reconnect() {
    let port = {
        let l = TcpListener::bind("127.0.0.1:0").await.unwrap();
        l.local_addr().unwrap().port()
    };
    let started = tokio::time::Instant::now();
    let e = drive_tcp("127.0.0.1", port, &lines(), fast())
        .await
        .unwrap_err();
    assert!(e.contains("cannot connect"), "{e}");
    assert!(e.contains(&format!("127.0.0.1:{port}")), "{e}");
    assert!(started.elapsed() < Duration::from_secs(5));
}

#[tokio::test]
async fn tcp_rig_slow_controller_times_out_with_a_message() {
    let (addr, _rx) = fake_controller(Fake::Silent).await;
    let started = tokio::time::Instant::now();
    let e = drive_tcp("127.0.0.1", addr.port(), &lines(), fast())
        .await
        .unwrap_err();
    assert!(e.contains("no reply to \"still 0\" within"), "{e}");
    assert!(started.elapsed() < Duration::from_secs(3));
}

#[tokio::test]
async fn tcp_rig_reconnects_once_when_the_connection_breaks() {
    let (addr, mut rx) = fake_controller(Fake::DropFirst).await;
    drive_tcp("127.0.0.1", addr.port(), &lines(), fast())
        .await
        .unwrap();
    // The first line on the broken connection, then everything again.
    let got = received(&mut rx);
    assert_eq!(got[0], "still 0");
    assert_eq!(&got[1..], &lines()[..]);
}

fn batch(first_seq: u32, n: usize) -> SampleBatch {
    SampleBatch {
        origin: 4,
        sensor: 1,
        boot_epoch: 3,
        first_seq,
        timestamp_ms: 0,
        rate_hz: 100,
        kind: SampleKind::Corrected,
        accel_params_version: 7,
        gyro_params_version: 2,
        retained_span: None,
        samples: Samples(
            (0..n)
                .map(|i| QuantSample {
                    accel: [19_613, -(i as i32), 2],
                    gyro: [200, 0, -200],
                    temp: 2_512,
                })
                .collect(),
        ),
    }
}

#[test]
fn batches_become_physical_capture_samples() {
    let b = batch(10, 3);
    let mut clock = MeasuredClock::new();
    let s: Vec<_> = capture_samples(&b, &mut clock, Instant::from_millis(5_000)).collect();
    assert_eq!(s.len(), 3);
    assert_eq!((s[0].boot_epoch, s[0].seq, s[2].seq), (3, 10, 12));
    assert!((s[0].accel[0] - 9.8065).abs() < 1e-9);
    assert!((s[2].accel[1] + 0.001).abs() < 1e-12);
    assert!((s[1].gyro[2] + 1.0).abs() < 1e-12);
    assert!((s[1].temp_c - 25.12).abs() < 1e-9);
    assert_eq!(params_version(&b, Triad::Accel), 7);
    assert_eq!(params_version(&b, Triad::Gyro), 2);
    // Never past u32::MAX.
    let b = batch(u32::MAX - 1, 5);
    let seqs: Vec<u32> = capture_samples(&b, &mut clock, Instant::from_millis(5_000))
        .map(|s| s.seq)
        .collect();
    assert_eq!(seqs, vec![u32::MAX - 1, u32::MAX]);
}

#[test]
fn samples_are_timed_by_the_node_clock_and_a_late_batch_is_not_taken_as_new() {
    // 100 Hz batches of 3, node time 0 ms and 30 ms: the first arrives 50 ms after its last
    // sample was measured (host 5 020 ms), the second is held back 2 s by the link.
    let mut clock = MeasuredClock::new();
    let first = batch(0, 3);
    let at: Vec<_> = capture_samples(&first, &mut clock, Instant::from_millis(5_070))
        .map(|s| s.measured_at)
        .collect();
    assert_eq!(
        at,
        [5_050, 5_060, 5_070].map(Instant::from_millis).to_vec(),
        "spaced by the rate, the last no later than its arrival"
    );
    let mut late = batch(3, 3);
    late.timestamp_ms = 30;
    let at: Vec<_> = capture_samples(&late, &mut clock, Instant::from_millis(7_100))
        .map(|s| s.measured_at)
        .collect();
    assert_eq!(
        at,
        [5_080, 5_090, 5_100].map(Instant::from_millis).to_vec(),
        "measured 2 s before they arrived"
    );
    // A batch without a fixed rate stamps all its samples with the batch time; no overflow.
    let mut b = batch(0, 2);
    b.rate_hz = 0;
    assert_eq!(sample_node_time(&b, 1), std::time::Duration::ZERO);
    b.timestamp_ms = u64::MAX;
    b.rate_hz = 1;
    assert!(sample_node_time(&b, u32::MAX) >= std::time::Duration::from_millis(u64::MAX));
}

#[tokio::test]
async fn the_tap_forwards_only_wanted_batches_and_counts_what_does_not_fit() {
    let (tx, mut rx) = tap(2);
    tx.offer(&batch(0, 1));
    assert!(rx.rx.try_recv().is_err(), "nothing wanted");
    rx.set_wanted([(4, 1)]);
    assert!(tx.wants(4, 1) && !tx.wants(4, 0) && !tx.wants(5, 1));
    for i in 0..3 {
        tx.offer(&batch(i, 1));
    }
    assert_eq!(rx.dropped(), 1);
    assert_eq!(rx.rx.try_recv().unwrap().first_seq, 0);
    assert_eq!(rx.rx.try_recv().unwrap().first_seq, 1);
    assert!(rx.rx.try_recv().is_err());
    rx.set_wanted([]);
    assert!(!tx.wants(4, 1));
}

#[test]
fn the_machines_names_are_the_api_contracts() {
    use borelink_api::calibration::{failure, stage, state};
    use borelink_capture::{FailureKind, SampleKind, Stage, State};
    let s = Stage::Calibrate;
    let states = [
        (
            State::AwaitingRig { stage: s, index: 0 },
            state::AWAITING_RIG,
        ),
        (State::Capturing { stage: s, index: 0 }, state::CAPTURING),
        (State::Pushing, state::PUSHING),
        (
            State::SwitchingOutput {
                to: SampleKind::Corrected,
            },
            state::SWITCHING_OUTPUT,
        ),
        (State::Done, state::DONE),
        (State::Failed, state::FAILED),
        (State::Cancelled, state::CANCELLED),
    ];
    for (st, name) in states {
        assert_eq!(st.as_str(), name);
        assert_eq!(st.is_finished(), super::is_finished(name), "{name}");
    }
    let stages = [
        (Stage::Calibrate, stage::CALIBRATE),
        (Stage::VerifyRaw, stage::VERIFY_RAW),
        (Stage::VerifyCorrected, stage::VERIFY_CORRECTED),
    ];
    for (st, name) in stages {
        assert_eq!(st.as_str(), name);
    }
    let kinds = [
        (FailureKind::CaptureFailed, failure::CAPTURE_FAILED),
        (FailureKind::SolveRefused, failure::SOLVE_REFUSED),
        (FailureKind::PushRejected, failure::PUSH_REJECTED),
        (FailureKind::PushFailed, failure::PUSH_FAILED),
        (FailureKind::VerifyFailed, failure::VERIFY_FAILED),
    ];
    for (k, name) in kinds {
        assert_eq!(k.as_str(), name);
    }
}

#[test]
fn station_phases_have_the_api_names() {
    use borelink_api::calibration::phase;
    use borelink_capture::Phase;
    assert_eq!(
        super::phase_name(true, Phase::Collecting),
        phase::AWAITING_RIG
    );
    assert_eq!(super::phase_name(false, Phase::Idle), phase::AWAITING_RIG);
    assert_eq!(super::phase_name(false, Phase::Settling), phase::SETTLING);
    assert_eq!(
        super::phase_name(false, Phase::WaitingForStillness),
        phase::WAITING_FOR_STILLNESS
    );
    assert_eq!(
        super::phase_name(false, Phase::Collecting),
        phase::COLLECTING
    );
}

/// A session created right after another sensor's finished gets that session as its
/// reference, even while the writer has not committed the final progress yet (it commits
/// records within its batch interval; here a minute, so only the flush can commit it).
#[tokio::test]
async fn the_reference_is_read_after_the_finished_sessions_progress_is_committed() {
    use std::sync::{Arc, Mutex};

    use borelink_capture::{VerifyReport, VerifyStation};

    use super::service::session_reference;
    use crate::store::calibrations::{CalibrationWrite, NewSession, SessionProgress};
    use crate::store::{Store, StoreMsg, WriterConfig};

    let path = crate::store::tests::temp_db("calibration-service-reference");
    let config = WriterConfig {
        batch_samples: 10_000,
        batch_interval: Duration::from_secs(60),
        ..WriterConfig::default()
    };
    let store = Store::open(&path, config).unwrap();
    let h = store.handle();
    let session = |sensor: u8| NewSession {
        node: 3,
        sensor,
        triad: Triad::Accel,
        plan_name: "six-position.toml".into(),
        plan_text: "name = \"x\"".into(),
        rig: "prompt".into(),
        push: true,
        verify: true,
        samples: None,
        settle_s: None,
        rate_hz: 100.0,
        restore_output: SampleKind::Raw,
        reference: None,
        created_ms: 1,
    };
    // Sensor 0's session, stored at creation (committed before the reply)...
    let capturing = SessionProgress {
        state: "capturing".into(),
        ..SessionProgress::default()
    };
    let id = h.new_calibration(session(0), capturing).await.unwrap();
    // ... then finished and verified: its progress written, not yet committed.
    let station = VerifyStation {
        label: "verify p30 r30".into(),
        truth: [4.9, 4.2, 7.4],
        raw_mean: [5.0, 4.0, 7.0],
        corrected_mean: [4.9, 4.2, 7.4],
        corrected_std_error: [1e-3; 3],
    };
    let done = SessionProgress {
        state: "done".into(),
        verify: Some(VerifyReport {
            triad: Triad::Accel,
            error_before: 0.3,
            error_after: 1e-3,
            noise_floor: 1e-3,
            unit: "m/s^2".into(),
            per_axis: Vec::new(),
            stations: vec![station.clone()],
            params_version: 1,
            agreement: None,
            gravity_magnitude: None,
        }),
        ..SessionProgress::default()
    };
    h.send(StoreMsg::Calibration(Box::new(
        CalibrationWrite::Progress {
            id,
            progress: Box::new(done),
        },
    )))
    .await
    .unwrap();
    let reader = Arc::new(Mutex::new(store.reader().unwrap()));
    // Read as it was (without the flush) the store has no reference yet: the bug.
    let unflushed = reader
        .lock()
        .unwrap()
        .calibration_reference(3, 1, Triad::Accel, "done")
        .unwrap();
    assert_eq!(unflushed, None);
    // The service's lookup flushes first and finds sensor 0's stations.
    let got = session_reference(&h, &reader, &session(1)).await.unwrap();
    assert_eq!(got, Some((0, vec![station])));
    // Not its own sensor.
    assert_eq!(
        session_reference(&h, &reader, &session(0)).await.unwrap(),
        None
    );
    drop(reader);
    tokio::task::spawn_blocking(move || store.close())
        .await
        .unwrap()
        .unwrap();
}
