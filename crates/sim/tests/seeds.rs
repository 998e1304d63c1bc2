//! Many seeds of a short lossy scenario with random faults: the accounting checker passes
//! and every push ends applied or explicitly failed; the faults really lose samples in some
//! seeds (so the accounting of losses is exercised).

mod common;

#[test]
fn two_hundred_seeds_pass_the_checker() {
    let sc = common::scenario(common::LOSSY_RANDOM);
    let mut crashes = 0;
    let mut lost_any = 0;
    for seed in 0..200u64 {
        let r = borelink_sim::run(&sc, Some(seed)).expect("runs");
        assert!(
            r.passed,
            "seed {seed}: checker failed: {:?}\n{}",
            r.failures,
            r.to_text()
        );
        assert_eq!(r.samples_unaccounted, 0, "seed {seed}");
        assert_eq!(r.duplicates_delivered, 0, "seed {seed}");
        assert_eq!(r.frames_corrupted_undetected, 0, "seed {seed}");
        let p = &r.pushes;
        assert!(p.sent >= 8, "seed {seed}: {p:?}");
        assert_eq!(
            p.pending, 0,
            "seed {seed}: a push neither applied nor failed: {p:?}"
        );
        assert_eq!(
            p.applied + p.rejected + p.failed,
            p.sent,
            "seed {seed}: {p:?}"
        );
        assert_eq!(p.rejected, 0, "seed {seed}: {p:?}");
        crashes += r.faults.crashes;
        lost_any += u64::from(!r.samples_lost.is_empty());
    }
    // The generator really injected faults, and they really lost samples (which the
    // checker then accounted for): runs that lost nothing would not test the accounting of
    // losses. 31 of the 200 seeds lose samples today; at least 10 must.
    assert!(crashes > 50, "only {crashes} crashes over 200 seeds");
    assert!(
        lost_any >= 10,
        "only {lost_any} of 200 seeds lost any sample (and had it accounted for)"
    );
}

/// The same scenario with frame authentication on (`[net] auth = true`): the checker's exact
/// accounting still passes on every seed, nothing is refused by the tags (every station
/// holds the string's keys), and pushes still end applied or failed.
#[test]
fn fifty_seeds_with_auth_on_pass_the_checker() {
    let mut sc = common::scenario(common::LOSSY_RANDOM);
    sc.net.auth = true;
    for seed in 0..50u64 {
        let r = borelink_sim::run(&sc, Some(seed)).expect("runs");
        assert!(
            r.passed,
            "seed {seed}: checker failed: {:?}\n{}",
            r.failures,
            r.to_text()
        );
        assert_eq!(r.samples_unaccounted, 0, "seed {seed}");
        assert_eq!(r.duplicates_delivered, 0, "seed {seed}");
        assert_eq!(r.frames_corrupted_undetected, 0, "seed {seed}");
        let p = &r.pushes;
        assert_eq!(p.pending, 0, "seed {seed}: {p:?}");
        assert_eq!(
            p.applied + p.rejected + p.failed,
            p.sent,
            "seed {seed}: {p:?}"
        );
        assert!(p.applied > 0, "seed {seed}: {p:?}");
    }
    // Auth was really on: the same seed without it puts fewer bytes per frame on the air
    // (the link counter and the end-to-end tags are 2 + 8 bytes a data frame).
    let on = borelink_sim::run(&sc, Some(3)).unwrap();
    sc.net.auth = false;
    let off = borelink_sim::run(&sc, Some(3)).unwrap();
    let per_frame = |r: &borelink_sim::Report| r.frames.bytes_sent as f64 / r.frames.sent as f64;
    assert!(
        per_frame(&on) > per_frame(&off) + 1.0,
        "{} vs {}",
        per_frame(&on),
        per_frame(&off)
    );
}
