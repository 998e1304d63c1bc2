//! Outlier stations by backward deletion.
//!
//! One bad station drags the whole fit towards itself, which inflates the residuals of good
//! stations ("swamping"). So the scan repeatedly refits, flags the station with the largest
//! studentized residual if it exceeds the threshold, removes it and refits, until no
//! station exceeds the threshold, at most a quarter of the stations are flagged, or too few
//! degrees of freedom remain. The parameters reported by the solve still use all stations;
//! the scan only decides which ones to name.
//!
//! Each station's reported normalized residual is its studentized residual in the last fit
//! that contained it: the fit where it was flagged, or the final clean fit.

use alloc::vec;
use alloc::vec::Vec;

use nalgebra::Matrix3;

use crate::diagnostics::studentized;
use crate::solve::{RawFit, SolveError};
use crate::station::Station;

/// `whiten` of the stations (`None` for equal weights), the fit of `full`'s model to a
/// subset of them.
pub(crate) type Refit<'a> =
    dyn Fn(&[Station], &[Option<Matrix3<f64>>]) -> Result<RawFit, SolveError> + 'a;

/// Backward deletion over `stations` (whitening factors `whiten`), starting from the fit of
/// all of them, `full`; `refit` fits a subset with the same model.
pub(crate) fn scan(
    stations: &[Station],
    whiten: &[Option<Matrix3<f64>>],
    weighted: bool,
    threshold: f64,
    full: &RawFit,
    refit: &Refit<'_>,
) -> (Vec<Option<f64>>, Vec<bool>) {
    let n = stations.len();
    let (mut normalized, mut level) = studentized(stations, full, weighted, threshold);
    let mut flags = vec![false; n];
    let mut active: Vec<usize> = (0..n).collect();
    let mut current = normalized.clone();
    let max_flags = (n / 4).max(1);
    for _ in 0..max_flags {
        // `current[k]` belongs to `active[k]`.
        let (worst_k, worst) =
            current.iter().enumerate().fold(
                (0, 0.0f64),
                |acc, (k, v)| if *v > acc.1 { (k, *v) } else { acc },
            );
        if worst.is_nan() || worst <= level {
            break;
        }
        let idx = active[worst_k];
        flags[idx] = true;
        normalized[idx] = worst;
        active.remove(worst_k);
        let p = full.n_params;
        if active.len() < 5 || 3 * active.len() < p + 4 {
            break;
        }
        let sub: Vec<Station> = active.iter().map(|&i| stations[i].clone()).collect();
        let subw: Vec<Option<Matrix3<f64>>> = active.iter().map(|&i| whiten[i]).collect();
        let Ok(refit) = refit(&sub, &subw) else {
            break;
        };
        (current, level) = studentized(&sub, &refit, weighted, threshold);
        for (k, &i) in active.iter().enumerate() {
            normalized[i] = current[k];
        }
    }
    if level.is_infinite() {
        return (vec![None; n], flags);
    }
    (normalized.into_iter().map(Some).collect(), flags)
}
