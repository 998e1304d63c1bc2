//! Golden vectors of one parameter set's signature: with a fixed Ed25519 key, its public key,
//! key id, canonical signing bytes, digest and signature must equal the values written in
//! `docs/protocol.md` ("Golden vectors"), so a change of what a signature covers is a
//! deliberate act. `BORELINK_PRINT_GOLDEN=1 cargo test -p borelink-keys --test golden --
//! --nocapture` prints the current values.

#[path = "../../proto/tests/golden_doc/mod.rs"]
mod golden_doc;

use borelink_keys::{canonical_bytes, digest, key_id, sign, verify, SigningKey};
use borelink_proto::{ParamBody, Triad};
use golden_doc::{documented, hex};

#[test]
fn a_parameter_sets_signing_bytes_digest_and_signature_are_the_documented_ones() {
    // A fixed secret key (never a real one): the 32-byte seed 0x07 × 32.
    let key = SigningKey::from_bytes(&[7u8; 32]);
    let body = ParamBody {
        target: 3,
        sensor: 0,
        triad: Triad::Accel,
        version: 7,
        m: [
            [1.01, 0.002, -0.003],
            [0.001, 0.99, 0.004],
            [-0.002, 0.003, 1.02],
        ],
        b: [0.05, -0.12, 0.2],
        m_per_c: [[0.0; 3]; 3],
        b_per_c: [0.001, 0.0, -0.002],
        ref_temp_c: 25.0,
        key_id: [0; 8],
    };
    let set = sign(&key, body);
    verify(&key.verifying_key(), &set).expect("the vector's signature verifies");
    let values = [
        ("public_key", hex(key.verifying_key().as_bytes())),
        ("key_id", hex(&key_id(&key.verifying_key()))),
        ("signing_bytes", hex(&canonical_bytes(&set.body))),
        ("digest", hex(&digest(&set.body))),
        (
            "signature",
            hex(&[set.signature.0, set.signature.1].concat()),
        ),
    ];
    if std::env::var_os("BORELINK_PRINT_GOLDEN").is_some() {
        for (name, v) in &values {
            println!("{name} = {v}");
        }
    }
    let doc = documented("<!-- golden: parameter set -->");
    let names: Vec<&str> = doc.iter().map(|(n, _)| n.as_str()).collect();
    let want: Vec<&str> = values.iter().map(|(n, _)| *n).collect();
    assert_eq!(
        names, want,
        "the documented values are exactly these, in order"
    );
    for ((name, got), (_, documented)) in values.iter().zip(&doc) {
        assert_eq!(got, documented, "{name} differs from docs/protocol.md");
    }
}
