//! Unit tests of key handling, signing and verification.

use super::*;
use borelink_proto::Triad;
use sha2::{Digest, Sha256};

fn body() -> ParamBody {
    ParamBody {
        target: 2,
        sensor: 0,
        triad: Triad::Accel,
        version: 7,
        m: [
            [1.01, 0.002, -0.003],
            [0.001, 0.99, 0.004],
            [0.0, -0.002, 1.02],
        ],
        b: [0.05, -0.03, 0.1],
        m_per_c: [[1e-5, 0.0, 0.0], [0.0, 2e-5, 0.0], [0.0, 0.0, -1e-5]],
        b_per_c: [0.001, 0.002, 0.003],
        ref_temp_c: 25.0,
        key_id: [0; 8],
    }
}

fn fixed_key(seed: u8) -> SigningKey {
    SigningKey::from_bytes(&[seed; 32])
}

fn tmpdir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!(
        "borelink-keys-test-{}-{}",
        name,
        std::process::id()
    ));
    let _ = fs::remove_dir_all(&dir);
    fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn sign_then_verify() {
    let key = generate();
    let set = sign(&key, body());
    assert_eq!(set.body.key_id, key_id(&key.verifying_key()));
    verify(&key.verifying_key(), &set).unwrap();
}

type Tamper = Box<dyn Fn(&mut ParamBody)>;

#[test]
fn tampering_any_field_fails() {
    let key = fixed_key(3);
    let vk = key.verifying_key();
    let set = sign(&key, body());
    let tampers: Vec<Tamper> = vec![
        Box::new(|b| b.target += 1),
        Box::new(|b| b.sensor += 1),
        Box::new(|b| b.triad = Triad::Gyro),
        Box::new(|b| b.version += 1),
        Box::new(|b| b.m[1][2] += 1e-6),
        Box::new(|b| b.b[0] = -b.b[0]),
        Box::new(|b| b.m_per_c[2][2] = 0.0),
        Box::new(|b| b.b_per_c[1] += 0.5),
        Box::new(|b| b.ref_temp_c = 26.0),
    ];
    for (i, tamper) in tampers.iter().enumerate() {
        let mut bad = set.clone();
        tamper(&mut bad.body);
        assert!(
            matches!(verify(&vk, &bad), Err(KeyError::BadSignature)),
            "tamper {i} verified"
        );
        assert_ne!(
            digest(&bad.body),
            digest(&set.body),
            "tamper {i} same digest"
        );
    }
    // Key id changed: reported as unknown key.
    let mut bad = set.clone();
    bad.body.key_id[0] ^= 1;
    assert!(matches!(
        verify(&vk, &bad),
        Err(KeyError::UnknownKey { .. })
    ));
    // Signature bytes flipped.
    let mut bad = set.clone();
    bad.signature.0[5] ^= 0x40;
    assert!(matches!(verify(&vk, &bad), Err(KeyError::BadSignature)));
    let mut bad = set;
    bad.signature.1[31] ^= 0x01;
    assert!(matches!(verify(&vk, &bad), Err(KeyError::BadSignature)));
}

#[test]
fn wrong_key_fails() {
    let set = sign(&fixed_key(1), body());
    let other = fixed_key(2).verifying_key();
    assert!(matches!(
        verify(&other, &set),
        Err(KeyError::UnknownKey { .. })
    ));
    // Even with the key id forged to the other key's, the signature does not verify.
    let mut forged = set;
    forged.body.key_id = key_id(&other);
    assert!(matches!(
        verify(&other, &forged),
        Err(KeyError::BadSignature)
    ));
}

#[test]
fn digest_is_stable_and_16_bytes() {
    let a = digest(&body());
    assert_eq!(a, digest(&body()));
    assert_eq!(a.len(), DIGEST_LEN);
    assert!(canonical_bytes(&body()).starts_with(SIGNING_DOMAIN));
}

#[test]
fn key_id_is_sha256_prefix() {
    let vk = fixed_key(9).verifying_key();
    let full = Sha256::digest(vk.as_bytes());
    assert_eq!(&key_id(&vk)[..], &full[..8]);
}

