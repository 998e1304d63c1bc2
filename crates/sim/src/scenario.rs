//! Scenario files: the TOML format (`docs/simulation.md` documents every key), parsing with
//! unknown keys rejected by name, and validation of values with clear errors.

use serde::Deserialize;

/// An error in a scenario file: a parse error (with toml's line/column and the offending
/// key) or a value that parsed but makes no sense.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    #[error("scenario parse error: {0}")]
    Parse(#[from] toml::de::Error),
    #[error("scenario: {0}")]
    Invalid(String),
}

fn invalid<T>(msg: impl Into<String>) -> Result<T, ScenarioError> {
    Err(ScenarioError::Invalid(msg.into()))
}

/// A whole scenario.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Free-form name shown in the report.
    #[serde(default)]
    pub name: Option<String>,
    /// Seed of every random stream (channel, sensor noise, random faults).
    #[serde(default)]
    pub seed: u64,
    /// Simulated time, seconds.
    pub duration_s: f64,
    pub string: StringSpec,
    #[serde(default)]
    pub link: LinkSpec,
    #[serde(default)]
    pub traffic: TrafficSpec,
    #[serde(default)]
    pub net: NetSpec,
    #[serde(default)]
    pub fault: Vec<FaultSpec>,
    #[serde(default)]
    pub push: Vec<PushSpec>,
    /// Seeded random fault generator (added to the explicit `[[fault]]` list).
    #[serde(default)]
    pub random_faults: Option<RandomFaultSpec>,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StringSpec {
    /// Node ids `1..=nodes`, node 1 nearest the surface.
    pub nodes: u16,
    pub spacing_m: f64,
    pub radio_range_m: f64,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinkSpec {
    #[serde(default = "d_bit_rate")]
    pub bit_rate_bps: u32,
    #[serde(default = "d_latency")]
    pub latency_ms: f64,
    /// Frame loss probability, per frame and per receiver.
    #[serde(default)]
    pub loss: f64,
    #[serde(default)]
    pub bit_error_rate: f64,
    /// `"collision-free"` (default: every transmitter has the air to itself) or `"shared"`
    /// (one channel: overlapping frames collide at a receiver, half duplex; `air`).
    #[serde(default)]
    pub medium: MediumKind,
    /// Shared medium: a frame overlapped by others survives if its power beats their sum
    /// by this many dB (absent: every overlap destroys both).
    #[serde(default)]
    pub capture_db: Option<f64>,
    /// Shared medium: received power ∝ distance^-n (default 3).
    #[serde(default)]
    pub path_loss_exponent: Option<f64>,
}

/// The medium model (`[link] medium`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum MediumKind {
    #[default]
    CollisionFree,
    Shared,
}

impl MediumKind {
    /// The stable name (scenario files, reports).
    pub fn as_str(self) -> &'static str {
        match self {
            MediumKind::CollisionFree => "collision-free",
            MediumKind::Shared => "shared",
        }
    }
}

fn d_bit_rate() -> u32 {
    57_600
}
fn d_latency() -> f64 {
    5.0
}

