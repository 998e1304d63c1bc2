//! The calibration rig drivers: how the service gets the rig set for a station.
//!
//! - [`Rig::Prompt`]: an operator sets the rig and confirms the station
//!   (`POST /api/v1/calibrations/{id}/confirm`); nothing runs here.
//! - [`Rig::Tcp`] (`tcp://HOST:PORT`): the gateway connects to a rig controller speaking the
//!   node control socket's line protocol (`crates/node/src/control.rs`: one command per line,
//!   one reply line, `ok ...` or `err <message>`), sends the station's lines (`temp`, `still`,
//!   `pose`, `rotate`) and waits for `ok` on each ([`drive_tcp`]). A simulated node's control
//!   socket is such a controller.
//!
//! The tcp driver opens a connection per station, with a bounded connect time and a bounded
//! wait for every reply. A connection that cannot be made or breaks is made again once per
//! station (the lines are then all sent again: they set absolute rig states, so repeating
//! them is harmless); an `err` reply is not retried. Either ends the station with the
//! driver's message (the session fails with `capture_failed`).

use std::fmt;
use std::str::FromStr;
use std::time::Duration;

use tokio::io::{AsyncBufReadExt, AsyncReadExt, AsyncWriteExt, BufReader};
use tokio::net::TcpStream;

/// `tcp://` prefix of a rig controller address.
pub const TCP_PREFIX: &str = "tcp://";
/// The prompt rig's name.
pub const PROMPT: &str = "prompt";
/// Longest reply line read from a rig controller.
pub const MAX_REPLY: usize = 4096;

/// A session's rig, parsed once from the request's `rig` text.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Rig {
    /// An operator sets the rig and confirms.
    Prompt,
    /// A rig controller at `host:port`; `text` is the rig as given (`tcp://host:port`).
    Tcp {
        text: String,
        host: String,
        port: u16,
    },
}

/// A rig string that is neither `prompt` nor `tcp://HOST:PORT`.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("bad rig {given:?}: {why} (expected \"prompt\" or \"tcp://HOST:PORT\")")]
pub struct BadRig {
    given: String,
    why: &'static str,
}

impl FromStr for Rig {
    type Err = BadRig;
    fn from_str(s: &str) -> Result<Rig, BadRig> {
        let bad = |why| BadRig {
            given: s.to_string(),
            why,
        };
        if s == PROMPT {
            return Ok(Rig::Prompt);
        }
        let Some(addr) = s.strip_prefix(TCP_PREFIX) else {
            return Err(bad("unknown rig"));
        };
        let (host, port) = addr.rsplit_once(':').ok_or_else(|| bad("no port"))?;
        let port: u16 = port.parse().map_err(|_| bad("bad port"))?;
        if port == 0 {
            return Err(bad("port 0"));
        }
        // `[::1]` for IPv6 literals.
        let host = match host.strip_prefix('[') {
            Some(h) => h.strip_suffix(']').ok_or_else(|| bad("unclosed '['"))?,
            None => host,
        };
        if host.is_empty() {
            return Err(bad("no host"));
        }
        if host
            .chars()
            .any(|c| c.is_whitespace() || c == '/' || c == '[' || c == ']')
        {
            return Err(bad("bad host"));
        }
        Ok(Rig::Tcp {
            text: s.to_string(),
            host: host.to_string(),
            port,
        })
    }
}

impl Rig {
    /// The rig as written (`prompt` or `tcp://HOST:PORT`).
    pub fn as_str(&self) -> &str {
        match self {
            Rig::Prompt => PROMPT,
            Rig::Tcp { text, .. } => text,
        }
    }
}

impl fmt::Display for Rig {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Timeouts of the tcp driver.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TcpTimeouts {
    /// Making the connection.
    pub connect: Duration,
    /// Waiting for the reply to one line.
    pub reply: Duration,
}

impl Default for TcpTimeouts {
    fn default() -> Self {
        TcpTimeouts {
            connect: Duration::from_secs(3),
            reply: Duration::from_secs(10),
        }
    }
}

/// Why one attempt ended: a broken connection may be retried, a refusal is final.
enum Attempt {
    Io(String),
    Refused(String),
}

/// Sends `lines` to the rig controller at `host:port`, each acknowledged with `ok`. A
/// connection that cannot be made or breaks is made again once; `err` replies are final.
pub async fn drive_tcp(
    host: &str,
    port: u16,
    lines: &[String],
    timeouts: TcpTimeouts,
) -> Result<(), String> {
    let mut last = String::new();
    for attempt in 0..2 {
        match one_attempt(host, port, lines, timeouts).await {
            Ok(()) => return Ok(()),
            Err(Attempt::Refused(m)) => return Err(m),
            Err(Attempt::Io(m)) => {
                if attempt == 0 {
                    tracing::debug!(host, port, error = %m, "rig controller: connecting again");
                }
                last = m;
            }
        }
    }
    Err(format!("rig controller {host}:{port}: {last}"))
}

async fn one_attempt(
    host: &str,
    port: u16,
    lines: &[String],
    timeouts: TcpTimeouts,
) -> Result<(), Attempt> {
    let stream = tokio::time::timeout(timeouts.connect, TcpStream::connect((host, port)))
        .await
        .map_err(|_| Attempt::Io(format!("no connection within {:?}", timeouts.connect)))?
        .map_err(|e| Attempt::Io(format!("cannot connect: {e}")))?;
    let (rd, mut wr) = stream.into_split();
    let mut rd = BufReader::new(rd);
    let mut buf = Vec::new();
    for line in lines {
        if line.contains('\n') {
            return Err(Attempt::Refused(format!("rig line {line:?} has a newline")));
        }
        let sent = async {
            wr.write_all(line.as_bytes()).await?;
            wr.write_all(b"\n").await
        };
        sent.await
            .map_err(|e| Attempt::Io(format!("sending {line:?}: {e}")))?;
        buf.clear();
        let n = tokio::time::timeout(
            timeouts.reply,
            (&mut rd).take(MAX_REPLY as u64).read_until(b'\n', &mut buf),
        )
        .await
        .map_err(|_| {
            Attempt::Refused(format!(
                "rig controller gave no reply to {line:?} within {:?}",
                timeouts.reply
            ))
        })?
        .map_err(|e| Attempt::Io(format!("reading the reply to {line:?}: {e}")))?;
        if n == 0 {
            return Err(Attempt::Io(format!(
                "connection closed before the reply to {line:?}"
            )));
        }
        let reply = String::from_utf8_lossy(&buf);
        let reply = reply.trim_end();
        if reply == "ok" || reply.starts_with("ok ") {
            continue;
        }
        let why = reply.strip_prefix("err ").unwrap_or(reply);
        return Err(Attempt::Refused(format!(
            "rig controller refused {line:?}: {why}"
        )));
    }
    Ok(())
}
