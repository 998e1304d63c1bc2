//! A calibration session's capture, sans-IO: [`SessionCapture`] runs the stations of a plan
//! in order. For each it emits [`SessionEvent::Instruct`] with the caller's opaque rig
//! instruction, waits for [`SessionCapture::rig_ready`] (the operator pressed Enter, the TCP
//! rig said ok), runs a [`StationCapture`] on the samples fed to it and forwards its
//! progress, rejections and result. It ends with [`SessionEvent::Done`] (every captured
//! station) or [`SessionEvent::Failed`]; [`SessionCapture::cancel`] stops it.
//! [`SessionCapture::resume`] restarts a session at the first station not yet captured, with
//! the ones that were (the gateway keeps them in SQLite across restarts).
//!
//! A known-angle turn station (a spec with a [`crate::TurnSpec`]) runs a [`TurnCapture`]
//! instead, created when the station is instructed and seeded with the last samples the
//! session was fed (its integration starts with samples measured before the instruction);
//! its samples are fed while the session awaits the rig too. A turn that must be re-done
//! (its `Rejected`) is instructed again: [`SessionEvent::StationRejected`], then
//! [`SessionEvent::Instruct`] for the same index.

use alloc::collections::VecDeque;
use alloc::string::String;
use alloc::vec::Vec;

use crate::spec::{SpecError, StationSpec};
use crate::station::{
    CaptureEvent, CaptureSample, CapturedStation, Failure, Recapture, StationCapture,
    DEFAULT_PROGRESS_INTERVAL,
};
use crate::time::{Duration, Instant};
use crate::turn::TurnCapture;

/// One station of a session: what to capture and what the rig must do for it.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannedStation<T> {
    /// The capture spec.
    pub spec: StationSpec,
    /// Opaque to this crate: handed back in [`SessionEvent::Instruct`].
    pub instruction: T,
}

/// What a session reports.
#[derive(Debug, Clone, PartialEq)]
pub enum SessionEvent<T> {
    /// Put the rig in this state, then call [`SessionCapture::rig_ready`].
    Instruct {
        /// Station index.
        index: usize,
        /// The station's rig instruction.
        instruction: T,
    },
    /// Stillness found, collection started.
    Collecting {
        /// Station index.
        index: usize,
        /// Boot epoch of the collected samples.
        boot_epoch: u32,
        /// Seq of the first collected sample.
        first_seq: u32,
    },
    /// Collection progress (at most once per progress interval).
    Progress {
        /// Station index.
        index: usize,
        /// Samples collected.
        collected: usize,
        /// Samples needed.
        needed: usize,
    },
    /// The station's samples were dropped and it is being re-captured.
    StationRejected {
        /// Station index.
        index: usize,
        /// Why (its `Display` is the message for the operator).
        reason: Recapture,
        /// Re-captures of this station so far.
        recaptures: u32,
    },
    /// A station is complete.
    StationDone {
        /// Station index.
        index: usize,
        /// The station.
        station: CapturedStation,
    },
    /// Every station is captured, in plan order.
    Done {
        /// All stations (those given to `resume` first).
        stations: Vec<CapturedStation>,
    },
    /// A station failed; the session does nothing more.
    Failed {
        /// Station index.
        index: usize,
        /// Why (its `Display` is the message).
        reason: Failure,
    },
    /// [`SessionCapture::cancel`] was called.
    Cancelled {
        /// The station that was current.
        index: usize,
    },
}

/// Where a session is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SessionPhase {
    /// Waiting for [`SessionCapture::rig_ready`] for station `index`.
    AwaitingRig {
        /// Station index.
        index: usize,
    },
    /// Capturing station `index`.
    Capturing {
        /// Station index.
        index: usize,
    },
    /// Every station captured.
    Done,
    /// Station `index` failed.
    Failed {
        /// Station index.
        index: usize,
    },
    /// Cancelled at station `index`.
    Cancelled {
        /// Station index.
        index: usize,
    },
}

/// Why a session cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SessionError {
    /// No stations.
    #[error("a session needs at least one station")]
    Empty,
    /// A station's spec is invalid.
    #[error("station {index}: {error}")]
    Spec {
        /// Station index.
        index: usize,
        /// The problem.
        error: SpecError,
    },
    /// More captured stations than planned.
    #[error("{captured} captured station(s) given for a plan of {planned}")]
    TooManyCaptured {
        /// Captured stations given.
        captured: usize,
        /// Planned stations.
        planned: usize,
    },
    /// A captured station is not the one planned at its index.
    #[error(
        "captured station {index} is '{captured}', but the plan has '{planned}' there (or \
         another truth)"
    )]
    Mismatch {
        /// Station index.
        index: usize,
        /// Label of the captured station.
        captured: String,
        /// Label of the planned station.
        planned: String,
    },
}

