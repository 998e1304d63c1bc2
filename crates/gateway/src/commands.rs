//! Node commands at the gateway: the [`CommandHandle`] the calibration service and the HTTP
//! API use to ask a node to switch a sensor's output (`SetOutput`), and the driver loop's
//! side of it ([`CommandDriver`]).
//!
//! [`CommandHandle::set_output`] allocates the node's next command seq (persisted in SQLite,
//! table `command_seqs`, before anything is signed, so seqs keep increasing across gateway
//! restarts; never below the Unix time in ms, so a gateway with a fresh database still goes
//! above what a node accepted from an earlier one), signs the command with the gateway key
//! (`borelink_keys::sign_command`), hands it to the driver loop, and returns a
//! [`CommandTicket`] whose `watch` receiver ends in the final [`CommandStatus`]. The driver
//! starts it on the protocol machine (`Gateway::send_command`: resent like a push until the
//! node's `CommandAck` or the push deadline) and forwards every update. Commands are kept in
//! memory for `GET /api/v1/commands/{id}` (the last [`MAX_TRACKED`]); a gateway restart
//! forgets them (the seq is what must survive; a caller re-asks).

use std::collections::{BTreeMap, HashMap};
use std::sync::{Arc, Mutex};

use borelink_api::CommandInfo;
use borelink_keys::SigningKey;
use borelink_net::{CommandId, CommandState, Gateway, Instant};
use borelink_proto::{
    CommandBody, CommandOutcome, NodeCommand, NodeId, RejectReason, SampleKind, SignedCommand,
};
use tokio::sync::{mpsc, watch};

use crate::store::{unix_ms, StoreError, StoreHandle, StoreReader};

/// Commands remembered for lookups by id (oldest forgotten first).
pub const MAX_TRACKED: usize = 4096;

/// Where a command stands, as the caller sees it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CommandStatus {
    /// Queued or in flight.
    Pending,
    /// The node applied it.
    Applied,
    /// The node refused it, with its reason.
    Rejected(RejectReason),
    /// No acknowledgement by the deadline (or the gateway could not track it).
    Failed,
}

impl CommandStatus {
    /// `pending`, `applied`, `rejected` or `failed` (the names of `borelink_net`'s states).
    pub fn as_str(self) -> &'static str {
        match self {
            CommandStatus::Pending => CommandState::PENDING,
            CommandStatus::Applied => CommandState::APPLIED,
            CommandStatus::Rejected(_) => CommandState::REJECTED,
            CommandStatus::Failed => CommandState::FAILED,
        }
    }

    /// The node's reason when rejected.
    pub fn reason(self) -> Option<RejectReason> {
        match self {
            CommandStatus::Rejected(r) => Some(r),
            _ => None,
        }
    }

    /// Applied, rejected or failed: nothing more will happen.
    pub fn is_final(self) -> bool {
        self != CommandStatus::Pending
    }

    fn of(state: &CommandState) -> Self {
        match state {
            CommandState::Pending { .. } => CommandStatus::Pending,
            CommandState::Acknowledged(ack) => match ack.outcome {
                CommandOutcome::Applied => CommandStatus::Applied,
                CommandOutcome::Rejected(r) => CommandStatus::Rejected(r),
            },
            CommandState::Failed { .. } => CommandStatus::Failed,
        }
    }
}

/// Why a command could not be started.
#[derive(Debug, thiserror::Error)]
pub enum CommandError {
    #[error("unknown node {0}: never heard by this gateway")]
    UnknownNode(NodeId),
    #[error("node {node} reports no sensor {sensor} (it has {reported:?})")]
    UnknownSensor {
        node: NodeId,
        sensor: u8,
        reported: Vec<u8>,
    },
    #[error("command seq space of node {0} exhausted")]
    SeqExhausted(NodeId),
    #[error("store: {0}")]
    Store(#[from] StoreError),
    #[error("the gateway is shutting down")]
    ShuttingDown,
}

/// A started command: what was sent, and a receiver of its status (ends final).
#[derive(Clone, Debug)]
pub struct CommandTicket {
    pub command_id: u64,
    pub node: NodeId,
    pub sensor: u8,
    pub kind: SampleKind,
    pub seq: u64,
    pub status: watch::Receiver<CommandStatus>,
}

impl CommandTicket {
    /// Waits until the command is final (applied, rejected or failed). The machine fails
    /// it at the push deadline, so this always ends while the gateway runs.
    pub async fn outcome(&mut self) -> CommandStatus {
        match self.status.wait_for(|s| s.is_final()).await {
            Ok(s) => *s,
            Err(_) => CommandStatus::Failed,
        }
    }

