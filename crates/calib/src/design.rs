//! The design analysis: what a set of stations can determine from their truths (and
//! temperatures) alone, before anything is measured. It runs the solver's own steps on the
//! design: the input and affine-rank checks, the temperature-model decision, the column
//! scaling, SVD, condition number and rank test of the least-squares design
//! (`solve::fit_model`), and the correlated-pair search with its advice
//! (`diagnostics::correlated_pairs`), so a plan check and a solve report the same numbers.
//! Used by [`crate::plan::Plan::check`]; [`crate::solve`] runs the same functions on the
//! whitened design.

use alloc::vec;
use alloc::vec::Vec;

use crate::diagnostics::{correlated_pairs, CorrelatedPair, Warning};
use crate::solve::{check_inputs, fit_model, temperature_choice, SolveError, SolveOptions};
use crate::station::Station;

/// What a design determines.
#[derive(Debug, Clone, PartialEq)]
pub struct DesignAnalysis {
    /// Parameters determined: 12, or 24 with the temperature model.
    pub n_params: usize,
    /// 2-norm condition number of the design with unit-norm columns (equal weights).
    pub condition_number: f64,
    /// Parameter pairs with |correlation| above `opts.correlation_threshold`, with advice.
    pub correlated: Vec<CorrelatedPair>,
    /// The solver's design warnings, in its order: temperature model not fitted (and why),
    /// ill-conditioned (above `opts.condition_warning`), correlated pairs.
    pub warnings: Vec<Warning>,
}

/// Analyse the design of `stations`: only their truths and temperatures are used (means and
/// covariances are ignored; stations are weighted equally). A design the solver would
/// refuse is refused with the solver's [`SolveError`].
pub fn analyse(stations: &[Station], opts: &SolveOptions) -> Result<DesignAnalysis, SolveError> {
    // The measured values do not enter the design: use the truths as means.
    let design: Vec<Station> = stations
        .iter()
        .map(|s| Station {
            mean: s.truth,
            cov: None,
            ..s.clone()
        })
        .collect();
    check_inputs(&design)?;
    let mut warnings = Vec::new();
    let (ref_temp, try_temp) = temperature_choice(&design, opts, &mut warnings);
    // `weighted = true`: the design is analysed without the equal-weight zero-dof refusal,
    // which is about estimating noise, not about the design.
    let raw = fit_model(
        &design,
        &vec![None; design.len()],
        ref_temp,
        try_temp,
        true,
        &mut warnings,
    )?;
    if raw.condition_number > opts.condition_warning {
        warnings.push(Warning::IllConditioned {
            condition_number: raw.condition_number,
            limit: opts.condition_warning,
        });
    }
    let correlated = correlated_pairs(
        &raw.cov,
        raw.n_params,
        opts.correlation_threshold,
        &design,
        false,
    );
    for pair in &correlated {
        warnings.push(Warning::Correlated(pair.clone()));
    }
    Ok(DesignAnalysis {
        n_params: raw.n_params,
        condition_number: raw.condition_number,
        correlated,
        warnings,
    })
}
