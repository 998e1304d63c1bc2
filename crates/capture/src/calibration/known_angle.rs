//! A known-angle session's solve input: the captured stations of a plan with turns as the
//! [`TurnRecord`]s `borelink_calib::solve_known_angle` takes. A turn carries its own
//! record ([`CapturedStation::turn`]); a still station (truth 0) becomes a static record
//! from its mean, covariance and count, its span `(n − 1)/rate` (used only for its
//! residual in degrees).

use alloc::vec::Vec;

use borelink_calib::known_angle::TurnRecord;

use crate::station::CapturedStation;

/// The records of `stations`, in order; `rate_hz` is the node's sample rate.
pub(super) fn records(stations: &[CapturedStation], rate_hz: f64) -> Vec<TurnRecord> {
    stations
        .iter()
        .map(|c| match &c.turn {
            Some(r) => (**r).clone(),
            None => {
                let st = &c.station;
                // n ≤ u32::MAX: exact in f64.
                let duration_s = st.n.saturating_sub(1) as f64 / rate_hz;
                let dt = 1.0 / rate_hz;
                TurnRecord {
                    label: st.label.clone(),
                    angle_deg: [0.0; 3],
                    n: st.n,
                    duration_s,
                    integral: core::array::from_fn(|k| st.mean[k] * duration_s),
                    // Trapezoid weights of evenly spaced samples: dt/2 at the ends, dt
                    // inside.
                    sum_w2: if st.n >= 2 {
                        (st.n - 2) as f64 * dt * dt + 0.5 * dt * dt
                    } else {
                        0.0
                    },
                    mean: st.mean,
                    cov: st.cov,
                }
            }
        })
        .collect()
}