/// Sequences the capture of a list of stations. See the module doc.
#[derive(Debug, Clone)]
pub struct SessionCapture<T> {
    stations: Vec<PlannedStation<T>>,
    captured: Vec<CapturedStation>,
    phase: SessionPhase,
    current: Option<StationCapture>,
    /// The current station's capture when it is a known-angle turn.
    turn: Option<TurnCapture>,
    /// The last samples fed (as many as the largest turn window; none without turns).
    recent: VecDeque<CaptureSample>,
    recent_cap: usize,
    /// The latest `now` seen (the instruction time of a turn).
    now: Instant,
    progress_interval: Duration,
    events: VecDeque<SessionEvent<T>>,
}

impl<T: Clone> SessionCapture<T> {
    /// A session from its first station; the first event is `Instruct { index: 0, .. }`.
    pub fn new(stations: Vec<PlannedStation<T>>) -> Result<Self, SessionError> {
        Self::resume(stations, Vec::new())
    }

    /// A session resumed at station `captured.len()`, with `captured` the stations already
    /// captured (each must match the plan's label and truth at its index). The first event
    /// is the `Instruct` of that station, or `Done` if every station is captured.
    pub fn resume(
        stations: Vec<PlannedStation<T>>,
        captured: Vec<CapturedStation>,
    ) -> Result<Self, SessionError> {
        Self::resume_at(stations, captured, Instant::ZERO)
    }

    /// [`resume`](Self::resume) at `now`: the time a first station that is a turn is
    /// instructed (the first event's), so samples measured before it start its
    /// integration.
    pub fn resume_at(
        stations: Vec<PlannedStation<T>>,
        captured: Vec<CapturedStation>,
        now: Instant,
    ) -> Result<Self, SessionError> {
        Self::resume_seeded(stations, captured, now, &[])
    }

    /// [`resume_at`](Self::resume_at) with the samples the host saw last (oldest first): a
    /// first station that is a turn starts its integration with them.
    pub fn resume_seeded(
        stations: Vec<PlannedStation<T>>,
        captured: Vec<CapturedStation>,
        now: Instant,
        recent: &[CaptureSample],
    ) -> Result<Self, SessionError> {
        if stations.is_empty() {
            return Err(SessionError::Empty);
        }
        for (index, p) in stations.iter().enumerate() {
            p.spec
                .validate()
                .map_err(|error| SessionError::Spec { index, error })?;
        }
        if captured.len() > stations.len() {
            return Err(SessionError::TooManyCaptured {
                captured: captured.len(),
                planned: stations.len(),
            });
        }
        for (index, (c, p)) in captured.iter().zip(&stations).enumerate() {
            if c.station.label != p.spec.label || c.station.truth != p.spec.truth {
                return Err(SessionError::Mismatch {
                    index,
                    captured: c.station.label.clone(),
                    planned: p.spec.label.clone(),
                });
            }
        }
        let recent_cap = stations
            .iter()
            .filter(|p| p.spec.turn.is_some())
            .map(|p| p.spec.window)
            .max()
            .unwrap_or(0);
        let mut s = SessionCapture {
            stations,
            captured,
            phase: SessionPhase::Done,
            current: None,
            turn: None,
            recent: recent
                .iter()
                .skip(recent.len().saturating_sub(recent_cap))
                .copied()
                .collect(),
            recent_cap,
            now,
            progress_interval: DEFAULT_PROGRESS_INTERVAL,
            events: VecDeque::new(),
        };
        s.next_station();
        Ok(s)
    }

    /// Emit progress at most once per `interval` per station (default 250 ms).
    pub fn with_progress_interval(mut self, interval: Duration) -> Self {
        self.progress_interval = interval;
        self
    }

    /// Current state.
    pub fn phase(&self) -> SessionPhase {
        self.phase
    }

    /// The planned stations.
    pub fn stations(&self) -> &[PlannedStation<T>] {
        &self.stations
    }

    /// The stations captured so far, in plan order.
    pub fn captured(&self) -> &[CapturedStation] {
        &self.captured
    }

