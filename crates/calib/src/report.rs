//! The solver's report as data: the one JSON shape of a solve, written by `borelink solve
//! --json`, stored with a calibration session by the gateway and printed by `borelink
//! calibrate --json` (its keys are a contract, listed in `docs/calibration.md`).
//!
//! Non-finite numbers (a condition number of a degenerate design, say) are written as JSON
//! `null`: the scalar fields that can be non-finite are `Option<f64>`.

use alloc::string::{String, ToString};
use alloc::vec::Vec;

use crate::linalg::{Mat3, Vec3};
use crate::solve::Solution;

/// One station's line of the report.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ReportStation {
    /// Station label.
    pub station: String,
    /// Samples behind the station mean.
    pub n: usize,
    /// Truth used.
    pub truth: Vec3,
    /// `mean − prediction`, measurement units.
    pub residual: Vec3,
    /// Largest |studentized residual| (`None`: too few degrees of freedom to test).
    pub normalized: Option<f64>,
    /// Flagged as an outlier.
    pub outlier: bool,
    /// Station temperature, °C.
    pub temp_c: Option<f64>,
    /// Orientation refinement: the estimated rotation of the truth direction, degrees
    /// (rotation vector in the sensor frame, perpendicular to the truth).
    #[serde(default)]
    pub orientation_errors_deg: Option<Vec3>,
    /// Orientation refinement: posterior σ of the least determined tilt direction, degrees.
    #[serde(default)]
    pub orientation_std_deg: Option<f64>,
    /// Orientation refinement: the data determine this station's orientation error.
    #[serde(default)]
    pub orientation_identifiable: Option<bool>,
    /// Known-angle solve: the station's rotation vector, degrees (zero for a static one).
    #[serde(default)]
    pub angle_deg: Option<Vec3>,
    /// Known-angle solve: the span of the station's sample times, s.
    #[serde(default)]
    pub duration_s: Option<f64>,
    /// Known-angle solve: `∫meas dt − (M·θ + b·T)`, degrees (the residual over the
    /// station's duration).
    #[serde(default)]
    pub residual_deg: Option<Vec3>,
}

/// A strongly correlated parameter pair in the report.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ReportCorrelation {
    /// First parameter, e.g. `b_z`.
    pub a: String,
    /// Second parameter, e.g. `M_zz`.
    pub b: String,
    /// Their correlation.
    pub correlation: Option<f64>,
    /// Which stations would separate them.
    pub advice: String,
}

/// The solver's report (see the module doc). Key names are a contract.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SolveReport {
    /// 12 or 24.
    pub n_params: usize,
    /// Stations weighted by their covariances.
    pub weighted: bool,
    /// `M0`, row-major (row = sensor axis).
    pub m: Mat3,
    /// `b0`.
    pub b: Vec3,
    /// σ of `M0`.
    pub m_std: Mat3,
    /// σ of `b0`.
    pub b_std: Vec3,
    /// Temperature terms estimated.
    pub temperature_fitted: bool,
    /// Reference temperature of the temperature terms, °C.
    pub ref_temp_c: Option<f64>,
    /// Condition number of the column-scaled design.
    pub condition_number: Option<f64>,
    /// RMS of the station-mean residuals, measurement units.
    pub residual_rms: Option<f64>,
    /// Sum of squared whitened residuals.
    pub chi2: Option<f64>,
    /// `chi2 / dof`.
    pub reduced_chi2: Option<f64>,
    /// Degrees of freedom.
    pub dof: usize,
    /// Equal weights: degrees of freedom of each axis' regression (Student-t errors).
    #[serde(default)]
    pub dof_per_axis: Option<usize>,
    /// Poor weighted fit: the factor `√(χ²/dof)` the standard errors were scaled by.
    #[serde(default)]
    pub std_scale: Option<f64>,
    /// The orientation errors were estimated (`stations[].orientation_errors_deg`).
    #[serde(default)]
    pub orientation_refined: bool,
    /// The orientation prior σ, degrees (when refined).
    #[serde(default)]
    pub orientation_prior_deg: Option<f64>,
    /// Every station's orientation error is identifiable (when refined).
    #[serde(default)]
    pub orientation_identifiable: Option<bool>,
    /// A known-angle gyroscope solve ([`crate::known_angle`]): each station's truth is the
    /// mean rate `θ/T` of its turn, and `stations[]` carry `angle_deg`, `duration_s` and
    /// `residual_deg`.
    #[serde(default)]
    pub known_angle: bool,
    /// Equal weights: per-axis noise estimate.
    pub noise_estimate: Option<Vec3>,
    /// Strongly correlated pairs.
    pub correlated: Vec<ReportCorrelation>,
    /// Per-station residuals.
    pub stations: Vec<ReportStation>,
    /// Everything the user should know about the fit (and its input).
    pub warnings: Vec<String>,
    /// `Mt` (only with temperature terms).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub m_per_c: Option<Mat3>,
    /// `bt` (only with temperature terms).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub b_per_c: Option<Vec3>,
    /// σ of `Mt`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub m_per_c_std: Option<Mat3>,
    /// σ of `bt`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub b_per_c_std: Option<Vec3>,
}

