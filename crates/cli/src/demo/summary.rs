//! The demo's final report: what the gateway saw (nodes, samples stored and lost by reason,
//! frames dropped by reason), every node and triad's calibration (session, pushed version,
//! verification error before and after against the noise floor), how every push ended, and
//! how each child process ended. Printed as text or as one JSON object.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use serde::Serialize;

use super::calibrate::TriadCalibration;
use crate::calibrate::render::display_unit;

/// One node in the report.
#[derive(Debug, Clone, Default, Serialize)]
pub struct NodeSummary {
    pub id: u16,
    pub seen: bool,
    pub parent: Option<u64>,
    pub hops: Option<u64>,
    pub samples_stored: u64,
    pub samples_lost: u64,
    pub gaps: u64,
    pub duplicates: u64,
    /// Frames the node dropped (queue full, no route, retries exhausted, ...) from its last
    /// status; recovered end to end unless the samples show up in `samples_lost`.
    pub frames_dropped: u64,
    /// Push of the node's accelerometer calibration.
    pub push_id: Option<i64>,
    pub push_state: Option<String>,
    pub push_reason: Option<String>,
    pub push_version: Option<u64>,
    /// Accel parameter version the gateway lists as active at the node.
    pub active_accel_version: Option<u64>,
    /// RMS error of the raw accelerometer output at the verification stations, mg.
    pub accel_error_before_mg: Option<f64>,
    /// The same of the node's corrected output after the push.
    pub accel_error_after_mg: Option<f64>,
}

/// How a child process ended.
#[derive(Debug, Clone, Serialize)]
pub struct ProcessSummary {
    pub name: String,
    pub pid: u32,
    /// Exit code (None: killed by a signal).
    pub exit_code: Option<i32>,
    pub log: String,
}

/// The whole report.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Summary {
    pub ok: bool,
    pub nodes_expected: usize,
    pub nodes_seen: usize,
    pub samples_stored: u64,
    pub samples_lost: u64,
    pub duplicates: u64,
    pub losses_by_reason: BTreeMap<String, u64>,
    pub frames_dropped_by_reason: BTreeMap<String, u64>,
    /// Sum of the nodes' `frames_dropped`.
    pub frames_dropped_at_nodes: u64,
    /// Calibration pushes (accelerometer and gyroscope of every node) by final state.
    pub pushes_applied: usize,
    pub pushes_failed: usize,
    pub pushes_pending: usize,
    /// Worst verified corrected-accel error over the nodes after their push, mg.
    pub max_accel_error_after_mg: Option<f64>,
    pub duration_s: f64,
    /// Why the run ended: `calibrated`, `duration`, `timeout`, `signal` or `child exited`.
    pub ended_by: String,
    pub problems: Vec<String>,
    pub work_dir: String,
    pub work_dir_kept: bool,
    pub link_impairment: String,
    pub nodes: Vec<NodeSummary>,
    /// One entry per node and triad.
    pub calibration: Vec<TriadCalibration>,
    pub processes: Vec<ProcessSummary>,
}

/// Parses `name{label="value"} number` lines of a Prometheus text page into label → value.
pub fn metric_by_label(page: &str, name: &str, label: &str) -> BTreeMap<String, u64> {
    let mut out = BTreeMap::new();
    let prefix = format!("{name}{{{label}=\"");
    for line in page.lines() {
        let Some(rest) = line.strip_prefix(&prefix) else {
            continue;
        };
        let Some((key, rest)) = rest.split_once("\"}") else {
            continue;
        };
        if let Ok(v) = rest.trim().parse::<f64>() {
            if v > 0.0 {
                *out.entry(key.to_string()).or_default() += v as u64;
            }
        }
    }
    out
}

fn opt(v: Option<f64>) -> String {
    v.map(|x| format!("{x:.2} mg"))
        .unwrap_or_else(|| "-".into())
}

/// `0.213 mg` / `0.0112 deg/s` (a verification figure in its display unit).
pub fn figure(v: Option<f64>, unit: Option<&str>) -> String {
    match (v, unit) {
        (Some(x), Some(u)) => {
            let (k, shown) = display_unit(u);
            format!("{:.4} {shown}", x * k)
        }
        _ => "-".into(),
    }
}