#[test]
fn key_file_round_trip() {
    let dir = tmpdir("roundtrip");
    let key = generate();
    let sk_path = dir.join("gateway.key");
    let pk_path = dir.join("gateway.pub");
    write_signing_key(&sk_path, &key, false).unwrap();
    write_verifying_key(&pk_path, &key.verifying_key(), false).unwrap();
    let sk = read_signing_key(&sk_path).unwrap();
    let pk = read_verifying_key(&pk_path).unwrap();
    assert_eq!(sk.to_bytes(), key.to_bytes());
    assert_eq!(pk, key.verifying_key());
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = fs::metadata(&sk_path).unwrap().permissions().mode();
        assert_eq!(mode & 0o777, 0o600);
    }
    // No overwrite without asking.
    assert!(matches!(
        write_signing_key(&sk_path, &generate(), false),
        Err(KeyError::Exists { .. })
    ));
    let replacement = generate();
    write_signing_key(&sk_path, &replacement, true).unwrap();
    assert_eq!(
        read_signing_key(&sk_path).unwrap().to_bytes(),
        replacement.to_bytes()
    );
    fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn malformed_key_files_give_errors() {
    let dir = tmpdir("malformed");
    let cases: &[(&str, &[u8])] = &[
        ("empty", b""),
        ("comments-only", b"# nothing here\n\n"),
        ("short", b"abcd\n"),
        ("bad-digit", &[b'z'; 64]),
        ("two-lines", b"0000000000000000000000000000000000000000000000000000000000000000\n0000000000000000000000000000000000000000000000000000000000000000\n"),
        ("not-utf8", &[0xff, 0xfe, 0x00, 0x41]),
        ("too-big", &[b'#'; 5000]),
    ];
    for (name, bytes) in cases {
        let path = dir.join(name);
        fs::write(&path, bytes).unwrap();
        let sk = read_signing_key(&path);
        assert!(
            matches!(sk, Err(KeyError::Malformed { .. })),
            "{name}: {sk:?}"
        );
        let pk = read_verifying_key(&path);
        assert!(
            matches!(pk, Err(KeyError::Malformed { .. })),
            "{name}: {pk:?}"
        );
        // The error names the file.
        assert!(pk.unwrap_err().to_string().contains(name));
    }
    // A 32-byte string that is not a curve point.
    let mut not_point = None;
    for y in 2u8..=255 {
        let mut bytes = [0u8; 32];
        bytes[0] = y;
        bytes[31] = 0x7f;
        if VerifyingKey::from_bytes(&bytes).is_err() {
            not_point = Some(bytes);
            break;
        }
    }
    let path = dir.join("not-a-point.pub");
    fs::write(&path, hex(&not_point.expect("some non-point exists"))).unwrap();
    assert!(matches!(
        read_verifying_key(&path),
        Err(KeyError::Malformed { .. })
    ));
    // Missing file.
    assert!(matches!(
        read_verifying_key(&dir.join("missing.pub")),
        Err(KeyError::Io { .. })
    ));
    fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_key_file_of_the_wrong_kind_is_named_as_such() {
    let dir = tmpdir("wrong-kind");
    let key = generate();
    let sk_path = dir.join("gateway.key");
    let pk_path = dir.join("gateway.pub");
    write_signing_key(&sk_path, &key, false).unwrap();
    write_verifying_key(&pk_path, &key.verifying_key(), false).unwrap();
    let e = read_signing_key(&pk_path).unwrap_err();
    assert!(matches!(e, KeyError::WrongKind { .. }), "{e:?}");
    assert_eq!(
        e.to_string(),
        format!("{} is a public key, not a signing key", pk_path.display())
    );
    let e = read_verifying_key(&sk_path).unwrap_err();
    assert_eq!(
        e.to_string(),
        format!("{} is a signing key, not a public key", sk_path.display())
    );
    // A bare key line (no header, e.g. written by hand) is read as asked.
    let bare = dir.join("bare");
    fs::write(&bare, format!("{}\n", hex(key.verifying_key().as_bytes()))).unwrap();
    assert_eq!(read_verifying_key(&bare).unwrap(), key.verifying_key());
    fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn uppercase_hex_and_whitespace_accepted() {
    let key = fixed_key(4);
    let text = format!(
        "\n  {}  \n",
        hex(key.verifying_key().as_bytes()).to_uppercase()
    );
    assert_eq!(parse_verifying_key(&text).unwrap(), key.verifying_key());
}

#[test]
fn sign_command_verifies_with_the_no_std_check_and_never_as_a_parameter_set() {
    use borelink_proto::{CommandBody, NodeCommand, SampleKind};
    let key = fixed_key(3);
    let cmd = sign_command(
        &key,
        CommandBody {
            target: 2,
            seq: 11,
            command: NodeCommand::SetOutput {
                sensor: 0,
                kind: SampleKind::Corrected,
            },
            key_id: [0; 8],
        },
    );
    assert_eq!(cmd.body.key_id, key_id(&key.verifying_key()));
    assert_eq!(
        borelink_params::verify_command(&key.verifying_key(), &cmd),
        Ok(())
    );
    assert_eq!(
        borelink_params::verify_command(&fixed_key(4).verifying_key(), &cmd),
        Err(VerifyError::UnknownKey {
            found: cmd.body.key_id
        })
    );
    // The command's signature on a parameter set with the same key id: refused.
    let mut set = sign(&key, body());
    set.signature = cmd.signature;
    assert!(matches!(
        verify(&key.verifying_key(), &set),
        Err(KeyError::BadSignature)
    ));
}

#[test]
fn auth_key_files_round_trip_and_wrong_kinds_are_named() {
    let dir = tmpdir("auth-keys");
    let master = generate_auth_master();
    assert_ne!(generate_auth_master(), master);
    let m_path = dir.join("auth-master.key");
    write_auth_master(&m_path, &master, false).unwrap();
    assert!(matches!(
        write_auth_master(&m_path, &master, false),
        Err(KeyError::Exists { .. })
    ));
    assert_eq!(read_auth_master(&m_path).unwrap(), master);
    let text = fs::read_to_string(&m_path).unwrap();
    assert!(text.contains(&hex(&master.id())));
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = fs::metadata(&m_path).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o600);
    }
    let n_path = dir.join("node-7.key");
    write_node_keys(&n_path, &master.node_keys(7), false).unwrap();
    let nk = read_node_keys(&n_path).unwrap();
    assert_eq!(nk, master.node_keys(7));
    // Wrong kinds, named.
    let e = read_auth_master(&n_path).unwrap_err();
    assert_eq!(
        e.to_string(),
        format!(
            "{} is a frame-auth node key, not a frame-auth master key",
            n_path.display()
        )
    );
    let e = read_node_keys(&m_path).unwrap_err();
    assert!(
        e.to_string()
            .contains("is a frame-auth master key, not a frame-auth node key"),
        "{e}"
    );
    let sk = dir.join("gateway.key");
    write_signing_key(&sk, &generate(), false).unwrap();
    let e = read_auth_master(&sk).unwrap_err();
    assert!(
        e.to_string()
            .contains("is a signing key, not a frame-auth master key"),
        "{e}"
    );
    let e = read_signing_key(&m_path).unwrap_err();
    assert!(
        e.to_string()
            .contains("is a frame-auth master key, not a signing key"),
        "{e}"
    );
    // Malformed node key lines are named.
    let bad = dir.join("bad");
    fs::write(&bad, "7 00\n").unwrap();
    assert!(read_node_keys(&bad)
        .unwrap_err()
        .to_string()
        .contains("3 fields"));
    fs::write(
        &bad,
        format!("70000 {} {}\n", "0".repeat(64), "0".repeat(64)),
    )
    .unwrap();
    assert!(read_node_keys(&bad)
        .unwrap_err()
        .to_string()
        .contains("node id"));
    fs::remove_dir_all(&dir).unwrap();
}
