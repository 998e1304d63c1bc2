//! What `borelink calibrate` shows while a session runs, and the operator of a `prompt`
//! rig: a progress bar per station (indicatif) when stderr is a terminal, plain lines
//! ("station 3/12 'pitch 90': collecting 400/1000", "station 3/12 'pitch 90': re-capturing
//! (1): the rig moved ...") when it is not, or nothing but `tracing` debug lines (the demo).
//! Everything goes to stderr: stdout carries only the final report (or `--json` object).
//! The operator reads Enter from standard input on a thread of its own, so polling the
//! gateway never blocks on the keyboard.

use std::collections::HashSet;
use std::io::BufRead;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use borelink_api::calibration::{phase, stage, state};
use borelink_api::{CalibrationInfo, StationProgress};
use indicatif::{ProgressBar, ProgressStyle};

use super::session::{Confirm, Watcher};

/// How progress is shown.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    /// A progress bar per station (stderr is a terminal).
    Bars,
    /// Plain lines on stderr.
    Lines,
    /// `tracing` debug lines only.
    Quiet,
}

/// Plain progress lines of a collecting station at most this often.
const LINE_EVERY: Duration = Duration::from_secs(1);

/// `station 3/12 'pitch 90'` (`verification (raw) station 2/8 ...` for the verify stages).
pub fn station_name(st: &StationProgress) -> String {
    let what = match st.stage.as_str() {
        stage::VERIFY_RAW => "verification station (raw output)",
        stage::VERIFY_CORRECTED => "verification station (corrected output)",
        _ => "station",
    };
    format!(
        "{what} {}/{} '{}'",
        st.index.saturating_add(1),
        st.total,
        st.label
    )
}

fn phase_words(st: &StationProgress) -> String {
    match st.phase.as_str() {
        phase::AWAITING_RIG => "waiting for the rig".into(),
        phase::SETTLING => "settling".into(),
        phase::WAITING_FOR_STILLNESS => "waiting for stillness".into(),
        phase::COLLECTING => format!("collecting {}/{}", st.collected, st.needed),
        other => other.to_string(),
    }
}

/// The session's display; with `operator`, also the operator of a `prompt` rig.
pub struct Display {
    mode: Mode,
    operator: Option<Operator>,
    stop: Box<dyn Fn() -> bool + Send>,
    state: String,
    station: Option<(String, usize)>,
    phase: String,
    recaptures: u32,
    stations_done: usize,
    warnings: usize,
    log_seen: HashSet<(i64, String)>,
    last_line: Option<Instant>,
    bar: Option<ProgressBar>,
}

impl Display {
    /// A display in `mode`; `prompt` makes it the operator of a prompt rig (Enter on stdin
    /// confirms); `stop` is polled to stop following.
    pub fn new(mode: Mode, prompt: bool, stop: Box<dyn Fn() -> bool + Send>) -> Display {
        Display {
            mode,
            operator: prompt.then(Operator::default),
            stop,
            state: String::new(),
            station: None,
            phase: String::new(),
            recaptures: 0,
            stations_done: 0,
            warnings: 0,
            log_seen: HashSet::new(),
            last_line: None,
            bar: None,
        }
    }

    /// One line, above the bar if there is one.
    pub fn say(&self, line: &str) {
        match (self.mode, &self.bar) {
            (Mode::Quiet, _) => tracing::debug!("{line}"),
            (Mode::Bars, Some(bar)) => bar.println(line),
            _ => eprintln!("{line}"),
        }
    }

    /// Ends the current station's bar (kept on screen as a line).
    fn end_bar(&mut self) {
        if let Some(bar) = self.bar.take() {
            bar.finish();
        }
    }

    fn new_bar(&mut self, st: &StationProgress) {
        self.end_bar();
        if self.mode != Mode::Bars {
            return;
        }
        let bar = ProgressBar::new(st.needed as u64);
        let style = ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> ");
        bar.set_style(style);
        bar.set_prefix(station_name(st));
        self.bar = Some(bar);
    }

    fn station(&mut self, info: &CalibrationInfo, new_log: &[String]) {
        let Some(st) = &info.station else {
            self.end_bar();
            self.station = None;
            return;
        };
        let key = (st.stage.clone(), st.index);
        if self.station.as_ref() != Some(&key) {
            self.station = Some(key);
            self.phase.clear();
            self.recaptures = st.recaptures;
            self.last_line = None;
            self.new_bar(st);
            if info.rig != "prompt" {
                self.say(&format!(
                    "{}: moving the rig: {}",
                    station_name(st),
                    st.rig_lines.join("; ")
                ));
            }
        }
        if st.recaptures > self.recaptures {
            self.recaptures = st.recaptures;
            let why = new_log
                .last()
                .map(String::as_str)
                .unwrap_or("see the session log");
            self.say(&format!(
                "{}: re-capturing ({}): {why}",
                station_name(st),
                st.recaptures
            ));
        }
        let changed = st.phase != self.phase;
        self.phase.clone_from(&st.phase);
        match &self.bar {
            Some(bar) => {
                bar.set_length(st.needed as u64);
                bar.set_position(st.collected as u64);
                bar.set_message(if st.phase == phase::COLLECTING {
                    String::new()
                } else {
                    phase_words(st)
                });
            }
            None => {
                let due = st.phase == phase::COLLECTING
                    && self.last_line.is_none_or(|t| t.elapsed() >= LINE_EVERY);
                if changed || due {
                    self.last_line = Some(Instant::now());
                    self.say(&format!("{}: {}", station_name(st), phase_words(st)));
                }
            }
        }
    }
}

