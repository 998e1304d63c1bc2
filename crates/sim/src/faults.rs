//! The fault schedule: the scenario's explicit `[[fault]]` entries plus those drawn by the
//! seeded random fault generator (`[random_faults]`), in one list ordered by start time.

use crate::scenario::{expand_faults, FaultKind, FaultSpec, RandomFaultSpec};
use rand::Rng;

/// Draw `spec.count` faults over the scenario's nodes. Node ids for crashes, outages and
/// partitions are drawn from the ids present at the start (`1..=nodes`, plus ids inserted
/// by earlier explicit inserts are not targeted); inserted nodes get fresh ids above
/// `max_id`.
pub fn generate(
    spec: &RandomFaultSpec,
    nodes: u16,
    max_id: u16,
    rng: &mut impl Rng,
) -> Vec<FaultSpec> {
    let mut out = Vec::with_capacity(spec.count as usize);
    let mut next_id = max_id.saturating_add(1);
    for _ in 0..spec.count {
        let kind = spec.kinds[rng.gen_range(0..spec.kinds.len())];
        let at_s = rng.gen_range(spec.start_s..spec.end_s);
        let duration = if spec.max_duration_s > spec.min_duration_s {
            rng.gen_range(spec.min_duration_s..=spec.max_duration_s)
        } else {
            spec.min_duration_s
        };
        let node = rng.gen_range(1..=nodes);
        let f = match kind {
            FaultKind::Crash | FaultKind::Outage | FaultKind::Partition => FaultSpec {
                node: Some(node),
                duration_s: Some(duration),
                ..FaultSpec::once(at_s, kind)
            },
            FaultKind::Loss => FaultSpec {
                duration_s: Some(duration),
                loss: Some(rng.gen_range(0.0..0.3)),
                ..FaultSpec::once(at_s, kind)
            },
            FaultKind::Insert => {
                let id = next_id;
                next_id = next_id.saturating_add(1);
                FaultSpec {
                    node: Some(id),
                    ..FaultSpec::once(at_s, kind)
                }
            }
        };
        out.push(f);
    }
    out
}

/// Explicit and generated faults ordered by start time (stable: explicit first at ties).
pub fn schedule(explicit: &[FaultSpec], generated: Vec<FaultSpec>) -> Vec<FaultSpec> {
    let mut all: Vec<FaultSpec> = expand_faults(explicit);
    all.extend(generated);
    all.sort_by(|a, b| a.at_s.total_cmp(&b.at_s));
    all
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn generation_is_seeded_and_in_bounds() {
        let spec = RandomFaultSpec {
            count: 50,
            start_s: 10.0,
            end_s: 100.0,
            kinds: vec![
                FaultKind::Crash,
                FaultKind::Outage,
                FaultKind::Partition,
                FaultKind::Loss,
                FaultKind::Insert,
            ],
            min_duration_s: 5.0,
            max_duration_s: 20.0,
        };
        let a = generate(
            &spec,
            10,
            10,
            &mut rand_chacha::ChaCha8Rng::seed_from_u64(4),
        );
        let b = generate(
            &spec,
            10,
            10,
            &mut rand_chacha::ChaCha8Rng::seed_from_u64(4),
        );
        assert_eq!(format!("{a:?}"), format!("{b:?}"));
        let mut ids = std::collections::BTreeSet::new();
        for f in &a {
            assert!((10.0..100.0).contains(&f.at_s));
            if let Some(d) = f.duration_s {
                assert!((5.0..=20.0).contains(&d));
            }
            if f.kind == FaultKind::Insert {
                assert!(f.node.unwrap() > 10 && ids.insert(f.node.unwrap()));
            } else if f.kind != FaultKind::Loss {
                assert!((1..=10).contains(&f.node.unwrap()));
            }
        }
        let s = schedule(&[], a);
        assert!(s.windows(2).all(|w| w[0].at_s <= w[1].at_s));
    }
}
