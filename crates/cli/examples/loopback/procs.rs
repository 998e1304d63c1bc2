//! `borelink node` daemon processes for the benches: relay config rendering, locating the
//! binary, spawning with a Drop guard that stops them, CPU accounting from `/proc`, the
//! control socket, and small waits.

use std::io::{BufRead, BufReader, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use borelink_proto::NodeId;

use super::FAST_BPS;

/// A loopback TCP port free right now (for a daemon's control socket).
pub fn free_tcp_port() -> std::io::Result<SocketAddr> {
    std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()
}

/// One relay daemon's place in the chain.
#[derive(Clone, Debug)]
pub struct RelaySpec {
    pub id: NodeId,
    pub bind: SocketAddr,
    pub peers: Vec<SocketAddr>,
    pub control: SocketAddr,
    /// The link's `pack_bytes` (0 = one frame per datagram).
    pub pack_bytes: usize,
}

/// The TOML config of a relay daemon: fast link, 1 s beacons, one minimal simulated
/// sensor (1 Hz, so one 10-sample batch every 10 s; the config requires a sensor).
pub fn relay_config_toml(spec: &RelaySpec, data_dir: &Path) -> String {
    let key = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/examples/keys/gateway.pub");
    let peers: Vec<String> = spec.peers.iter().map(|p| format!("\"{p}\"")).collect();
    format!(
        "id = {id}\ndata_dir = \"{data}\"\ngateway_public_key = \"{key}\"\n\
         samples_per_frame = 10\nstatus_interval_s = 10\ncontrol = \"{control}\"\n\n\
         [link]\nkind = \"udp\"\nbind = \"{bind}\"\npeers = [{peers}]\npack_bytes = {pack}\n\n\
         [protocol]\nlink_bit_rate_bps = {bps}\nbeacon_interval_s = 1\n\n\
         [[sensor]]\nkind = \"simulated\"\nrate_hz = 1\nseed = {id}\n",
        id = spec.id,
        data = data_dir.display(),
        key = key.display(),
        control = spec.control,
        bind = spec.bind,
        peers = peers.join(", "),
        pack = spec.pack_bytes,
        bps = FAST_BPS,
    )
}

/// The `borelink` binary: `--bin PATH`, else `borelink` beside the directory of this
/// example (`target/release/examples/X` → `target/release/borelink`).
pub fn borelink_bin(arg: Option<PathBuf>) -> Result<PathBuf, String> {
    let p = match arg {
        Some(p) => p,
        None => std::env::current_exe()
            .map_err(|e| format!("current_exe: {e}"))?
            .parent()
            .and_then(Path::parent)
            .map(|d| d.join("borelink"))
            .ok_or("cannot locate the target directory")?,
    };
    if p.is_file() {
        Ok(p)
    } else {
        Err(format!(
            "{} not found: build it first (cargo build --release -p borelink) or pass --bin PATH",
            p.display()
        ))
    }
}

/// Child processes of the bench and their scratch directory. Dropping it sends SIGTERM to
/// every child, waits up to 3 s, kills what is left and removes the directory.
pub struct Children {
    pub dir: PathBuf,
    procs: Vec<(String, Child)>,
}

impl Children {
    pub fn new(tag: &str) -> std::io::Result<Self> {
        let dir = std::env::temp_dir().join(format!("{tag}-{}", std::process::id()));
        std::fs::create_dir_all(&dir)?;
        Ok(Children {
            dir,
            procs: Vec::new(),
        })
    }

    /// Starts `cmd` with stdout/stderr in `<dir>/<name>.log`; returns its pid.
    pub fn spawn(&mut self, name: &str, mut cmd: Command) -> std::io::Result<u32> {
        let log = std::fs::File::create(self.dir.join(format!("{name}.log")))?;
        cmd.stdin(Stdio::null())
            .stdout(log.try_clone()?)
            .stderr(log);
        let child = cmd.spawn()?;
        let pid = child.id();
        self.procs.push((name.to_string(), child));
        Ok(pid)
    }

    /// Starts a relay daemon from `spec`; returns its pid.
    pub fn spawn_relay(&mut self, bin: &Path, spec: &RelaySpec) -> std::io::Result<u32> {
        let name = format!("node-{}", spec.id);
        let cfg = self.dir.join(format!("{name}.toml"));
        std::fs::write(&cfg, relay_config_toml(spec, &self.dir.join(&name)))?;
        let mut cmd = Command::new(bin);
        cmd.arg("node").arg("--config").arg(&cfg);
        cmd.env("RUST_LOG", "info");
        self.spawn(&name, cmd)
    }

    /// An error naming the first child that exited, with the tail of its log.
    pub fn check_alive(&mut self) -> Result<(), String> {
        for (name, c) in &mut self.procs {
            if let Ok(Some(status)) = c.try_wait() {
                let log = std::fs::read_to_string(self.dir.join(format!("{name}.log")))
                    .unwrap_or_default();
                let tail: Vec<&str> = log.lines().rev().take(10).collect();
                let tail: Vec<&str> = tail.into_iter().rev().collect();
                return Err(format!("{name} exited ({status}):\n{}", tail.join("\n")));
            }
        }
        Ok(())
    }
}

impl Drop for Children {
    fn drop(&mut self) {
        for (_, c) in &mut self.procs {
            if let Ok(None) = c.try_wait() {
                // SAFETY: plain kill(2) on the pid of a child we spawned and have not reaped.
                unsafe {
                    libc::kill(c.id() as libc::pid_t, libc::SIGTERM);
                }
            }
        }
        let deadline = Instant::now() + Duration::from_secs(3);
        for (_, c) in &mut self.procs {
            while matches!(c.try_wait(), Ok(None)) && Instant::now() < deadline {
                std::thread::sleep(Duration::from_millis(20));
            }
            if matches!(c.try_wait(), Ok(None)) {
                let _ = c.kill();
                let _ = c.wait();
            }
        }
        if std::env::var_os("BENCH_KEEP").is_none() {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}

/// CPU time (user + system) a process used so far, from `/proc/<pid>/stat` (10 ms ticks).
pub fn cpu_time(pid: u32) -> Option<Duration> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // Fields after the parenthesised command name; utime and stime are fields 14 and 15.
    let rest = &s[s.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: u64 = f.get(11)?.parse::<u64>().ok()? + f.get(12)?.parse::<u64>().ok()?;
    // SAFETY: sysconf has no preconditions.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
    let hz = if hz > 0 { hz as u64 } else { 100 };
    Some(Duration::from_micros(ticks * 1_000_000 / hz))
}

/// One reply line of a node's control socket (`status`, `help`, ...).
pub fn control(addr: SocketAddr, cmd: &str) -> Option<String> {
    let mut s = TcpStream::connect_timeout(&addr, Duration::from_secs(1)).ok()?;
    s.set_read_timeout(Some(Duration::from_secs(1))).ok()?;
    s.write_all(format!("{cmd}\n").as_bytes()).ok()?;
    let mut line = String::new();
    BufReader::new(s).read_line(&mut line).ok()?;
    Some(line.trim_end().to_string())
}

/// Waits until `f` holds, polling every 20 ms, at most `limit`.
pub fn wait_until(limit: Duration, mut f: impl FnMut() -> bool) -> bool {
    let end = Instant::now() + limit;
    while Instant::now() < end {
        if f() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    f()
}

/// The whole machine's CPU ticks so far from `/proc/stat`: (busy, total) over every core
/// (busy = total − idle − iowait). Differences over an interval give the machine's load.
pub fn machine_ticks() -> Option<(u64, u64)> {
    let s = std::fs::read_to_string("/proc/stat").ok()?;
    let line = s.lines().find(|l| l.starts_with("cpu "))?;
    let v: Vec<u64> = line
        .split_whitespace()
        .skip(1)
        .filter_map(|x| x.parse().ok())
        .collect();
    let total: u64 = v.iter().take(8).sum();
    let idle = v.get(3)? + v.get(4).copied().unwrap_or(0);
    Some((total - idle, total))
}

/// The 1-minute load average, for the record.
pub fn loadavg() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|_| "?".into())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn relay_config_parses_with_the_fast_link() {
        let spec = RelaySpec {
            id: 3,
            bind: "127.0.0.1:17001".parse().unwrap(),
            peers: vec![
                "127.0.0.1:17000".parse().unwrap(),
                "127.0.0.1:17002".parse().unwrap(),
            ],
            control: "127.0.0.1:17003".parse().unwrap(),
            pack_bytes: 900,
        };
        let text = relay_config_toml(&spec, Path::new("/tmp/relaybench-test"));
        let cfg = borelink_node::NodeConfig::parse(&text).unwrap();
        cfg.validate().unwrap();
        let net = cfg.net_config().unwrap();
        assert_eq!(net.id, 3);
        assert_eq!(net.link_bit_rate_bps, FAST_BPS);
        assert_eq!(cfg.sensors.len(), 1);
        match &cfg.link {
            borelink_link::LinkConfig::Udp(u) => assert_eq!(u.pack_bytes, 900),
            other => panic!("not udp: {other:?}"),
        }
    }
}
