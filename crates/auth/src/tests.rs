//! Unit and property tests: derivation against HKDF computed by hand, an RFC 4231 HMAC
//! vector, tag domains, and the replay window across wrap-around, reordering and replays.

extern crate std;
use super::*;
use proptest::prelude::*;
use std::format;
use std::vec::Vec;

fn hex(b: &[u8]) -> std::string::String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}

#[test]
fn hmac_is_hmac_sha256_rfc4231_case_2() {
    // A key shorter than the block is zero-padded by HMAC: "Jefe" ++ 0^28 is "Jefe".
    let mut key = [0u8; KEY_LEN];
    key[..4].copy_from_slice(b"Jefe");
    assert_eq!(
        hex(&mac(&key, &[b"what do ya ", b"want for nothing?"])),
        "5bdcc146bf60754e6a042426089575c75a003f089d2739839dec58b964ec3843"
    );
}

#[test]
fn derivation_is_hkdf_sha256_with_domain_separated_info() {
    let master = MasterKey::from_bytes([7; 32]);
    // HKDF by hand: PRK = HMAC(0^32, IKM), OKM = HMAC(PRK, info ++ 0x01).
    let prk = mac(&[0; 32], &[&[7; 32]]);
    let link = mac(&prk, &[LINK_INFO, &[1]]);
    assert_eq!(master.link_key().expose_bytes(), &link);
    let e2e = mac(&prk, &[E2E_INFO, &[0x01, 0x2c], &[1]]);
    assert_eq!(master.e2e_key(300).expose_bytes(), &e2e);
    // Every node's key differs from the others' and from the link key.
    let keys: Vec<[u8; 32]> = (0..64u16)
        .map(|n| *master.e2e_key(n).expose_bytes())
        .chain([link])
        .collect();
    for (i, a) in keys.iter().enumerate() {
        for b in &keys[i + 1..] {
            assert_ne!(a, b);
        }
    }
    let nk = master.node_keys(5);
    assert_eq!(
        (nk.node, &nk.link, &nk.e2e),
        (5, &master.link_key(), &master.e2e_key(5))
    );
    assert_ne!(MasterKey::from_bytes([8; 32]).link_key(), master.link_key());
}

#[test]
fn debug_never_prints_the_secret() {
    let master = MasterKey::from_bytes([0xAB; 32]);
    let printed = format!("{master:?} {:?}", master.node_keys(3));
    assert!(!printed.contains("abab"), "{printed}");
    assert!(!printed.contains("171, 171"), "{printed}");
    assert!(printed.contains(&hex(&master.id())), "{printed}");
    assert_ne!(master.id(), master.link_key().id());
}

#[test]
fn tags_bind_every_input_and_have_their_lengths() {
    let m = MasterKey::from_bytes([1; 32]);
    let (link, e2e) = (m.link_key(), m.e2e_key(4));
    let t = link.tag(3, 70_000, b"frame");
    assert_eq!(t.len(), LINK_TAG_LEN);
    assert!(link.verify(3, 70_000, b"frame", &t));
    assert!(!link.verify(4, 70_000, b"frame", &t), "epoch bound");
    assert!(
        !link.verify(3, 70_000 + 65_536, b"frame", &t),
        "high counter bits bound"
    );
    assert!(!link.verify(3, 70_000, b"framf", &t), "bytes bound");
    assert!(
        !link.verify(3, 70_000, b"frame", &t[..3]),
        "short tag refused"
    );
    assert!(!m.link_key().verify(3, 70_000, b"frame", &[0; 4]));
    let u = e2e.tag(UP, b"msg");
    assert_eq!(u.len(), E2E_TAG_LEN);
    assert!(e2e.verify(UP, b"msg", &u));
    assert!(!e2e.verify(DOWN, b"msg", &u), "no reflection");
    assert!(!m.e2e_key(5).verify(UP, b"msg", &u), "another node's key");
    // Domains: the same key bytes never give a link tag equal to an e2e tag's prefix.
    let same = LinkKey::from_bytes(*e2e.expose_bytes());
    assert_ne!(same.tag(0, 0, b"msg")[..], u[..LINK_TAG_LEN]);
}

