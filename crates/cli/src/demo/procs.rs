//! Child processes of the demo and the stop signal.
//!
//! [`Children`] owns every daemon the demo starts (`borelink gateway` / `borelink node` run
//! from `std::env::current_exe()`), each with stdout and stderr appended to its own log file.
//! Stopping is SIGTERM, a grace period, then SIGKILL; `Drop` does the same, so an error in the
//! demo never leaves orphans. Children run in their own process group (a terminal Ctrl-C
//! reaches only the demo, which then reads the final figures before stopping them) and, on
//! Linux, get SIGTERM from the kernel if the demo itself dies (`PR_SET_PDEATHSIG`).
//! The stop flag the supervisor polls is [`crate::signal`]'s.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use anyhow::Context;

/// One running daemon.
pub struct Proc {
    pub name: String,
    pub log: PathBuf,
    child: Child,
    status: Option<ExitStatus>,
}

impl Proc {
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// The exit status, if it has exited (reaps it).
    pub fn poll(&mut self) -> Option<ExitStatus> {
        if self.status.is_none() {
            if let Ok(Some(st)) = self.child.try_wait() {
                self.status = Some(st);
            }
        }
        self.status
    }

    fn signal(&mut self, sig: libc::c_int) {
        if self.poll().is_some() {
            return;
        }
        match i32::try_from(self.child.id()) {
            // SAFETY: plain syscall on the pid of a child we have not reaped yet (so the pid
            // cannot have been reused).
            Ok(pid) => unsafe {
                libc::kill(pid, sig);
            },
            Err(_) => {
                let _ = self.child.kill();
            }
        }
    }
}

/// The last lines of a log file, for error messages.
pub fn log_tail(path: &Path, lines: usize) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let all: Vec<&str> = text.lines().collect();
    all[all.len().saturating_sub(lines)..].join("\n")
}

/// Every child the demo started. Dropping it stops them all.
#[derive(Default)]
pub struct Children {
    procs: Vec<Proc>,
}

impl Children {
    /// Starts `exe args...` in `cwd`, stdout and stderr appended to `log`.
    pub fn spawn(
        &mut self,
        name: &str,
        exe: &Path,
        args: &[&str],
        cwd: &Path,
        log: &Path,
    ) -> anyhow::Result<u32> {
        let out = File::options()
            .create(true)
            .append(true)
            .open(log)
            .with_context(|| format!("creating log file {}", log.display()))?;
        let err = out.try_clone()?;
        let mut cmd = Command::new(exe);
        cmd.args(args)
            .current_dir(cwd)
            .stdin(Stdio::null())
            .stdout(out)
            .stderr(err);
        #[cfg(unix)]
        {
            use std::os::unix::process::CommandExt;
            cmd.process_group(0);
            #[cfg(target_os = "linux")]
            // SAFETY: the closure runs between fork and exec and only calls the
            // async-signal-safe `prctl`.
            unsafe {
                cmd.pre_exec(|| {
                    libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
                    Ok(())
                });
            }
        }
        let child = cmd
            .spawn()
            .with_context(|| format!("starting {name} ({})", exe.display()))?;
        let pid = child.id();
        self.procs.push(Proc {
            name: name.to_string(),
            log: log.to_path_buf(),
            child,
            status: None,
        });
        Ok(pid)
    }

    /// The first child found to have exited, if any.
    pub fn first_exited(&mut self) -> Option<(&str, ExitStatus, &Path)> {
        let i = self.procs.iter_mut().position(|p| p.poll().is_some())?;
        let p = &self.procs[i];
        Some((p.name.as_str(), p.status?, p.log.as_path()))
    }

    /// SIGTERM to the named children (all if `names` is empty), wait up to `grace`, SIGKILL
    /// the rest. Returns (name, pid, exit status) for each child stopped.
    pub fn stop(
        &mut self,
        filter: impl Fn(&str) -> bool,
        grace: Duration,
    ) -> Vec<(String, u32, ExitStatus)> {
        for p in self.procs.iter_mut().filter(|p| filter(&p.name)) {
            p.signal(libc::SIGTERM);
        }
        let deadline = Instant::now() + grace;
        loop {
            let pending = self
                .procs
                .iter_mut()
                .filter(|p| filter(&p.name))
                .any(|p| p.poll().is_none());
            if !pending || Instant::now() >= deadline {
                break;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        let mut out = Vec::new();
        for p in self.procs.iter_mut().filter(|p| filter(&p.name)) {
            if p.poll().is_none() {
                tracing::warn!(child = %p.name, "did not stop after SIGTERM; killing it");
                let _ = p.child.kill();
                if let Ok(st) = p.child.wait() {
                    p.status = Some(st);
                }
            }
            if let Some(st) = p.status {
                out.push((p.name.clone(), p.pid(), st));
            }
        }
        out
    }
}

impl Drop for Children {
    fn drop(&mut self) {
        self.stop(|_| true, Duration::from_secs(3));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stop_terminates_and_drop_reaps() {
        let dir = std::env::temp_dir().join(format!("borelink-procs-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let log = dir.join("sleep.log");
        let mut kids = Children::default();
        let pid = kids
            .spawn("sleeper", Path::new("sleep"), &["30"], &dir, &log)
            .unwrap();
        assert!(kids.first_exited().is_none());
        let stopped = kids.stop(|n| n == "sleeper", Duration::from_secs(5));
        assert_eq!(stopped.len(), 1);
        assert_eq!(stopped[0].1, pid);
        assert!(!stopped[0].2.success(), "sleep killed by SIGTERM");
        // A second child is stopped by Drop.
        let pid2 = kids
            .spawn("sleeper2", Path::new("sleep"), &["30"], &dir, &log)
            .unwrap();
        drop(kids);
        assert!(
            !Path::new(&format!("/proc/{pid2}")).exists(),
            "child reaped by Drop"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn early_exit_is_reported() {
        let dir = std::env::temp_dir().join(format!("borelink-procs-exit-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let log = dir.join("false.log");
        let mut kids = Children::default();
        kids.spawn(
            "quitter",
            Path::new("sh"),
            &["-c", "echo bye; exit 3"],
            &dir,
            &log,
        )
        .unwrap();
        let deadline = Instant::now() + Duration::from_secs(10);
        let found = loop {
            if let Some((name, st, _)) = kids.first_exited() {
                break Some((name.to_string(), st.code()));
            }
            if Instant::now() > deadline {
                break None;
            }
            std::thread::sleep(Duration::from_millis(20));
        };
        assert_eq!(found, Some(("quitter".to_string(), Some(3))));
        assert_eq!(log_tail(&log, 5), "bye");
        drop(kids);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
