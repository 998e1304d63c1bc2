//! `borelink push`: send a parameter-set file (what `borelink solve --output` writes) to one
//! node through a gateway's HTTP API, and with `--wait` follow the push until the node
//! acknowledges it or it fails. Also holds the small HTTP client `status` shares.
//!
//! Exit codes: 0 applied (or, without `--wait`, accepted by the gateway); 1 other errors
//! (bad file or arguments); 3 rejected by the node; 4 failed (deadline passed without an
//! acknowledgement); 5 still pending when `--timeout` ran out; 6 gateway unreachable (while
//! waiting: unreachable for longer than `--reconnect-for`, e.g. not restarted);
//! 7 the gateway refused the request (unknown node, bad values, stale version).

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::Context;
use borelink_calib::{ParamFile, Triad as FileTriad};
use serde_json::{json, Value};

pub const DEFAULT_GATEWAY: &str = "http://127.0.0.1:7700";

pub const EXIT_REJECTED: u8 = 3;
pub const EXIT_FAILED: u8 = 4;
pub const EXIT_TIMEOUT: u8 = 5;
pub const EXIT_UNREACHABLE: u8 = 6;
pub const EXIT_REFUSED: u8 = 7;

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum TriadArg {
    Accel,
    Gyro,
}

impl TriadArg {
    fn name(self) -> &'static str {
        match self {
            TriadArg::Accel => "accel",
            TriadArg::Gyro => "gyro",
        }
    }
}

#[derive(clap::Args)]
pub struct PushArgs {
    /// Gateway HTTP API base URL.
    #[arg(long, default_value = DEFAULT_GATEWAY)]
    gateway: String,
    /// Target node id.
    #[arg(long)]
    node: u16,
    /// Sensor index on that node.
    #[arg(long)]
    sensor: u8,
    /// Which triad the set corrects.
    #[arg(long, value_enum)]
    triad: TriadArg,
    /// Explicit version (default: the gateway picks highest known + 1).
    #[arg(long)]
    version: Option<u64>,
    /// Follow the push until applied, rejected or failed.
    #[arg(long)]
    wait: bool,
    /// With --wait: give up (exit 5) after this many seconds.
    #[arg(long, default_value_t = 600.0)]
    timeout: f64,
    /// With --wait: keep polling through a gateway restart for up to this many seconds of
    /// unreachability (the gateway resumes pending pushes under the same id) before exit 6.
    #[arg(long, default_value_t = 60.0)]
    reconnect_for: f64,
    /// Parameter-set file (`format = "borelink-params/1"`, from `borelink solve --output`).
    file: PathBuf,
}

/// Why a request did not get an answer worth reading.
pub enum HttpFailure {
    Unreachable(String),
    Refused(String),
    Other(anyhow::Error),
}

pub struct Client {
    base: String,
    http: reqwest::Client,
}

impl Client {
    pub fn new(base: &str) -> anyhow::Result<Client> {
        let base = base.trim_end_matches('/').to_string();
        anyhow::ensure!(
            base.starts_with("http://") || base.starts_with("https://"),
            "--gateway must be an http:// URL, got {base:?}"
        );
        let http = reqwest::Client::builder()
            .timeout(Duration::from_secs(10))
            .build()
            .context("building the HTTP client")?;
        Ok(Client { base, http })
    }

    async fn answer(&self, req: reqwest::RequestBuilder, what: &str) -> Result<Value, HttpFailure> {
        let resp = req.send().await.map_err(|e| {
            if e.is_connect() || e.is_timeout() {
                HttpFailure::Unreachable(format!("gateway {} unreachable: {e}", self.base))
            } else {
                HttpFailure::Other(anyhow::anyhow!("{what}: {e}"))
            }
        })?;
        let code = resp.status();
        let text = resp
            .text()
            .await
            .map_err(|e| HttpFailure::Other(anyhow::anyhow!("{what}: {e}")))?;
        let body: Value = serde_json::from_str(&text).unwrap_or_else(|_| json!({ "error": text }));
        if code.is_success() {
            Ok(body)
        } else {
            let msg = body
                .get("error")
                .and_then(|e| e.as_str())
                .unwrap_or("no message")
                .to_string();
            Err(HttpFailure::Refused(format!(
                "{what}: gateway answered {code}: {msg}"
            )))
        }
    }

    pub async fn get(&self, path: &str) -> Result<Value, HttpFailure> {
        let url = format!("{}{path}", self.base);
        self.answer(self.http.get(&url), &format!("GET {path}"))
            .await
    }

    pub async fn post(&self, path: &str, body: &Value) -> Result<Value, HttpFailure> {
        let url = format!("{}{path}", self.base);
        self.answer(self.http.post(&url).json(body), &format!("POST {path}"))
            .await
    }
}

/// Maps a failure to its exit code, printing the message.
pub fn exit_for(f: HttpFailure) -> anyhow::Result<ExitCode> {
    match f {
        HttpFailure::Unreachable(m) => {
            eprintln!("error: {m}");
            Ok(ExitCode::from(EXIT_UNREACHABLE))
        }
        HttpFailure::Refused(m) => {
            eprintln!("error: {m}");
            Ok(ExitCode::from(EXIT_REFUSED))
        }
        HttpFailure::Other(e) => Err(e),
    }
}

pub fn runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")
}

