//! `borelink status`: the string as the gateway sees it, in depth order (from
//! `GET /api/v1/nodes`), as a table or, with `--json`, the API's JSON object.

use std::fmt::Write as _;
use std::process::ExitCode;

use serde_json::Value;

use crate::push::{exit_for, runtime, Client, DEFAULT_GATEWAY};

#[derive(clap::Args)]
pub struct StatusArgs {
    /// Gateway HTTP API base URL.
    #[arg(long, default_value = DEFAULT_GATEWAY)]
    gateway: String,
    /// Print the JSON object (`{"nodes": [...]}`) instead of a table.
    #[arg(long)]
    json: bool,
}

pub fn run(args: StatusArgs) -> anyhow::Result<ExitCode> {
    let client = Client::new(&args.gateway)?;
    let answer = match runtime()?.block_on(client.get("/api/v1/nodes")) {
        Ok(v) => v,
        Err(f) => return exit_for(f),
    };
    if args.json {
        println!("{}", serde_json::to_string_pretty(&answer)?);
    } else {
        print!("{}", table(&answer));
    }
    Ok(ExitCode::SUCCESS)
}

fn opt(v: &Value) -> String {
    match v {
        Value::Null => "-".into(),
        Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

/// `s0 accel v3, s0 gyro v1`.
fn params(v: &Value) -> String {
    let Some(list) = v.as_array().filter(|l| !l.is_empty()) else {
        return "-".into();
    };
    list.iter()
        .map(|p| {
            format!(
                "s{} {} v{}",
                opt(&p["sensor"]),
                opt(&p["triad"]),
                opt(&p["version"])
            )
        })
        .collect::<Vec<_>>()
        .join(", ")
}

/// Renders the node list as an aligned table.
pub fn table(answer: &Value) -> String {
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
    for n in answer["nodes"]
        .as_array()
        .map(|a| a.as_slice())
        .unwrap_or(&[])
    {
        let link = n["link_quality_pct"]
            .as_f64()
            .map(|q| format!("{q:.0}%"))
            .unwrap_or_else(|| "-".into());
        let seen = n["last_seen_s"]
            .as_f64()
            .map(|s| format!("{s:.1} s ago"))
            .unwrap_or_else(|| "-".into());
        let mut rate = n["rate_hz"]
            .as_u64()
            .map(|r| format!("{r} Hz"))
            .unwrap_or_else(|| "-".into());
        if n["rate_mismatch"].as_bool() == Some(true) {
            rate.push_str(" (!)");
        }
        rows.push(vec![
            opt(&n["id"]),
            opt(&n["parent"]),
            opt(&n["hops"]),
            link,
            seen,
            rate,
            opt(&n["samples_stored"]),
            format!("{} ({})", opt(&n["gaps"]), opt(&n["samples_lost"])),
            params(&n["params"]),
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
