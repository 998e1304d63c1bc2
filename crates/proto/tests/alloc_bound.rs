//! The decoders never allocate more than the largest legal frame, whatever the input claims.
//! A counting global allocator records the largest single allocation; everything runs in one
//! test so no other test thread allocates meanwhile.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

use borelink_proto::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

struct Counting;

static LARGEST: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        LARGEST.fetch_max(layout.size(), Ordering::Relaxed);
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        LARGEST.fetch_max(new_size, Ordering::Relaxed);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Largest single allocation made by `f`.
fn largest_alloc(f: impl FnOnce()) -> usize {
    LARGEST.store(0, Ordering::Relaxed);
    f();
    LARGEST.load(Ordering::Relaxed)
}

/// A frame whose empty Vec's length byte, followed by `tail` more postcard bytes (the fields
/// after the Vec), is replaced by `len`.
fn forged(message: Message, tail: usize, len: u64) -> Vec<u8> {
    let f = Frame {
        version: PROTOCOL_VERSION,
        sender: 1,
        receiver: Some(0),
        link_seq: 1,
        message,
    };
    let mut payload = postcard::to_allocvec(&f).unwrap();
    let after = payload.split_off(payload.len() - tail);
    assert_eq!(payload.pop(), Some(0));
    let mut v = len;
    loop {
        let byte = (v & 0x7f) as u8;
        v >>= 7;
        if v == 0 {
            payload.push(byte);
            break;
        }
        payload.push(byte | 0x80);
    }
    payload.extend_from_slice(&after);
    payload.extend_from_slice(&CRC32C.checksum(&payload).to_le_bytes());
    let mut wire = Vec::new();
    cobs::encode_into(&payload, &mut wire);
    wire.push(0);
    wire
}

#[test]
fn decoders_stay_within_the_frame_bound() {
    let status = Message::Status(NodeStatus {
        node: 1,
        boot_epoch: 1,
        uptime_s: 1,
        parent: None,
        rank: 0,
        hops: 0,
        parent_link_quality: 0,
        queue_bytes: 0,
        frames_dropped: 0,
        max_condition_number: 1e3,
        sensors: vec![],
    });
    let ack = Message::EndToEndAck(EndToEndAck {
        origin: 1,
        sensor: 0,
        boot_epoch: 1,
        cumulative: 0,
        sack: vec![],
    });
    // The status's `sensors` is followed by `max_condition_number` (an f32, 4 bytes).
    for (name, message, tail) in [("status", status, 4), ("e2e ack", ack, 0)] {
        for claimed in [5u64, 9, 1_000, 1_000_000, u32::MAX as u64] {
            let wire = forged(message.clone(), tail, claimed);
            let mut result = None;
            let largest = largest_alloc(|| result = Some(decode_datagram(&wire)));
            assert!(result.unwrap().is_err(), "{name} claiming {claimed}");
            assert!(
                largest <= MAX_FRAME_LEN,
                "{name} claiming {claimed} allocated {largest} B"
            );
        }
    }

    // Random input and mutated valid frames through both decoders.
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    let samples: Vec<QuantSample> = (0..MAX_SAMPLES_PER_BATCH as i32)
        .map(|i| QuantSample {
            accel: [i * 1000, -i, i32::MAX - i],
            gyro: [i; 3],
            temp: i32::MIN + i,
        })
        .collect();
    let big = Frame {
        version: PROTOCOL_VERSION,
        sender: 2,
        receiver: Some(1),
        link_seq: 9,
        message: Message::Samples(CompactBatch::standalone(&SampleBatch {
            origin: 2,
            sensor: 0,
            boot_epoch: 1,
            first_seq: 0,
            timestamp_ms: 0,
            rate_hz: 20,
            kind: SampleKind::Raw,
            accel_params_version: 0,
            gyro_params_version: 0,
            retained_span: None,
            samples: Samples(samples),
        })),
    };
    let valid = encode_frame(&big).unwrap();
    let mut decoder = FrameDecoder::new();
    let capacity = decoder.capacity();
    let mut inputs: Vec<Vec<u8>> = Vec::new();
    for _ in 0..300 {
        let len = rng.gen_range(0..3 * MAX_FRAME_LEN);
        inputs.push((0..len).map(|_| rng.gen()).collect());
        let mut m = valid.clone();
        for _ in 0..rng.gen_range(1..4) {
            let i = rng.gen_range(0..m.len());
            m[i] = rng.gen();
        }
        inputs.push(m);
    }
    inputs.push(valid.clone());
    let mut oks = 0;
    let largest = largest_alloc(|| {
        for input in &inputs {
            if decode_datagram(input).is_ok() {
                oks += 1;
            }
            for r in decoder.push(input) {
                if r.is_ok() {
                    oks += 1;
                }
            }
            // close any partial frame
            let _ = decoder.push_byte(0);
        }
    });
    assert!(largest <= MAX_FRAME_LEN, "largest allocation {largest} B");
    assert_eq!(decoder.capacity(), capacity);
    assert!(oks >= 2, "the intact frame decodes in both decoders");
}