impl Default for LinkSpec {
    fn default() -> Self {
        LinkSpec {
            bit_rate_bps: d_bit_rate(),
            latency_ms: d_latency(),
            loss: 0.0,
            bit_error_rate: 0.0,
            medium: MediumKind::CollisionFree,
            capture_db: None,
            path_loss_exponent: None,
        }
    }
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrafficSpec {
    #[serde(default = "d_rate")]
    pub sample_rate_hz: u16,
    #[serde(default = "d_spf")]
    pub samples_per_frame: u16,
    /// Period of the nodes' status reports (the machine's `status_interval`; the owner
    /// refreshes the status template as often). 0 = the machine's default, no template.
    #[serde(default = "d_status")]
    pub status_interval_s: f64,
    /// Time the owner model takes to validate and persist a parameter set.
    #[serde(default)]
    pub param_apply_delay_ms: f64,
    /// Sensors stop producing at this time (lets the backlog drain before the end).
    #[serde(default)]
    pub stop_s: Option<f64>,
}

fn d_rate() -> u16 {
    20
}
fn d_spf() -> u16 {
    10
}
fn d_status() -> f64 {
    10.0
}

impl Default for TrafficSpec {
    fn default() -> Self {
        TrafficSpec {
            sample_rate_hz: d_rate(),
            samples_per_frame: d_spf(),
            status_interval_s: d_status(),
            param_apply_delay_ms: 0.0,
            stop_s: None,
        }
    }
}

/// Overrides of the protocol machines' tunables (absent = the net crate's default).
#[derive(Clone, Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NetSpec {
    pub ring_capacity_samples: Option<usize>,
    pub uplink_queue_bytes: Option<usize>,
    pub downlink_queue_bytes: Option<usize>,
    pub beacon_interval_s: Option<f64>,
    pub parent_timeout_s: Option<f64>,
    pub max_link_retries: Option<u8>,
    pub push_deadline_s: Option<f64>,
    pub e2e_ack_interval_s: Option<f64>,
    pub reorder_capacity_samples: Option<usize>,
    /// Bound on each machine's downward route table (node and gateway; default 256): a
    /// string longer than it makes the shallow relays forget routes to deep nodes.
    pub route_capacity: Option<usize>,
    /// Frame authentication on (docs/security.md): the gateway holds a master key derived
    /// from the seed, every node its derived keys. Off by default (today's wire bytes).
    #[serde(default)]
    pub auth: bool,
    /// Medium access of every station: `"none"` (default) or `"csma"` (`borelink_net::Mac`).
    #[serde(default)]
    pub mac: Option<String>,
    /// `mac = "schedule"`: phases per cycle (default: radio range in slots + 2).
    #[serde(default)]
    pub mac_period: Option<u8>,
    /// `mac = "schedule"`: one phase, ms (default: 1000 bytes' air time).
    #[serde(default)]
    pub mac_phase_ms: Option<f64>,
}

impl NetSpec {
    /// The MAC named by `mac` (validated).
    pub fn mac_kind(&self) -> Result<borelink_net::MacKind, ScenarioError> {
        match &self.mac {
            None => Ok(borelink_net::MacKind::None),
            Some(name) => borelink_net::MacKind::from_name(name).map_or_else(
                || {
                    invalid(format!(
                        "net.mac must be \"none\", \"csma\" or \"schedule\", got {name:?}"
                    ))
                },
                Ok,
            ),
        }
    }
}

/// Kinds of fault.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FaultKind {
    Crash,
    Outage,
    Partition,
    Loss,
    Insert,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FaultSpec {
    pub at_s: f64,
    pub kind: FaultKind,
    /// crash/outage: the node; insert: the new node's id; partition: cut just below it.
    pub node: Option<u16>,
    pub duration_s: Option<f64>,
    /// loss: the new per-frame loss rate.
    pub loss: Option<f64>,
    /// partition: the depth of the cut (alternative to `node`).
    pub depth_m: Option<f64>,
    /// Repeat the fault this often (with `repeat_count`); an insert repeated gets the ids
    /// `node`, `node + 1`, ...
    #[serde(default)]
    pub repeat_every_s: Option<f64>,
    /// Total occurrences including the first (default 1).
    #[serde(default)]
    pub repeat_count: Option<u32>,
}

impl FaultSpec {
    /// A single occurrence at `at_s`.
    pub fn once(at_s: f64, kind: FaultKind) -> Self {
        FaultSpec {
            at_s,
            kind,
            node: None,
            duration_s: None,
            loss: None,
            depth_m: None,
            repeat_every_s: None,
            repeat_count: None,
        }
    }
}