    /// The API's view of it now.
    pub fn info(&self) -> CommandInfo {
        info(
            self.command_id,
            self.node,
            self.sensor,
            self.kind,
            self.seq,
            *self.status.borrow(),
        )
    }
}

fn info(
    id: u64,
    node: NodeId,
    sensor: u8,
    kind: SampleKind,
    seq: u64,
    s: CommandStatus,
) -> CommandInfo {
    CommandInfo {
        command_id: id,
        node,
        sensor,
        kind: kind.as_str().to_string(),
        seq,
        state: s.as_str().to_string(),
        reason: s.reason().map(|r| r.as_str().to_string()),
    }
}

/// A signed command handed to the driver loop.
#[derive(Debug)]
pub struct CommandRequest {
    pub command_id: u64,
    pub command: SignedCommand,
    pub status: watch::Sender<CommandStatus>,
}

/// The cloneable handle on the gateway's node commands.
#[derive(Clone)]
pub struct CommandHandle {
    inner: Arc<Inner>,
}

struct Inner {
    reader: Mutex<StoreReader>,
    store: StoreHandle,
    key: SigningKey,
    tx: mpsc::Sender<CommandRequest>,
    /// Serialises seq allocation; the last seq allocated per node this run.
    seqs: tokio::sync::Mutex<HashMap<NodeId, u64>>,
    tracked: Mutex<Tracked>,
}

#[derive(Default)]
struct Tracked {
    next_id: u64,
    tickets: BTreeMap<u64, CommandTicket>,
}

impl CommandHandle {
    /// A handle signing with `key`, persisting seqs through `store` (read back from the
    /// database at `db_path`), sending to the driver loop over `tx`.
    pub fn new(
        db_path: &std::path::Path,
        store: StoreHandle,
        key: SigningKey,
        tx: mpsc::Sender<CommandRequest>,
    ) -> Result<Self, StoreError> {
        Ok(CommandHandle {
            inner: Arc::new(Inner {
                reader: Mutex::new(StoreReader::open(db_path)?),
                store,
                key,
                tx,
                seqs: tokio::sync::Mutex::new(HashMap::new()),
                tracked: Mutex::new(Tracked::default()),
            }),
        })
    }

    async fn read<T: Send + 'static>(
        &self,
        f: impl FnOnce(&StoreReader) -> Result<T, StoreError> + Send + 'static,
    ) -> Result<T, CommandError> {
        let inner = self.inner.clone();
        tokio::task::spawn_blocking(move || {
            let reader = inner.reader.lock().unwrap_or_else(|p| p.into_inner());
            f(&reader)
        })
        .await
        .map_err(|e| CommandError::Store(StoreError::Thread(e.to_string())))?
        .map_err(CommandError::Store)
    }

    /// Asks `node` to send `sensor`'s output as `kind` from its next sample on. The node
    /// must have been heard, and the sensor must be one it reports (when it reported any).
    pub async fn set_output(
        &self,
        node: NodeId,
        sensor: u8,
        kind: SampleKind,
    ) -> Result<CommandTicket, CommandError> {
        let now = unix_ms();
        let (known, sensors) = self
            .read(move |r| Ok((r.node(node, now)?.is_some(), r.reported_sensors(node)?)))
            .await?;
        if !known {
            return Err(CommandError::UnknownNode(node));
        }
        if let Some(list) = sensors.filter(|l| !l.contains(&sensor)) {
            return Err(CommandError::UnknownSensor {
                node,
                sensor,
                reported: list,
            });
        }
        let mut seqs = self.inner.seqs.lock().await;
        let last = match seqs.get(&node) {
            Some(s) => Some(*s),
            None => self.read(move |r| r.command_seq(node)).await?,
        };
        let floor = u64::try_from(now).unwrap_or(0);
        let seq = match last {
            Some(l) => l.checked_add(1).ok_or(CommandError::SeqExhausted(node))?,
            None => 1,
        }
        .max(floor);
        if i64::try_from(seq).is_err() {
            return Err(CommandError::SeqExhausted(node));
        }
        self.inner.store.command_seq(node, seq).await?;
        seqs.insert(node, seq);
        drop(seqs);
        let command = borelink_keys::sign_command(
            &self.inner.key,
            CommandBody {
                target: node,
                seq,
                command: NodeCommand::SetOutput { sensor, kind },
                key_id: [0; 8],
            },
        );
        let (status_tx, status) = watch::channel(CommandStatus::Pending);
        let ticket = {
            let mut t = self.inner.tracked.lock().unwrap_or_else(|p| p.into_inner());
            t.next_id += 1;
            let ticket = CommandTicket {
                command_id: t.next_id,
                node,
                sensor,
                kind,
                seq,
                status,
            };
            if t.tickets.len() >= MAX_TRACKED {
                t.tickets.pop_first();
            }
            t.tickets.insert(ticket.command_id, ticket.clone());
            ticket
        };
        let request = CommandRequest {
            command_id: ticket.command_id,
            command,
            status: status_tx,
        };
        if self.inner.tx.send(request).await.is_err() {
            return Err(CommandError::ShuttingDown);
        }
        tracing::info!(
            command_id = ticket.command_id,
            node,
            sensor,
            kind = kind.as_str(),
            seq,
            "node command started"
        );
        Ok(ticket)
    }