    /// The capture of the current station, while capturing.
    pub fn current(&self) -> Option<&StationCapture> {
        self.current.as_ref()
    }

    /// The capture of the current station when it is a known-angle turn (from its
    /// instruction on).
    pub fn current_turn(&self) -> Option<&TurnCapture> {
        self.turn.as_ref()
    }

    /// The rig is in place for the instructed station: start capturing it. Returns false
    /// (and does nothing) unless the session was awaiting the rig.
    pub fn rig_ready(&mut self, now: Instant) -> bool {
        let SessionPhase::AwaitingRig { index } = self.phase else {
            return false;
        };
        self.now = self.now.max(now);
        if let Some(t) = self.turn.as_mut() {
            t.start(now);
            self.phase = SessionPhase::Capturing { index };
            self.drain();
            return true;
        }
        let Some(p) = self.stations.get(index) else {
            return false;
        };
        // The spec was validated when the session was built.
        let Ok(c) = StationCapture::new(p.spec.clone()) else {
            return false;
        };
        let mut c = c.with_progress_interval(self.progress_interval);
        c.start(now);
        self.current = Some(c);
        self.phase = SessionPhase::Capturing { index };
        true
    }

    /// Feed one delivered sample (ignored unless capturing).
    pub fn handle_sample(&mut self, now: Instant, sample: &CaptureSample) {
        self.now = self.now.max(now);
        if self.recent_cap > 0 {
            if self.recent.len() == self.recent_cap {
                self.recent.pop_front();
            }
            self.recent.push_back(*sample);
        }
        if let Some(t) = self.turn.as_mut() {
            t.handle_sample(now, sample);
            self.drain();
        } else if let Some(c) = self.current.as_mut() {
            c.handle_sample(now, sample);
            self.drain();
        }
    }

    /// Apply the timers due at `now`.
    pub fn handle_timeout(&mut self, now: Instant) {
        self.now = self.now.max(now);
        if let Some(t) = self.turn.as_mut() {
            t.handle_timeout(now);
            self.drain();
        } else if let Some(c) = self.current.as_mut() {
            c.handle_timeout(now);
            self.drain();
        }
    }

    /// The next time [`handle_timeout`](Self::handle_timeout) must be called, if any (none
    /// while awaiting the rig: the caller owns that wait).
    pub fn poll_timeout(&self) -> Option<Instant> {
        match &self.turn {
            Some(t) => t.poll_timeout(),
            None => self.current.as_ref().and_then(StationCapture::poll_timeout),
        }
    }

    /// Stop the session (ignored once it has ended).
    pub fn cancel(&mut self) {
        let index = match self.phase {
            SessionPhase::AwaitingRig { index } | SessionPhase::Capturing { index } => index,
            SessionPhase::Done | SessionPhase::Failed { .. } | SessionPhase::Cancelled { .. } => {
                return
            }
        };
        self.current = None;
        self.turn = None;
        self.phase = SessionPhase::Cancelled { index };
        self.events.push_back(SessionEvent::Cancelled { index });
    }

    /// The next event, if any.
    pub fn poll_event(&mut self) -> Option<SessionEvent<T>> {
        self.events.pop_front()
    }

    /// Instruct the first station not captured yet, or finish.
    fn next_station(&mut self) {
        let index = self.captured.len();
        match self.stations.get(index) {
            Some(p) => {
                self.phase = SessionPhase::AwaitingRig { index };
                self.events.push_back(SessionEvent::Instruct {
                    index,
                    instruction: p.instruction.clone(),
                });
                if p.spec.turn.is_some() {
                    // Validated when the session was built.
                    if let Ok(t) = TurnCapture::new(p.spec.clone()) {
                        let mut t = t.with_progress_interval(self.progress_interval);
                        for s in &self.recent {
                            t.handle_sample(self.now, s);
                        }
                        t.instruct(self.now);
                        self.turn = Some(t);
                        self.drain();
                    }
                }
            }
            None => {
                self.phase = SessionPhase::Done;
                self.events.push_back(SessionEvent::Done {
                    stations: self.captured.clone(),
                });
            }
        }
    }

    /// The next event of the current station's capture (the turn's or the still
    /// station's: at most one runs).
    fn poll_capture(&mut self) -> Option<CaptureEvent> {
        match (self.turn.as_mut(), self.current.as_mut()) {
            (Some(t), _) => t.poll_event(),
            (None, Some(c)) => c.poll_event(),
            (None, None) => None,
        }
    }