/// Reads and checks the file; the JSON body for `POST /api/v1/nodes/{id}/params`.
fn request_body(args: &PushArgs) -> anyhow::Result<Value> {
    let text = std::fs::read_to_string(&args.file)
        .with_context(|| format!("reading {}", args.file.display()))?;
    let file =
        ParamFile::from_toml_str(&text).with_context(|| format!("{}", args.file.display()))?;
    file.validate(borelink_calib::model::DEFAULT_MAX_CONDITION)
        .with_context(|| format!("{}", args.file.display()))?;
    if let Some(t) = file.triad {
        let file_triad = match t {
            FileTriad::Accel => TriadArg::Accel,
            FileTriad::Gyro => TriadArg::Gyro,
        };
        anyhow::ensure!(
            file_triad == args.triad,
            "{} is a {} parameter set, but --triad {} was given",
            args.file.display(),
            file_triad.name(),
            args.triad.name()
        );
    }
    let mut body = json!({
        "sensor": args.sensor,
        "triad": args.triad.name(),
        "m": file.m,
        "b": file.b,
        "m_per_c": file.m_per_c,
        "b_per_c": file.b_per_c,
        "ref_temp_c": file.ref_temp_c,
    });
    if let Some(v) = args.version {
        body["version"] = json!(v);
    }
    Ok(body)
}

pub fn run(args: PushArgs) -> anyhow::Result<ExitCode> {
    anyhow::ensure!(
        args.timeout.is_finite() && args.timeout > 0.0,
        "--timeout must be a positive number of seconds"
    );
    anyhow::ensure!(
        args.reconnect_for.is_finite() && args.reconnect_for >= 0.0,
        "--reconnect-for must be a non-negative number of seconds"
    );
    let body = request_body(&args)?;
    let client = Client::new(&args.gateway)?;
    runtime()?.block_on(async move {
        let accepted = match client
            .post(&format!("/api/v1/nodes/{}/params", args.node), &body)
            .await
        {
            Ok(v) => v,
            Err(f) => return exit_for(f),
        };
        let id = accepted["push_id"]
            .as_i64()
            .context("gateway answer has no push_id")?;
        println!(
            "push {id}: node {} sensor {} {} version {} accepted by the gateway",
            args.node,
            args.sensor,
            args.triad.name(),
            accepted["version"]
        );
        if !args.wait {
            return Ok(ExitCode::SUCCESS);
        }
        let patience = Patience {
            timeout: Duration::from_secs_f64(args.timeout),
            reconnect_for: Duration::from_secs_f64(args.reconnect_for),
        };
        wait(&client, id, patience).await
    })
}

/// How long `--wait` keeps going.
#[derive(Clone, Copy, Debug)]
struct Patience {
    /// Overall: still pending after this is exit 5.
    timeout: Duration,
    /// Gateway unreachable for this long without a break is exit 6.
    reconnect_for: Duration,
}

/// Polls the push until it is final or the patience runs out.
async fn wait(client: &Client, id: i64, patience: Patience) -> anyhow::Result<ExitCode> {
    let timeout = patience.timeout;
    let start = Instant::now();
    let mut last = (String::new(), -1i64);
    let mut unreachable_since: Option<Instant> = None;
    loop {
        let p = match client.get(&format!("/api/v1/pushes/{id}")).await {
            Ok(p) => {
                if unreachable_since.take().is_some() {
                    println!("push {id}: gateway reachable again");
                }
                p
            }
            Err(HttpFailure::Unreachable(msg)) => {
                let since = *unreachable_since.get_or_insert_with(|| {
                    eprintln!(
                        "push {id}: {msg}; retrying for up to {:.0} s (a restarted gateway resumes the push)",
                        patience.reconnect_for.as_secs_f64()
                    );
                    Instant::now()
                });
                if since.elapsed() >= patience.reconnect_for || start.elapsed() >= timeout {
                    return exit_for(HttpFailure::Unreachable(msg));
                }
                tokio::time::sleep(Duration::from_millis(500)).await;
                continue;
            }
            Err(f) => return exit_for(f),
        };
        let state = p["state"].as_str().unwrap_or("unknown").to_string();
        let attempts = p["attempts"].as_i64().unwrap_or(0);
        if (state.clone(), attempts) != last {
            println!(
                "push {id}: {state} (attempts {attempts}, {:.1} s)",
                start.elapsed().as_secs_f64()
            );
            last = (state.clone(), attempts);
        }
        let reason = p["reason"].as_str().unwrap_or("no reason given");
        match state.as_str() {
            "applied" => return Ok(ExitCode::SUCCESS),
            "rejected" => {
                eprintln!("push {id}: rejected by the node: {reason}");
                return Ok(ExitCode::from(EXIT_REJECTED));
            }
            "failed" => {
                eprintln!("push {id}: failed: {reason}");
                return Ok(ExitCode::from(EXIT_FAILED));
            }
            _ => {}
        }
        if start.elapsed() >= timeout {
            eprintln!("push {id}: still {state} after {:.0} s; giving up waiting (the gateway keeps trying)", timeout.as_secs_f64());
            return Ok(ExitCode::from(EXIT_TIMEOUT));
        }
        tokio::time::sleep(Duration::from_millis(250).min(timeout.saturating_sub(start.elapsed())))
            .await;
    }
}