impl Watcher for Display {
    fn update(&mut self, info: &CalibrationInfo) {
        if info.state != self.state {
            self.state.clone_from(&info.state);
            if ![state::AWAITING_RIG, state::CAPTURING].contains(&info.state.as_str()) {
                self.end_bar();
                self.say(&format!(
                    "session {}: {}",
                    info.id,
                    info.state.replace('_', " ")
                ));
            }
        }
        // The plan check's warnings, before any capture (the solver's come with the report).
        if info.stations_done == 0 {
            for w in info.warnings.iter().skip(self.warnings) {
                self.say(&format!("warning: {w}"));
            }
            self.warnings = info.warnings.len();
        }
        let mut new_log = Vec::new();
        for l in &info.log {
            if self.log_seen.insert((l.at_ms, l.message.clone())) {
                new_log.push(l.message.clone());
            }
        }
        let recapture = info.station.as_ref().is_some_and(|st| {
            self.station.as_ref() == Some(&(st.stage.clone(), st.index))
                && st.recaptures > self.recaptures
        });
        // A re-capture's reason is said with the station; the other new lines as they are.
        let shown = if recapture {
            new_log.len().saturating_sub(1)
        } else {
            new_log.len()
        };
        for m in &new_log[..shown] {
            self.say(&format!("gateway: {m}"));
        }
        if info.stations_done > self.stations_done {
            self.stations_done = info.stations_done;
            if let Some(bar) = &self.bar {
                bar.set_position(bar.length().unwrap_or(0));
            }
            self.end_bar();
            if self.mode != Mode::Bars {
                self.say(&format!(
                    "captured {}/{} stations",
                    info.stations_done, info.stations_total
                ));
            }
            self.station = None;
        }
        self.station(info, &new_log);
    }

    fn note(&mut self, message: &str) {
        self.say(message);
    }

    fn confirm(&mut self, st: &StationProgress) -> Confirm {
        let Some(op) = self.operator.as_mut() else {
            return Confirm::Waiting;
        };
        let key = (st.stage.clone(), st.index);
        if op.asked.as_ref() != Some(&key) {
            op.asked = Some(key);
            op.discard_typed_ahead();
            let line = format!("{}: {}, then press Enter", station_name(st), st.instruction);
            // The instruction is for a person: always on the terminal, even in quiet mode.
            match &self.bar {
                Some(bar) => bar.suspend(|| eprintln!("{line}")),
                None => eprintln!("{line}"),
            }
        }
        op.poll()
    }

    fn stop(&self) -> bool {
        (self.stop)()
    }
}

impl Drop for Display {
    fn drop(&mut self) {
        self.end_bar();
    }
}

/// Enter on standard input, read on its own thread.
#[derive(Default)]
struct Operator {
    lines: Option<mpsc::Receiver<()>>,
    asked: Option<(String, usize)>,
    closed: bool,
}

impl Operator {
    fn receiver(&mut self) -> &mpsc::Receiver<()> {
        self.lines.get_or_insert_with(|| {
            let (tx, rx) = mpsc::channel();
            std::thread::spawn(move || {
                let stdin = std::io::stdin();
                let mut line = String::new();
                loop {
                    line.clear();
                    match stdin.lock().read_line(&mut line) {
                        Ok(0) | Err(_) => return,
                        Ok(_) => {
                            if tx.send(()).is_err() {
                                return;
                            }
                        }
                    }
                }
            });
            rx
        })
    }

    /// Enter pressed before the instruction was shown does not confirm it.
    fn discard_typed_ahead(&mut self) {
        loop {
            match self.receiver().try_recv() {
                Ok(()) => continue,
                Err(mpsc::TryRecvError::Empty) => return,
                Err(mpsc::TryRecvError::Disconnected) => {
                    self.closed = true;
                    return;
                }
            }
        }
    }

    fn poll(&mut self) -> Confirm {
        if self.closed {
            return Confirm::Impossible;
        }
        match self.receiver().try_recv() {
            Ok(()) => Confirm::Confirmed,
            Err(mpsc::TryRecvError::Empty) => Confirm::Waiting,
            Err(mpsc::TryRecvError::Disconnected) => {
                self.closed = true;
                Confirm::Impossible
            }
        }
    }
}