    /// Move the current station's events into the session's. A turn's capture runs from its
    /// instruction on (so also while awaiting the rig), and a re-done turn is instructed
    /// again; a still station's capture runs once the rig is ready and re-captures by
    /// itself.
    fn drain(&mut self) {
        let index = match self.phase {
            SessionPhase::AwaitingRig { index } if self.turn.is_some() => index,
            SessionPhase::Capturing { index } => index,
            _ => return,
        };
        while let Some(e) = self.poll_capture() {
            match e {
                CaptureEvent::Collecting {
                    boot_epoch,
                    first_seq,
                } => self.events.push_back(SessionEvent::Collecting {
                    index,
                    boot_epoch,
                    first_seq,
                }),
                CaptureEvent::Progress { collected, needed } => {
                    self.events.push_back(SessionEvent::Progress {
                        index,
                        collected,
                        needed,
                    })
                }
                CaptureEvent::Rejected {
                    recapture,
                    recaptures,
                } => {
                    self.events.push_back(SessionEvent::StationRejected {
                        index,
                        reason: recapture,
                        recaptures,
                    });
                    if self.turn.is_some() {
                        if let Some(p) = self.stations.get(index) {
                            self.phase = SessionPhase::AwaitingRig { index };
                            self.events.push_back(SessionEvent::Instruct {
                                index,
                                instruction: p.instruction.clone(),
                            });
                        }
                    }
                }
                CaptureEvent::Done(station) => {
                    self.turn = None;
                    self.current = None;
                    self.captured.push(station.clone());
                    self.events
                        .push_back(SessionEvent::StationDone { index, station });
                    self.next_station();
                    return;
                }
                CaptureEvent::Failed(reason) => {
                    self.turn = None;
                    self.current = None;
                    self.phase = SessionPhase::Failed { index };
                    self.events
                        .push_back(SessionEvent::Failed { index, reason });
                    return;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::{spec, Stream};

    fn plan(n: usize) -> Vec<PlannedStation<&'static str>> {
        const NAMES: [&str; 3] = ["pitch 0", "pitch 90", "roll 90"];
        (0..n)
            .map(|i| {
                let mut s = spec();
                s.label = alloc::format!("pos_{i}");
                PlannedStation {
                    spec: s,
                    instruction: NAMES[i % 3],
                }
            })
            .collect()
    }

    /// Run `session` with an obliging rig (ready at once) on `stream` for at most `max`
    /// samples; returns every event.
    fn run(
        session: &mut SessionCapture<&'static str>,
        stream: &mut Stream,
        max: usize,
    ) -> Vec<SessionEvent<&'static str>> {
        let mut out = Vec::new();
        for _ in 0..max {
            while let Some(e) = session.poll_event() {
                if matches!(e, SessionEvent::Instruct { .. }) {
                    assert!(session.rig_ready(stream.t));
                }
                out.push(e);
            }
            if !matches!(
                session.phase(),
                SessionPhase::AwaitingRig { .. } | SessionPhase::Capturing { .. }
            ) {
                break;
            }
            let s = stream.next_sample();
            if session.poll_timeout().is_some_and(|t| t <= stream.t) {
                session.handle_timeout(stream.t);
            }
            session.handle_sample(stream.t, &s);
        }
        out
    }

    #[test]
    fn stations_are_instructed_captured_and_collected_in_order() {
        let mut s = SessionCapture::new(plan(3)).unwrap();
        assert_eq!(s.phase(), SessionPhase::AwaitingRig { index: 0 });
        let mut st = Stream::new(20);
        // Samples before the rig is ready go nowhere.
        let before = st.next_sample();
        s.handle_sample(st.t, &before);
        assert_eq!(s.poll_timeout(), None);
        let ev = run(&mut s, &mut st, 5000);
        let instructs: Vec<_> = ev
            .iter()
            .filter_map(|e| match e {
                SessionEvent::Instruct { index, instruction } => Some((*index, *instruction)),
                _ => None,
            })
            .collect();
        assert_eq!(instructs, [(0, "pitch 0"), (1, "pitch 90"), (2, "roll 90")]);
        let done: Vec<_> = ev
            .iter()
            .filter_map(|e| match e {
                SessionEvent::StationDone { index, station } => Some((*index, station.clone())),
                _ => None,
            })
            .collect();
        assert_eq!(done.len(), 3);
        let Some(SessionEvent::Done { stations }) = ev.last() else {
            panic!("{:?}", ev.last());
        };
        assert_eq!(stations.len(), 3);
        for (i, (index, st)) in done.iter().enumerate() {
            assert_eq!(*index, i);
            assert_eq!(&stations[i], st);
            assert_eq!(st.station.label, alloc::format!("pos_{i}"));
        }
        // Each StationDone is followed by the next Instruct (or Done).
        let p = ev
            .iter()
            .position(|e| matches!(e, SessionEvent::StationDone { index: 0, .. }))
            .unwrap();
        assert!(matches!(ev[p + 1], SessionEvent::Instruct { index: 1, .. }));
        assert!(ev.iter().any(|e| matches!(
            e,
            SessionEvent::Progress {
                index: 2,
                needed: 200,
                ..
            }
        )));
        assert_eq!(s.phase(), SessionPhase::Done);
        assert!(!s.rig_ready(st.t));
    }

    #[test]
    fn rejections_and_failures_are_forwarded_with_the_station_index() {
        let mut p = plan(2);
        p[1].spec.max_recaptures = 0;
        let mut s = SessionCapture::new(p).unwrap();
        let mut st = Stream::new(21);
        // Station 0 ends with sample 349; station 1 settles until 449, is still over
        // 449..=498 and collects from 499: 10 samples at 508.
        let mut ev = run(&mut s, &mut st, 508);
        assert_eq!(s.phase(), SessionPhase::Capturing { index: 1 });
        assert_eq!(s.current().map(StationCapture::collected), Some(10));
        st.epoch += 1;
        ev.extend(run(&mut s, &mut st, 10));
        let Some(SessionEvent::Failed { index, reason }) = ev.last() else {
            panic!("{:?}", ev.last());
        };
        assert_eq!(*index, 1);
        assert!(matches!(
            reason,
            Failure::TooManyRecaptures {
                recaptures: 0,
                last: Recapture::Reboot { .. }
            }
        ));
        assert_eq!(s.phase(), SessionPhase::Failed { index: 1 });
        assert_eq!(s.captured().len(), 1);
        assert_eq!(s.poll_timeout(), None);
    }

    #[test]
    fn cancel_stops_the_session() {
        let mut s = SessionCapture::new(plan(2)).unwrap();
        let mut st = Stream::new(22);
        let _ = run(&mut s, &mut st, 50);
        assert_eq!(s.phase(), SessionPhase::Capturing { index: 0 });
        s.cancel();
        assert_eq!(s.poll_event(), Some(SessionEvent::Cancelled { index: 0 }));
        assert_eq!(s.phase(), SessionPhase::Cancelled { index: 0 });
        assert_eq!(s.poll_timeout(), None);
        let x = st.next_sample();
        s.handle_sample(st.t, &x);
        s.cancel();
        assert_eq!(s.poll_event(), None);
        assert!(!s.rig_ready(st.t));
    }

    #[test]
    fn resume_checks_what_it_is_given() {
        assert_eq!(
            SessionCapture::<()>::new(Vec::new()).unwrap_err(),
            SessionError::Empty
        );
        let mut bad = plan(2);
        bad[1].spec.window = 0;
        assert!(matches!(
            SessionCapture::new(bad),
            Err(SessionError::Spec { index: 1, .. })
        ));

        let mut s = SessionCapture::new(plan(2)).unwrap();
        let mut st = Stream::new(23);
        let ev = run(&mut s, &mut st, 5000);
        let Some(SessionEvent::Done { stations }) = ev.last() else {
            panic!()
        };
        // All captured: Done at once.
        let mut r = SessionCapture::resume(plan(2), stations.clone()).unwrap();
        assert_eq!(
            r.poll_event(),
            Some(SessionEvent::Done {
                stations: stations.clone()
            })
        );
        let mut r = SessionCapture::resume(plan(2), stations[..1].to_vec()).unwrap();
        assert!(matches!(
            r.poll_event(),
            Some(SessionEvent::Instruct { index: 1, .. })
        ));
        assert!(matches!(
            SessionCapture::resume(plan(1), stations.clone()),
            Err(SessionError::TooManyCaptured {
                captured: 2,
                planned: 1
            })
        ));
        // Station 1's result offered as station 0.
        assert!(matches!(
            SessionCapture::resume(plan(2), stations[1..].to_vec()),
            Err(SessionError::Mismatch { index: 0, .. })
        ));
    }
}