#[test]
fn window_accepts_once_refuses_replays_and_the_too_old() {
    let mut w = ReplayWindow::new();
    assert_eq!(w.check(10), Freshness::Fresh);
    w.accept(10);
    assert_eq!(w.check(10), Freshness::Seen);
    assert_eq!(
        w.check(9),
        Freshness::Fresh,
        "below the top, inside the window"
    );
    w.accept(9);
    assert_eq!(w.check(9), Freshness::Seen);
    w.accept(200);
    assert_eq!(w.check(10), Freshness::TooOld);
    assert_eq!(w.check(200 - WINDOW), Freshness::TooOld);
    assert_eq!(w.check(200 - WINDOW + 1), Freshness::Fresh);
    assert_eq!(w.check(u64::MAX), Freshness::Fresh);
    w.accept(u64::MAX);
    assert_eq!(w.check(u64::MAX), Freshness::Seen);
    assert_eq!(w.top(), Some(u64::MAX));
}

#[test]
fn absorbing_a_window_behind_keeps_what_it_saw_inside_ours() {
    let mut ahead = ReplayWindow::new();
    ahead.accept(100);
    let mut behind = ReplayWindow::new();
    behind.accept(50);
    behind.accept(48);
    behind.accept(30);
    ahead.absorb(&behind);
    assert_eq!(ahead.top(), Some(100));
    assert_eq!(ahead.check(50), Freshness::Seen);
    assert_eq!(ahead.check(48), Freshness::Seen);
    assert_eq!(ahead.check(49), Freshness::Fresh);
    assert_eq!(ahead.check(30), Freshness::TooOld);
    // A window ahead of ours, or an empty one, changes nothing.
    let before = ahead;
    let mut further = ReplayWindow::new();
    further.accept(500);
    ahead.absorb(&further);
    ahead.absorb(&ReplayWindow::new());
    assert_eq!(ahead, before);
}

#[test]
fn extension_follows_a_u16_across_many_wraps_and_never_wraps_u64() {
    let mut w = ReplayWindow::new();
    assert_eq!(w.extend(65_535, 16), 65_535);
    let mut ctr = 65_000u64;
    w.accept(ctr);
    for _ in 0..300_000 {
        ctr += 1;
        let ext = w.extend(ctr & 0xffff, 16);
        assert_eq!(ext, ctr);
        assert_eq!(w.check(ext), Freshness::Fresh);
        w.accept(ext);
    }
    // A replay of a frame from one wrap ago extends to a value above the top: its tag
    // (which covers the full counter) then fails, so it is never accepted.
    let old = ctr - 65_536 + 10;
    assert_eq!(w.extend(old & 0xffff, 16), old + 65_536);
    // Near the ends of u64 the extension saturates instead of wrapping.
    let mut hi = ReplayWindow::new();
    hi.accept(u64::MAX - 3);
    assert_eq!(hi.extend(0xffff, 16), u64::MAX);
    assert_eq!(hi.extend(2, 16), !0xffff | 2);
    let mut lo = ReplayWindow::new();
    lo.accept(1);
    assert_eq!(lo.extend(0xfff0, 16), 0xfff0);
}

proptest! {
    /// A sender transmits counters from `start` on, the medium drops, duplicates and
    /// reorders them within a few places; the receiver extends the 16-bit low half,
    /// accepts each genuine counter at most once, and every value it accepts is a genuine
    /// one sent (the extension is exact while the reordering stays far below 2^15).
    #[test]
    fn window_over_a_lossy_reordering_duplicating_medium(
        start in 0u64..(1 << 40),
        ops in proptest::collection::vec((0u8..10, 0usize..8), 1..3000),
    ) {
        let mut sent: Vec<u64> = Vec::new();
        let mut arrivals: Vec<u64> = Vec::new();
        for (ctr, (op, d)) in (start..).zip(ops.iter()) {
            sent.push(ctr);
            match op {
                0 => {}                              // lost
                1 => { arrivals.push(ctr); arrivals.push(ctr); } // duplicated
                2 if !arrivals.is_empty() => {       // reordered a few places back
                    let at = arrivals.len().saturating_sub(*d);
                    arrivals.insert(at, ctr);
                }
                _ => arrivals.push(ctr),
            }
        }
        let mut w = ReplayWindow::new();
        let mut accepted = std::collections::BTreeSet::new();
        for (i, a) in arrivals.into_iter().enumerate() {
            // The first arrival comes with its full counter (a beacon's), the rest with the
            // low 16 bits only.
            let ext = if i == 0 { a } else { w.extend(a & 0xffff, 16) };
            prop_assert_eq!(ext, a);
            match w.check(ext) {
                Freshness::Fresh => {
                    prop_assert!(accepted.insert(ext), "accepted twice: {}", ext);
                    w.accept(ext);
                }
                Freshness::Seen => prop_assert!(accepted.contains(&ext)),
                Freshness::TooOld => {}
            }
        }
        prop_assert!(accepted.iter().all(|v| sent.contains(v)));
    }
}