/// Expand repeated faults into single occurrences, in file order.
pub fn expand_faults(faults: &[FaultSpec]) -> Vec<FaultSpec> {
    let mut out = Vec::new();
    for f in faults {
        let n = f.repeat_count.unwrap_or(1).max(1);
        let every = f.repeat_every_s.unwrap_or(0.0);
        for k in 0..n {
            let mut g = f.clone();
            g.at_s = f.at_s + every * f64::from(k);
            g.repeat_every_s = None;
            g.repeat_count = None;
            if f.kind == FaultKind::Insert {
                g.node = f
                    .node
                    .map(|id| id.saturating_add(k.min(u32::from(u16::MAX)) as u16));
            }
            out.push(g);
        }
    }
    out
}

/// Which nodes a push goes to.
#[derive(Clone, Debug, Deserialize)]
#[serde(untagged)]
pub enum NodeSel {
    One(u16),
    Word(String),
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PushSpec {
    /// First (or only) push time; default 0 with `every_s`.
    pub at_s: Option<f64>,
    /// Repeat period; absent = once.
    pub every_s: Option<f64>,
    /// Last repeat no later than this (default: the scenario's end).
    pub until_s: Option<f64>,
    /// A node id or "all" (every node present at push time).
    pub node: Option<NodeSel>,
    /// Alternatively a list of node ids.
    pub nodes: Option<Vec<u16>>,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RandomFaultSpec {
    /// How many faults to draw.
    pub count: u32,
    /// Faults start in `[start_s, end_s)`.
    pub start_s: f64,
    pub end_s: f64,
    /// Kinds to draw from (uniformly); `insert` and `loss` allowed too.
    #[serde(default = "d_kinds")]
    pub kinds: Vec<FaultKind>,
    /// Durations drawn uniformly in `[min_duration_s, max_duration_s]`.
    #[serde(default = "d_min_dur")]
    pub min_duration_s: f64,
    #[serde(default = "d_max_dur")]
    pub max_duration_s: f64,
}

fn d_kinds() -> Vec<FaultKind> {
    vec![FaultKind::Crash, FaultKind::Outage, FaultKind::Partition]
}
fn d_min_dur() -> f64 {
    5.0
}
fn d_max_dur() -> f64 {
    60.0
}

/// Which nodes a resolved push targets.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Targets {
    All,
    List(Vec<u16>),
}

/// Seconds to integer microseconds (values validated finite and non-negative first).
pub fn us(s: f64) -> u64 {
    (s * 1e6).round() as u64
}

/// Largest time (or distance) a scenario may state, in its own unit (s, ms or m): 1e9 keeps
/// every sum of them far inside the virtual clock's `u64` microseconds (a `latency_ms = 1e20`
/// would wrap it).
pub const MAX_TIME_VALUE: f64 = 1e9;

fn check_time(what: &str, v: f64) -> Result<(), ScenarioError> {
    borelink_config::check::non_negative(what, v)
        .map_err(|e| ScenarioError::Invalid(e.to_string()))?;
    if v > MAX_TIME_VALUE {
        return invalid(format!(
            "{what} must be at most {MAX_TIME_VALUE:e}, got {v:e}"
        ));
    }
    Ok(())
}

fn check_prob(what: &str, v: f64) -> Result<(), ScenarioError> {
    borelink_config::check::probability(what, v).map_err(|e| ScenarioError::Invalid(e.to_string()))
}

impl Scenario {
    /// Parse and validate a scenario from TOML text.
    pub fn from_toml(text: &str) -> Result<Scenario, ScenarioError> {
        let s: Scenario = toml::from_str(text)?;
        s.validate()?;
        Ok(s)
    }