/// `Some(v)` if `v` is finite, else `None` (JSON `null`).
fn finite(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

impl SolveReport {
    /// The report of a solution: its numbers (non-finite scalars as `None`), its stations and
    /// correlated pairs, and its warnings followed by `extra_warnings` (e.g. notes from
    /// reading the input). The temperature terms are present only when they were fitted.
    pub fn from_solution(sol: &Solution, extra_warnings: &[String]) -> SolveReport {
        let orient = sol.orientation.as_ref();
        let stations = sol
            .stations
            .iter()
            .enumerate()
            .map(|(i, s)| {
                let o = orient.and_then(|o| o.stations.get(i));
                ReportStation {
                    station: s.label.clone(),
                    n: s.n,
                    truth: s.truth,
                    residual: s.residual,
                    normalized: s.normalized.and_then(finite),
                    outlier: s.outlier,
                    temp_c: s.temp_c.and_then(finite),
                    orientation_errors_deg: o.map(|o| o.rotation_deg),
                    orientation_std_deg: o.and_then(|o| finite(o.std_deg)),
                    orientation_identifiable: o.map(|o| o.identifiable),
                    angle_deg: None,
                    duration_s: None,
                    residual_deg: None,
                }
            })
            .collect();
        let correlated = sol
            .correlated
            .iter()
            .map(|p| ReportCorrelation {
                a: p.a.clone(),
                b: p.b.clone(),
                correlation: finite(p.correlation),
                advice: p.advice.clone(),
            })
            .collect();
        let mut warnings: Vec<String> = sol.warnings.iter().map(|w| w.to_string()).collect();
        warnings.extend(extra_warnings.iter().cloned());
        let t = sol.temperature_fitted;
        SolveReport {
            n_params: sol.n_params,
            weighted: sol.weighted,
            m: sol.params.m,
            b: sol.params.b,
            m_std: sol.std.m,
            b_std: sol.std.b,
            temperature_fitted: sol.temperature_fitted,
            ref_temp_c: finite(sol.params.ref_temp_c),
            condition_number: finite(sol.condition_number),
            residual_rms: finite(sol.residual_rms),
            chi2: finite(sol.chi2),
            reduced_chi2: finite(sol.reduced_chi2()),
            dof: sol.dof,
            dof_per_axis: sol.dof_per_axis,
            std_scale: sol.std_scale.and_then(finite),
            orientation_refined: orient.is_some(),
            orientation_prior_deg: orient.map(|o| o.prior_deg),
            orientation_identifiable: orient.map(|o| o.identifiable),
            known_angle: false,
            noise_estimate: sol.noise_estimate,
            correlated,
            stations,
            warnings,
            m_per_c: t.then_some(sol.params.m_per_c),
            b_per_c: t.then_some(sol.params.b_per_c),
            m_per_c_std: t.then_some(sol.std.m_per_c),
            b_per_c_std: t.then_some(sol.std.b_per_c),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::solve::{solve, SolveOptions};
    use crate::station::Station;
    use crate::truth::{gravity_truth, STANDARD_GRAVITY};
    use alloc::format;
    use alloc::vec;

    /// Six tilts and two corners of a sensor with a known bias, each mean off by a little.
    fn solution() -> Solution {
        let poses = [
            (0.0, 0.0),
            (0.0, 180.0),
            (90.0, 0.0),
            (-90.0, 0.0),
            (0.0, 90.0),
            (0.0, -90.0),
            (35.0, 45.0),
            (-35.0, -135.0),
        ];
        let stations: Vec<Station> = poses
            .iter()
            .enumerate()
            .map(|(i, &(p, r))| {
                let t = gravity_truth(p, r, STANDARD_GRAVITY);
                let e = 1e-3 * (i as f64 - 3.5);
                Station::from_mean(
                    format!("s{i}"),
                    t,
                    [t[0] + 0.1 + e, t[1] - 0.2 - e, t[2] + 0.3 + 0.5 * e],
                )
            })
            .collect();
        solve(&stations, &SolveOptions::default()).unwrap()
    }

    #[test]
    fn the_report_carries_the_solution_and_the_extra_warnings() {
        let sol = solution();
        let r = SolveReport::from_solution(&sol, &[String::from("3 rows skipped")]);
        assert_eq!(r.n_params, 12);
        assert!(!r.weighted);
        assert_eq!(
            (r.m, r.b, r.m_std, r.b_std),
            (sol.params.m, sol.params.b, sol.std.m, sol.std.b)
        );
        assert!((r.b[2] - 0.3).abs() < 0.01, "{:?}", r.b);
        assert_eq!(r.condition_number, Some(sol.condition_number));
        assert_eq!(r.residual_rms, Some(sol.residual_rms));
        assert_eq!(r.reduced_chi2, Some(sol.reduced_chi2()));
        assert_eq!(r.dof, 12);
        assert_eq!(r.noise_estimate, sol.noise_estimate);
        assert_eq!(r.stations.len(), 8);
        assert_eq!(r.stations[7].station, "s7");
        assert_eq!(r.stations[7].residual, sol.stations[7].residual);
        let mut want: Vec<String> = sol.warnings.iter().map(|w| w.to_string()).collect();
        want.push(String::from("3 rows skipped"));
        assert_eq!(r.warnings, want);
        assert!(!r.warnings[0].is_empty());
        assert_eq!((r.m_per_c, r.b_per_c_std), (None, None));
    }

    #[test]
    fn reports_stored_before_issue_12_still_read() {
        let r = SolveReport::from_solution(&solution(), &[]);
        assert_eq!(r.dof_per_axis, Some(4));
        let mut v = serde_json::to_value(&r).unwrap();
        let o = v.as_object_mut().unwrap();
        for k in [
            "dof_per_axis",
            "std_scale",
            "orientation_refined",
            "orientation_prior_deg",
            "orientation_identifiable",
        ] {
            assert!(o.remove(k).is_some(), "{k}");
        }
        for st in o.get_mut("stations").unwrap().as_array_mut().unwrap() {
            let so = st.as_object_mut().unwrap();
            for k in [
                "orientation_errors_deg",
                "orientation_std_deg",
                "orientation_identifiable",
            ] {
                assert!(so.remove(k).is_some(), "{k}");
            }
        }
        let back: SolveReport = serde_json::from_value(v).unwrap();
        assert!(!back.orientation_refined);
        assert_eq!((back.dof_per_axis, back.std_scale), (None, None));
        assert_eq!(back.stations[0].orientation_errors_deg, None);
        assert_eq!(back.m, r.m);
    }

    #[test]
    fn non_finite_numbers_become_none() {
        let mut sol = solution();
        sol.condition_number = f64::INFINITY;
        sol.residual_rms = f64::NAN;
        sol.chi2 = f64::NAN;
        sol.params.ref_temp_c = f64::NAN;
        sol.stations[0].normalized = Some(f64::NAN);
        sol.stations[1].temp_c = Some(f64::INFINITY);
        sol.correlated = vec![crate::diagnostics::CorrelatedPair {
            a: String::from("b_z"),
            b: String::from("M_zz"),
            correlation: f64::NAN,
            advice: String::from("tilt"),
        }];
        let r = SolveReport::from_solution(&sol, &[]);
        assert_eq!(r.condition_number, None);
        assert_eq!(r.residual_rms, None);
        assert_eq!((r.chi2, r.reduced_chi2), (None, None));
        assert_eq!(r.ref_temp_c, None);
        assert_eq!(r.stations[0].normalized, None);
        assert_eq!(r.stations[1].temp_c, None);
        assert_eq!(r.correlated[0].correlation, None);
        assert_eq!(r.correlated[0].a, "b_z");
        // Temperature terms appear with the fit.
        sol.temperature_fitted = true;
        let r = SolveReport::from_solution(&sol, &[]);
        assert_eq!(r.m_per_c, Some(sol.params.m_per_c));
        assert_eq!(r.b_per_c_std, Some(sol.std.b_per_c));
    }
}