impl Summary {
    /// The human-readable report.
    pub fn text(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "borelink demo: {} of {} nodes seen, {} samples stored, {} lost, {} duplicates discarded ({:.1} s, ended by {})",
            self.nodes_seen,
            self.nodes_expected,
            self.samples_stored,
            self.samples_lost,
            self.duplicates,
            self.duration_s,
            self.ended_by
        );
        let _ = writeln!(
            s,
            "pushes: {} applied, {} failed, {} still pending",
            self.pushes_applied, self.pushes_failed, self.pushes_pending
        );
        let _ = writeln!(s, "links: {}", self.link_impairment);
        let _ = writeln!(
            s,
            "\n node parent hops  stored  lost gaps  push            accel error before -> after"
        );
        for n in &self.nodes {
            let push = match (&n.push_state, n.push_version) {
                (Some(st), Some(v)) => format!("v{v} {st}"),
                (Some(st), None) => st.clone(),
                _ => "-".into(),
            };
            let _ = writeln!(
                s,
                " {:>4} {:>6} {:>4} {:>7} {:>5} {:>4}  {:<15} {:>10} -> {}",
                n.id,
                n.parent
                    .map(|p| p.to_string())
                    .unwrap_or_else(|| "-".into()),
                n.hops.map(|p| p.to_string()).unwrap_or_else(|| "-".into()),
                n.samples_stored,
                n.samples_lost,
                n.gaps,
                push,
                opt(n.accel_error_before_mg),
                opt(n.accel_error_after_mg),
            );
        }
        if !self.calibration.is_empty() {
            let _ = writeln!(
                s,
                "\ncalibration (verified at other stations than the plan's: raw output before, the node's corrected output after)"
            );
            let _ = writeln!(
                s,
                " node triad session version  cond  {:>16} -> {:<16} {:>16}  state",
                "error before", "after", "noise floor"
            );
            for c in &self.calibration {
                let unit = c.unit.as_deref();
                let _ = writeln!(
                    s,
                    " {:>4} {:<5} {:>7} {:>7} {:>5}  {:>16} -> {:<16} {:>16}  {}",
                    c.node,
                    c.triad,
                    c.session.map_or("-".into(), |v| v.to_string()),
                    c.version.map_or("-".into(), |v| format!("v{v}")),
                    c.condition_number.map_or("-".into(), |v| format!("{v:.1}")),
                    figure(c.error_before, unit),
                    figure(c.error_after, unit),
                    figure(c.noise_floor, unit),
                    c.state
                );
            }
        }
        if let Some(e) = self.max_accel_error_after_mg {
            let _ = writeln!(
                s,
                "\ncorrected accel error after calibration (worst node): {e:.2} mg (parameters solved from captured stations; no truth pushed)"
            );
        }
        if self.samples_lost == 0 {
            let _ = writeln!(s, "no sample lost for good");
        } else {
            let _ = writeln!(s, "samples lost for good, by reason:");
            for (k, v) in &self.losses_by_reason {
                let _ = writeln!(s, "  {k}: {v}");
            }
        }
        if !self.frames_dropped_by_reason.is_empty() {
            let list: Vec<String> = self
                .frames_dropped_by_reason
                .iter()
                .map(|(k, v)| format!("{k} {v}"))
                .collect();
            let _ = writeln!(
                s,
                "frames dropped at the gateway (recovered by retransmission): {}",
                list.join(", ")
            );
        }
        if self.frames_dropped_at_nodes > 0 {
            let _ = writeln!(
                s,
                "frames dropped at the nodes (recovered end to end): {}",
                self.frames_dropped_at_nodes
            );
        }
        for p in &self.problems {
            let _ = writeln!(s, "problem: {p}");
        }
        let _ = writeln!(
            s,
            "work dir: {}{}",
            self.work_dir,
            if self.work_dir_kept {
                " (kept: configs, keys, gateway.db, logs)"
            } else {
                " (removed)"
            }
        );
        let _ = writeln!(
            s,
            "{}",
            if self.ok {
                "result: ok"
            } else {
                "result: FAILED"
            }
        );
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_labelled_metrics() {
        let page = "# HELP x\nborelink_samples_lost_total{reason=\"ring_overflow\"} 4\n\
                    borelink_samples_lost_total{reason=\"origin_restarted\"} 0\n\
                    borelink_samples_lost_total 9\nborelink_pushes{state=\"applied\"} 5\n";
        let m = metric_by_label(page, "borelink_samples_lost_total", "reason");
        assert_eq!(m.len(), 1);
        assert_eq!(m["ring_overflow"], 4);
        assert_eq!(
            metric_by_label(page, "borelink_pushes", "state")["applied"],
            5
        );
    }

    #[test]
    fn text_names_the_failure() {
        let s = Summary {
            nodes_expected: 2,
            nodes_seen: 1,
            problems: vec!["node 2 never seen".into()],
            nodes: vec![NodeSummary {
                id: 1,
                seen: true,
                accel_error_before_mg: Some(50.0),
                accel_error_after_mg: Some(0.5),
                ..Default::default()
            }],
            calibration: vec![TriadCalibration {
                node: 1,
                triad: "gyro".into(),
                state: "done".into(),
                session: Some(7),
                version: Some(2),
                error_before: Some(1.25),
                error_after: Some(0.0112),
                noise_floor: Some(0.0101),
                unit: Some("deg/s".into()),
                ..Default::default()
            }],
            ..Default::default()
        };
        let t = s.text();
        assert!(t.contains("1.2500 deg/s -> 0.0112 deg/s"), "{t}");
        assert!(t.contains("0.0101 deg/s  done"), "{t}");
        assert!(t.contains("1 of 2 nodes seen"), "{t}");
        assert!(t.contains("problem: node 2 never seen"), "{t}");
        assert!(t.contains("50.00 mg -> 0.50 mg"), "{t}");
        assert!(t.contains("result: FAILED"), "{t}");
    }
}
