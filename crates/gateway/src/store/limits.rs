//! The limits each node reports in its status (`NodeStatus::max_condition_number`), kept so the
//! API can refuse before signing what the node would refuse (`crate::accept`). Table
//! `node_limits`: one row per node, the latest report; `NULL` when the node stated no usable
//! limit (non-finite or below 1), which reads as "use the default".

use borelink_params::NodeLimits;
use borelink_proto::{NodeId, NodeStatus};
use rusqlite::{params, Connection, OptionalExtension};

use super::StoreError;

/// Records the limits of `st` as its node's latest (writer side, inside its transaction).
pub(super) fn record(conn: &Connection, st: &NodeStatus, at_ms: i64) -> Result<(), StoreError> {
    let limit =
        Some(f64::from(st.max_condition_number)).filter(|v| NodeLimits::valid_condition_limit(*v));
    conn.prepare_cached(
        "INSERT INTO node_limits (node, max_condition_number, reported_ms) VALUES (?1, ?2, ?3) \
         ON CONFLICT (node) DO UPDATE SET max_condition_number = excluded.max_condition_number, \
         reported_ms = excluded.reported_ms",
    )?
    .execute(params![st.node, limit, at_ms])?;
    Ok(())
}

/// The latest usable condition-number limit `node` reported (`None`: never reported one).
pub(super) fn reported_max_condition(
    conn: &Connection,
    node: NodeId,
) -> Result<Option<f64>, StoreError> {
    let v: Option<Option<f64>> = conn
        .prepare_cached("SELECT max_condition_number FROM node_limits WHERE node = ?1")?
        .query_row([node], |r| r.get(0))
        .optional()?;
    Ok(v.flatten())
}