    /// Check every value; called by [`Scenario::from_toml`].
    pub fn validate(&self) -> Result<(), ScenarioError> {
        check_time("duration_s", self.duration_s)?;
        if self.duration_s <= 0.0 || self.duration_s > 30.0 * 86_400.0 {
            return invalid("duration_s must be in (0, 2592000]");
        }
        let st = &self.string;
        if st.nodes == 0 || st.nodes > 1000 {
            return invalid(format!(
                "string.nodes must be in 1..=1000, got {}",
                st.nodes
            ));
        }
        if !(st.spacing_m.is_finite() && st.spacing_m > 0.0) {
            return invalid("string.spacing_m must be > 0");
        }
        if !(st.radio_range_m.is_finite() && st.radio_range_m >= st.spacing_m) {
            return invalid(format!(
                "string.radio_range_m ({}) must be >= spacing_m ({}): nodes must hear their neighbour",
                st.radio_range_m, st.spacing_m
            ));
        }
        let l = &self.link;
        if l.bit_rate_bps < 100 {
            return invalid("link.bit_rate_bps must be >= 100");
        }
        check_time("link.latency_ms", l.latency_ms)?;
        check_prob("link.loss", l.loss)?;
        if l.loss >= 1.0 {
            return invalid("link.loss must be < 1");
        }
        check_prob("link.bit_error_rate", l.bit_error_rate)?;
        if l.bit_error_rate > 1e-2 {
            return invalid("link.bit_error_rate must be <= 0.01");
        }
        if let Some(db) = l.capture_db {
            if !(db.is_finite() && (0.0..=100.0).contains(&db)) {
                return invalid(format!("link.capture_db must be in [0, 100], got {db}"));
            }
        }
        if let Some(n) = l.path_loss_exponent {
            if !(n.is_finite() && (1.0..=10.0).contains(&n)) {
                return invalid(format!(
                    "link.path_loss_exponent must be in [1, 10], got {n}"
                ));
            }
        }
        if l.medium != MediumKind::Shared
            && (l.capture_db.is_some() || l.path_loss_exponent.is_some())
        {
            return invalid("link.capture_db and link.path_loss_exponent need medium = \"shared\"");
        }
        self.net.mac_kind()?;
        if self.net.mac_period == Some(0) {
            return invalid("net.mac_period must be >= 1");
        }
        if let Some(ms) = self.net.mac_phase_ms {
            check_time("net.mac_phase_ms", ms)?;
            if ms < 0.01 {
                return invalid("net.mac_phase_ms must be >= 0.01");
            }
        }
        let t = &self.traffic;
        if t.sample_rate_hz == 0 || t.sample_rate_hz > 10_000 {
            return invalid("traffic.sample_rate_hz must be in 1..=10000");
        }
        let max_spf = borelink_proto::MAX_SAMPLES_PER_BATCH;
        if t.samples_per_frame == 0 || usize::from(t.samples_per_frame) > max_spf {
            return invalid(format!(
                "traffic.samples_per_frame must be in 1..={max_spf}, got {}",
                t.samples_per_frame
            ));
        }
        if let Some(v) = t.stop_s {
            check_time("traffic.stop_s", v)?;
        }
        check_time("traffic.status_interval_s", t.status_interval_s)?;
        check_time("traffic.param_apply_delay_ms", t.param_apply_delay_ms)?;
        let n = &self.net;
        for (k, v) in [
            ("net.beacon_interval_s", n.beacon_interval_s),
            ("net.parent_timeout_s", n.parent_timeout_s),
            ("net.push_deadline_s", n.push_deadline_s),
            ("net.e2e_ack_interval_s", n.e2e_ack_interval_s),
        ] {
            if let Some(v) = v {
                check_time(k, v)?;
                if v == 0.0 {
                    return invalid(format!("{k} must be > 0"));
                }
            }
        }
        if n.route_capacity == Some(0) {
            return invalid("net.route_capacity must be >= 1");
        }
        let mut ids: Vec<u16> = (1..=st.nodes).collect();
        for (i, f) in self.fault.iter().enumerate() {
            if let Some(e) = f.repeat_every_s {
                check_time(&format!("fault #{}: repeat_every_s", i + 1), e)?;
                if e <= 0.0 {
                    return invalid(format!("fault #{}: repeat_every_s must be > 0", i + 1));
                }
            }
            if f.repeat_count.is_some_and(|c| c > 10_000) {
                return invalid(format!("fault #{}: repeat_count must be <= 10000", i + 1));
            }
            if f.repeat_count.is_some_and(|c| c > 1) && f.repeat_every_s.is_none() {
                return invalid(format!(
                    "fault #{}: repeat_count needs repeat_every_s",
                    i + 1
                ));
            }
        }
        let expanded = expand_faults(&self.fault);
        let mut faults: Vec<&FaultSpec> = expanded.iter().collect();
        faults.sort_by(|a, b| a.at_s.total_cmp(&b.at_s));
        for f in &expanded {
            let w = format!("fault ({:?} at {} s)", f.kind, f.at_s);
            check_time(&format!("{w}: at_s"), f.at_s)?;
            if let Some(d) = f.duration_s {
                check_time(&format!("{w}: duration_s"), d)?;
            }
            match f.kind {
                FaultKind::Crash | FaultKind::Outage => {
                    if f.node.is_none() || f.duration_s.is_none() {
                        return invalid(format!("{w}: needs `node` and `duration_s`"));
                    }
                }
                FaultKind::Partition => {
                    if f.duration_s.is_none() || (f.node.is_none() == f.depth_m.is_none()) {
                        return invalid(format!(
                            "{w}: needs `duration_s` and exactly one of `node` or `depth_m`"
                        ));
                    }
                    if let Some(d) = f.depth_m {
                        check_time(&format!("{w}: depth_m"), d)?;
                    }
                }
                FaultKind::Loss => match f.loss {
                    Some(p) => {
                        check_prob(&format!("{w}: loss"), p)?;
                        if p >= 1.0 {
                            return invalid(format!("{w}: loss must be < 1"));
                        }
                    }
                    None => return invalid(format!("{w}: needs `loss`")),
                },
                FaultKind::Insert => {
                    let Some(id) = f.node else {
                        return invalid(format!("{w}: needs `node` (the new node's id)"));
                    };
                    if id == 0 {
                        return invalid(format!("{w}: node id 0 is the gateway"));
                    }
                    if f.duration_s.is_some() {
                        return invalid(format!("{w}: insert takes no duration_s"));
                    }
                }
            }
        }
        // Node ids referenced must exist at the time (inserts add ids in time order).
        for f in faults {
            if f.kind == FaultKind::Insert {
                let id = f.node.unwrap_or(0);
                if ids.contains(&id) {
                    return invalid(format!(
                        "insert at {} s: node id {id} already exists",
                        f.at_s
                    ));
                }
                ids.push(id);
            }
        }
        for f in &expanded {
            if matches!(
                f.kind,
                FaultKind::Crash | FaultKind::Outage | FaultKind::Partition
            ) {
                if let Some(id) = f.node {
                    if !ids.contains(&id) {
                        return invalid(format!(
                            "{:?} fault at {} s: unknown node {id}",
                            f.kind, f.at_s
                        ));
                    }
                }
            }
        }
        for (i, p) in self.push.iter().enumerate() {
            let w = format!("push #{}", i + 1);
            if p.at_s.is_none() && p.every_s.is_none() {
                return invalid(format!("{w}: needs `at_s` or `every_s`"));
            }
            if let Some(v) = p.at_s {
                check_time(&format!("{w}: at_s"), v)?;
            }
            if let Some(v) = p.until_s {
                check_time(&format!("{w}: until_s"), v)?;
            }
            if let Some(v) = p.every_s {
                check_time(&format!("{w}: every_s"), v)?;
                if v < 0.001 {
                    return invalid(format!("{w}: every_s must be >= 0.001"));
                }
            }
            match self.push_targets(p) {
                Ok(Targets::List(l)) => {
                    for id in l {
                        if !ids.contains(&id) {
                            return invalid(format!("{w}: unknown node {id}"));
                        }
                    }
                }
                Ok(Targets::All) => {}
                Err(e) => return Err(e),
            }
        }
        if let Some(r) = &self.random_faults {
            check_time("random_faults.start_s", r.start_s)?;
            check_time("random_faults.end_s", r.end_s)?;
            check_time("random_faults.min_duration_s", r.min_duration_s)?;
            check_time("random_faults.max_duration_s", r.max_duration_s)?;
            if r.end_s <= r.start_s || r.max_duration_s < r.min_duration_s {
                return invalid(
                    "random_faults: need start_s < end_s and min_duration_s <= max_duration_s",
                );
            }
            if r.kinds.is_empty() {
                return invalid("random_faults.kinds must not be empty");
            }
            if r.count > 10_000 {
                return invalid("random_faults.count must be <= 10000");
            }
        }
        Ok(())
    }