    /// A command started by this gateway run, by id.
    pub fn get(&self, command_id: u64) -> Option<CommandInfo> {
        let t = self.inner.tracked.lock().unwrap_or_else(|p| p.into_inner());
        t.tickets.get(&command_id).map(CommandTicket::info)
    }
}

/// The driver loop's side: machine command ids and their callers' status senders.
#[derive(Default)]
pub struct CommandDriver {
    live: HashMap<CommandId, (u64, watch::Sender<CommandStatus>)>,
}

impl CommandDriver {
    /// Starts `req` on the machine.
    pub fn start(&mut self, gw: &mut Gateway, now: Instant, req: CommandRequest) {
        let id = gw.send_command(now, req.command);
        // The machine may already have failed it (table full): its state says so.
        let status = gw
            .command_state(id)
            .map_or(CommandStatus::Failed, |s| CommandStatus::of(&s));
        self.update_status(id, req.command_id, req.status, status);
    }

    fn update_status(
        &mut self,
        id: CommandId,
        command_id: u64,
        tx: watch::Sender<CommandStatus>,
        status: CommandStatus,
    ) {
        tx.send_replace(status);
        if !status.is_final() {
            self.live.insert(id, (command_id, tx));
        }
    }

    /// A `GatewayEvent::CommandUpdate` from the machine.
    pub fn update(&mut self, id: CommandId, state: &CommandState) {
        let status = CommandStatus::of(state);
        let Some((command_id, tx)) = self.live.remove(&id) else {
            return;
        };
        if status.is_final() {
            tracing::info!(
                command_id,
                state = status.as_str(),
                reason = status.reason().map(RejectReason::as_str),
                "node command finished"
            );
        }
        self.update_status(id, command_id, tx, status);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use borelink_net::GatewayConfig;
    use borelink_proto::CommandAck;

    #[test]
    fn status_follows_the_machine_and_names_match_the_net_states() {
        let mut gw = Gateway::new(GatewayConfig::default(), Instant::ZERO);
        let key = SigningKey::from_bytes(&[1; 32]);
        let command = borelink_keys::sign_command(
            &key,
            CommandBody {
                target: 3,
                seq: 5,
                command: NodeCommand::SetOutput {
                    sensor: 0,
                    kind: SampleKind::Raw,
                },
                key_id: [0; 8],
            },
        );
        let (tx, rx) = watch::channel(CommandStatus::Failed);
        let mut d = CommandDriver::default();
        d.start(
            &mut gw,
            Instant::ZERO,
            CommandRequest {
                command_id: 9,
                command,
                status: tx,
            },
        );
        assert_eq!(*rx.borrow(), CommandStatus::Pending);
        let id = CommandId(1);
        d.update(id, &CommandState::Pending { attempts: 1 });
        assert_eq!(*rx.borrow(), CommandStatus::Pending);
        let ack = CommandAck {
            node: 3,
            seq: 5,
            outcome: CommandOutcome::Rejected(RejectReason::StaleVersion),
        };
        d.update(id, &CommandState::Acknowledged(ack));
        let s = *rx.borrow();
        assert_eq!(s, CommandStatus::Rejected(RejectReason::StaleVersion));
        assert_eq!(
            (s.as_str(), s.reason().map(|r| r.as_str())),
            ("rejected", Some("stale_version"))
        );
        assert!(d.live.is_empty(), "final commands are forgotten");
        // A late update for it changes nothing.
        d.update(id, &CommandState::Failed { attempts: 2 });
        assert_eq!(*rx.borrow(), s);
        let i = info(1, 3, 0, SampleKind::Corrected, 5, CommandStatus::Applied);
        assert_eq!(
            (i.kind.as_str(), i.state.as_str(), i.reason),
            ("corrected", "applied", None)
        );
    }
}
