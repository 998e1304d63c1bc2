//! `borelink status`: the string as the gateway sees it, in depth order (from
//! `GET /api/v1/nodes`), as a table or, with `--json`, the API's JSON object.

use std::fmt::Write as _;
use std::process::ExitCode;

use borelink_api::{ActiveParam, NodeList};

use crate::client::{runtime, GatewayAccess, DEFAULT_TIMEOUT};
use crate::push::exit_for;

#[derive(clap::Args)]
pub struct StatusArgs {
    #[command(flatten)]
    access: GatewayAccess,
    /// Print the JSON object (`{"nodes": [...]}`) instead of a table.
    #[arg(long)]
    json: bool,
}

pub fn run(args: StatusArgs) -> anyhow::Result<ExitCode> {
    let client = args.access.client(DEFAULT_TIMEOUT)?;
    let answer = match runtime()?.block_on(client.nodes()) {
        Ok(v) => v,
        Err(e) => return exit_for(e),
    };
    if args.json {
        println!("{}", serde_json::to_string_pretty(&answer)?);
    } else {
        print!("{}", table(&answer));
        if let Some(line) = store_line(&answer) {
            println!("{line}");
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn opt<T: ToString>(v: Option<T>) -> String {
    v.map(|x| x.to_string()).unwrap_or_else(|| "-".into())
}

/// `s0 accel v3, s0 gyro v1`.
fn params(list: &[ActiveParam]) -> String {
    if list.is_empty() {
        return "-".into();
    }
    list.iter()
        .map(|p| format!("s{} {} v{}", p.sensor, p.triad, p.version))
        .collect::<Vec<_>>()
        .join(", ")
}

/// The store's state under the table: `store: ok`, or what fails since when.
fn store_line(answer: &NodeList) -> Option<String> {
    let s = answer.store.as_ref()?;
    Some(match (s.state.as_str(), s.failing_since_ms) {
        ("ok", _) => format!("store: ok ({} refused writes since start)", s.write_failures),
        (state, since) => format!(
            "store: {state} for {} s ({}): nothing more is acknowledged to the nodes until it writes again",
            since.map_or_else(
                || "?".to_string(),
                |t| format!("{:.0}", (answer.now_ms - t).max(0) as f64 / 1000.0)
            ),
            s.error.as_deref().unwrap_or("no error text")
        ),
    })
}

/// Renders the node list as an aligned table.
pub fn table(answer: &NodeList) -> String {
    let header = [
        "NODE",
        "PARENT",
        "HOPS",
        "LINK",
        "LAST SEEN",
        "RATE",
        "STORED",
        "GAPS (LOST)",
        "PARAMS",
    ];
    let mut rows: Vec<Vec<String>> = Vec::new();
    for n in &answer.nodes {
        let link = opt(n.link_quality_pct.map(|q| format!("{q:.0}%")));
        let seen = opt(Some(n.last_seen_s)
            .filter(|s| s.is_finite())
            .map(|s| format!("{s:.1} s ago")));
        let mut rate = opt(n.rate_hz.map(|r| format!("{r} Hz")));
        if n.rate_check.is_some_and(|c| c.rate_mismatch) {
            rate.push_str(" (!)");
        }
        rows.push(vec![
            n.id.to_string(),
            opt(n.parent),
            opt(n.hops),
            link,
            seen,
            rate,
            n.samples_stored.to_string(),
            format!("{} ({})", n.gaps, n.samples_lost),
            params(&n.params),
        ]);
    }
    let mut width: Vec<usize> = header.iter().map(|h| h.len()).collect();
    for r in &rows {
        for (w, c) in width.iter_mut().zip(r) {
            *w = (*w).max(c.chars().count());
        }
    }
    let mut out = String::new();
    let line = |out: &mut String, cells: Vec<&str>| {
        let n = cells.len();
        for (i, (c, w)) in cells.iter().zip(&width).enumerate() {
            if i + 1 == n {
                let _ = write!(out, "{c}");
            } else {
                let _ = write!(out, "{c:<w$}  ");
            }
        }
        out.push('\n');
    };
    line(&mut out, header.to_vec());
    for r in &rows {
        line(&mut out, r.iter().map(String::as_str).collect());
    }
    if rows.is_empty() {
        out.push_str("(no node heard yet)\n");
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use borelink_api::StoreStatus;

    #[test]
    fn the_store_line_says_ok_or_what_fails_since_when() {
        let mut list = NodeList {
            nodes: Vec::new(),
            now_ms: 12_000,
            store: None,
        };
        assert_eq!(store_line(&list), None, "an older gateway says nothing");
        list.store = Some(StoreStatus {
            state: "ok".into(),
            failing_since_ms: None,
            error: None,
            write_failures: 2,
        });
        assert_eq!(
            store_line(&list).unwrap(),
            "store: ok (2 refused writes since start)"
        );
        list.store = Some(StoreStatus {
            state: "failing".into(),
            failing_since_ms: Some(2_000),
            error: Some("database or disk is full".into()),
            write_failures: 5,
        });
        let l = store_line(&list).unwrap();
        assert!(
            l.starts_with("store: failing for 10 s (database or disk is full)"),
            "{l}"
        );
    }
}