    /// The targets of one `[[push]]` entry.
    pub fn push_targets(&self, p: &PushSpec) -> Result<Targets, ScenarioError> {
        match (&p.node, &p.nodes) {
            (Some(_), Some(_)) => invalid("push: give `node` or `nodes`, not both"),
            (None, None) => invalid("push: needs `node` (an id or \"all\") or `nodes`"),
            (Some(NodeSel::One(id)), None) => Ok(Targets::List(vec![*id])),
            (Some(NodeSel::Word(w)), None) if w == "all" => Ok(Targets::All),
            (Some(NodeSel::Word(w)), None) => {
                invalid(format!("push: node must be an id or \"all\", got {w:?}"))
            }
            (None, Some(l)) if l.is_empty() => invalid("push: `nodes` is empty"),
            (None, Some(l)) => Ok(Targets::List(l.clone())),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const EXAMPLE: &str = r#"
seed = 7
duration_s = 3600

[string]
nodes = 20
spacing_m = 30
radio_range_m = 65

[link]
bit_rate_bps = 57600
latency_ms = 5
loss = 0.05
bit_error_rate = 1e-6

[traffic]
sample_rate_hz = 20
samples_per_frame = 10

[[fault]]
at_s = 600
kind = "crash"
node = 10
duration_s = 120

[[fault]]
at_s = 1200
kind = "insert"
node = 21

[[push]]
at_s = 60
node = 15
"#;

    #[test]
    fn parses_the_issue_example() {
        let s = Scenario::from_toml(EXAMPLE).unwrap();
        assert_eq!(s.seed, 7);
        assert_eq!(s.string.nodes, 20);
        assert_eq!(s.fault.len(), 2);
        assert_eq!(s.fault[1].kind, FaultKind::Insert);
        assert_eq!(s.push_targets(&s.push[0]).unwrap(), Targets::List(vec![15]));
    }

    #[test]
    fn times_that_would_wrap_the_virtual_clock_are_refused() {
        for (from, to) in [
            ("latency_ms = 5", "latency_ms = 1e20"),
            ("duration_s = 3600", "duration_s = 1e300"),
            ("at_s = 600", "at_s = 2e9"),
        ] {
            let bad = EXAMPLE.replace(from, to);
            let err = Scenario::from_toml(&bad).unwrap_err().to_string();
            assert!(err.contains("at most"), "{to}: {err}");
        }
        assert!(
            Scenario::from_toml(&EXAMPLE.replace("latency_ms = 5", "latency_ms = 1e9")).is_ok()
        );
    }

    #[test]
    fn unknown_key_is_named() {
        let bad = EXAMPLE.replace("loss = 0.05", "los = 0.05");
        let err = Scenario::from_toml(&bad).unwrap_err().to_string();
        assert!(err.contains("los"), "{err}");
    }

    #[test]
    fn bad_values_are_clear() {
        let bad = EXAMPLE.replace("loss = 0.05", "loss = 1.5");
        let err = Scenario::from_toml(&bad).unwrap_err().to_string();
        assert!(err.contains("link.loss"), "{err}");
        let bad = EXAMPLE.replace("node = 10", "node = 99");
        let err = Scenario::from_toml(&bad).unwrap_err().to_string();
        assert!(err.contains("unknown node 99"), "{err}");
        let rep = EXAMPLE.replace(
            "node = 21",
            "node = 21\nrepeat_every_s = 100\nrepeat_count = 3",
        );
        let s = Scenario::from_toml(&rep).unwrap();
        let e = expand_faults(&s.fault);
        assert_eq!(e.len(), 4);
        assert_eq!((e[3].at_s, e[3].node), (1400.0, Some(23)));
        let bad = EXAMPLE.replace("kind = \"crash\"", "kind = \"melt\"");
        assert!(Scenario::from_toml(&bad).is_err());
        let bad = EXAMPLE.replace("node = 21", "node = 5");
        let err = Scenario::from_toml(&bad).unwrap_err().to_string();
        assert!(err.contains("already exists"), "{err}");
        let zero = format!("{EXAMPLE}\n[net]\nroute_capacity = 0\n");
        let err = Scenario::from_toml(&zero).unwrap_err().to_string();
        assert!(err.contains("net.route_capacity"), "{err}");
        let ok = format!("{EXAMPLE}\n[net]\nroute_capacity = 512\n");
        assert_eq!(
            Scenario::from_toml(&ok).unwrap().net.route_capacity,
            Some(512)
        );
    }

    #[test]
    fn medium_and_mac_keys() {
        let s = Scenario::from_toml(EXAMPLE).unwrap();
        assert_eq!(s.link.medium, MediumKind::CollisionFree);
        assert_eq!(s.net.mac_kind().unwrap(), borelink_net::MacKind::None);
        let shared = EXAMPLE.replace(
            "loss = 0.05",
            "loss = 0.05\nmedium = \"shared\"\ncapture_db = 6\npath_loss_exponent = 2.5",
        );
        let s = Scenario::from_toml(&format!("{shared}\n[net]\nmac = \"csma\"\n")).unwrap();
        assert_eq!(s.link.medium.as_str(), "shared");
        assert_eq!(s.link.capture_db, Some(6.0));
        assert_eq!(s.net.mac_kind().unwrap().as_str(), "csma");
        let err = Scenario::from_toml(&format!("{shared}\n[net]\nmac = \"aloha\"\n"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("net.mac") && err.contains("aloha"), "{err}");
        let bad = EXAMPLE.replace("loss = 0.05", "loss = 0.05\nmedium = \"ether\"");
        assert!(Scenario::from_toml(&bad).is_err());
        let bad = EXAMPLE.replace("loss = 0.05", "loss = 0.05\ncapture_db = 6");
        let err = Scenario::from_toml(&bad).unwrap_err().to_string();
        assert!(err.contains("shared"), "{err}");
        let bad = shared.replace("capture_db = 6", "capture_db = -1");
        let err = Scenario::from_toml(&bad).unwrap_err().to_string();
        assert!(err.contains("link.capture_db"), "{err}");
    }

    #[test]
    fn push_all_and_lists() {
        let s = Scenario::from_toml(&format!(
            "{EXAMPLE}\n[[push]]\nevery_s = 600\nnode = \"all\"\n[[push]]\nat_s = 5\nnodes = [1, 2]\n"
        ))
        .unwrap();
        assert_eq!(s.push_targets(&s.push[1]).unwrap(), Targets::All);
        assert_eq!(
            s.push_targets(&s.push[2]).unwrap(),
            Targets::List(vec![1, 2])
        );
        let bad = format!("{EXAMPLE}\n[[push]]\nat_s = 5\nnode = \"some\"\n");
        assert!(Scenario::from_toml(&bad).is_err());
    }
}
