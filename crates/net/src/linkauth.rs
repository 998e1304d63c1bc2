//! The link layer's authentication (`[auth]` configured): every transmission is sealed
//! with a 4-byte tag under the string's link key, and every received frame is opened
//! (tag and freshness checked) before any handler sees it. Without `[auth]` this module is
//! not used and the bytes on the wire are exactly those of the unauthenticated protocol.
//!
//! Sealed form (`docs/protocol.md`, "Authenticated frames"): the CRC-32C trailer is
//! replaced by `counter ++ tag`, `COBS(postcard(frame) ++ counter ++ tag) ++ 0x00`, where
//! `counter` is the sender's transmission counter (one per boot, every transmission a new
//! value, retransmissions included): its low 16 bits little-endian (2 bytes) on every frame
//! but a beacon, its low 48 bits big-endian (6 bytes) on a beacon. The tag is
//! `borelink_auth::LinkKey::tag(sender's boot epoch, full counter, postcard(frame))`.
//!
//! A receiver keeps, per authenticated sender, up to [`TRACKS_PER_SENDER`] *tracks*: a
//! boot epoch (learned only from authenticated beacons) and a [`ReplayWindow`] over the
//! sender's counter, each with when it was last heard. A frame is judged by the track of
//! its epoch it fits (not below the window, at most [`TRACK_JUMP`] above the top); a beacon
//! carries its counter in full, so a receiver that missed many frames resynchronises at the
//! next one. A beacon of a higher epoch (a reboot) or a frame far beyond every track of its
//! epoch starts a new track *beside* the others instead of replacing them: the link key is
//! string-wide, so an insider can seal link-authentic frames under any sender id, and a
//! forged higher epoch or a counter far ahead must not put the real sender's frames below a
//! window (refused as replays: a denial of service from one frame). A track unheard for
//! `stale` is forgotten (never the one just heard); a new track needs a free place, so a
//! burst of forgeries cannot push out a track still heard. A track forgotten while one of a
//! higher epoch is still heard (the sender rebooted) raises the sender's *floor*: an epoch
//! at or below it is refused (an older boot), and so is anything below a track's window; a
//! forger's epoch that goes quiet raises nothing, so a real reboot below it is accepted.
//! Residual insider powers (routing lies, denying a rebooted sender while it keeps
//! forging) are in `docs/security.md`. Everything the machine does with a frame happens
//! after the frame was opened, on the frame with a valid CRC restored, so the handlers are
//! those of the unauthenticated protocol.

use crate::time::{Duration, Instant};
use crate::wire;
use crate::DropReason;
use borelink_auth::{Freshness, LinkKey, ReplayWindow, E2E_TAG_LEN, LINK_TAG_LEN};
use borelink_proto::{
    cobs, Frame, Message, NodeId, CRC32C, FRAME_DELIMITER, MAX_FRAME_LEN, MAX_PAYLOAD_LEN,
    PROTOCOL_VERSION,
};
use std::borrow::Cow;
use std::collections::BTreeMap;

/// Bytes of the counter on a frame that is not a beacon.
pub const SHORT_COUNTER_LEN: usize = 2;
/// Bytes of the counter on a beacon.
pub const BEACON_COUNTER_LEN: usize = 6;
/// The counter never reaches this (48 bits: a frame every microsecond for 8.9 years); a
/// sender that would stops sending rather than reuse a value.
pub const COUNTER_LIMIT: u64 = 1 << 48;
/// Largest sealed payload (a largest frame's payload with a beacon's trailer).
const MAX_SEALED_PAYLOAD: usize = MAX_PAYLOAD_LEN + BEACON_COUNTER_LEN;
/// Postcard's variant index of `Message::Beacon`.
const BEACON_TAG: u8 = 0;
const CRC_LEN: usize = 4;

/// The link keys of one station: the key it seals with and, during a key changeover, one
/// more key it also accepts (docs/security.md, "Rotation").
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LinkKeys {
    pub send: LinkKey,
    pub also_accept: Option<LinkKey>,
}

/// Does a message of this postcard variant index carry an end-to-end tag (with `[auth]`:
/// `Samples`, `Status`, `Params`, `ParamAck`, `EndToEndAck`, `Command`, `CommandAck`; not
/// `Beacon` or `LinkAck`, which never leave their hop)?
pub fn carries_e2e(variant: u8) -> bool {
    matches!(variant, 1..=5 | 7 | 8)
}

/// A frame that passed the link check.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Opened {
    /// The frame in its unauthenticated form (valid CRC-32C, the message's postcard bytes
    /// without the end-to-end tag): what the handlers decode.
    pub datagram: Vec<u8>,
    /// The message's end-to-end tag (the 8 bytes after its postcard bytes), for the kinds
    /// that carry one ([`carries_e2e`]).
    pub e2e: Option<[u8; E2E_TAG_LEN]>,
}

/// Why a received frame was refused by the link check.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Refused {
    /// Not a frame at all (COBS, length, version): counted `corrupt` as without auth.
    Corrupt,
    /// A valid CRC-32C where the tag should be: an unauthenticated station.
    MissingTag,
    /// The tag does not verify under any accepted key.
    BadTag,
    /// An authentic frame seen already, older than the window, or from an older epoch.
    Replay,
    /// A frame (not a beacon) from a sender whose boot epoch is not known yet (no
    /// authenticated beacon heard from it).
    UnknownSender,
    /// The station's own frame heard back: ignored, not counted (as without auth).
    Own,
}

impl Refused {
    /// The drop reason it is counted under (`None`: not counted).
    pub fn reason(self) -> Option<DropReason> {
        match self {
            Refused::Corrupt => Some(DropReason::Corrupt),
            Refused::MissingTag => Some(DropReason::MissingTag),
            Refused::BadTag => Some(DropReason::BadLinkTag),
            Refused::Replay => Some(DropReason::Replay),
            Refused::UnknownSender => Some(DropReason::UnknownSender),
            Refused::Own => None,
        }
    }
}

/// Most tracks remembered per sender (one per boot epoch or counter jump heard recently).
pub const TRACKS_PER_SENDER: usize = 4;
/// A frame at most this far ahead of a track's top moves that track; one further ahead
/// starts a track of its own, so one forged frame far ahead cannot put the sender's
/// genuine frames below a window (docs/security.md, "Insiders at the link layer").
pub const TRACK_JUMP: u64 = 4096;

/// How long a sender's track lasts unheard, for a station beaconing every
/// `beacon_interval`: four intervals, at least 10 s (a live neighbour is heard far more often).
pub fn stale_after(beacon_interval: Duration) -> Duration {
    beacon_interval
        .saturating_mul(4)
        .max(Duration::from_secs(10))
}

/// One line of a sender's transmissions: a boot epoch, a replay window over the counter,
/// and when it was last heard.
#[derive(Clone, Debug)]
struct Track {
    epoch: u32,
    window: ReplayWindow,
    heard: Instant,
}

impl Track {
    fn top(&self) -> u64 {
        self.window.top().unwrap_or(0)
    }

    /// Is `counter` (of this track's epoch) this track's to judge: not below its window
    /// and at most [`TRACK_JUMP`] above its top?
    fn fits(&self, counter: u64) -> bool {
        counter.saturating_add(borelink_auth::WINDOW) > self.top()
            && counter <= self.top().saturating_add(TRACK_JUMP)
    }
}

#[derive(Clone, Debug)]
struct Sender {
    /// At most [`TRACKS_PER_SENDER`], never empty.
    tracks: Vec<Track>,
    /// Epochs at or below this are over: a track forgotten while one of a higher epoch was
    /// still heard (the sender rebooted) leaves its epoch here, so its beacons and frames
    /// are refused from then on. A forgotten track above every other (a forger's epoch that
    /// went quiet) leaves nothing, so a forger cannot push the floor up for the real sender.
    floor: Option<u32>,
    /// Order of the last accepted frame (eviction of the least recently heard sender).
    last: u64,
}

/// One station's link authentication state.
#[derive(Debug)]
pub struct LinkAuth {
    me: NodeId,
    my_epoch: u32,
    keys: LinkKeys,
    counter: u64,
    senders: BTreeMap<NodeId, Sender>,
    capacity: usize,
    accepted: u64,
    /// A track not heard for this long is forgotten (never a sender's last one).
    stale: Duration,
}

/// A received frame as the handlers take it, and its message's end-to-end tag.
pub(crate) type Received<'a> = (Cow<'a, [u8]>, Option<[u8; E2E_TAG_LEN]>);

/// What a machine does first with a heard datagram: without `[auth]` it is taken as it is;
/// with it, it is opened (the frame in its unauthenticated form and the message's end-to-end
/// tag) or refused with the reason to count (`None`: the station's own frame, not counted).
pub(crate) fn receive<'a>(
    auth: Option<&mut LinkAuth>,
    now: Instant,
    datagram: &'a [u8],
) -> Result<Received<'a>, Option<DropReason>> {
    match auth {
        None => Ok((Cow::Borrowed(datagram), None)),
        Some(a) => match a.open(now, datagram) {
            Ok(o) => Ok((Cow::Owned(o.datagram), o.e2e)),
            Err(refused) => Err(refused.reason()),
        },
    }
}

/// Where an authentic frame goes among its sender's tracks.
enum Place {
    /// Judged by this track's window.
    Track(usize),
    /// A new track (a higher epoch, or a counter beyond every track of its epoch).
    New,
}

impl LinkAuth {
    /// `capacity` bounds the senders remembered (the least recently heard is forgotten
    /// first; a forgotten sender is learned again from its next beacon). `stale`: how long
    /// a sender's track lasts unheard (a few beacon intervals), once another is newer.
    pub fn new(
        me: NodeId,
        my_epoch: u32,
        keys: LinkKeys,
        capacity: usize,
        stale: Duration,
    ) -> Self {
        LinkAuth {
            me,
            my_epoch,
            keys,
            counter: 0,
            senders: BTreeMap::new(),
            capacity: capacity.max(4),
            accepted: 0,
            stale,
        }
    }

    /// The next counter value this station will seal with.
    #[cfg(test)]
    pub fn counter(&self) -> u64 {
        self.counter
    }

    /// Seal one datagram built by the machine (CRC-32C form): `None` if it is not one (a
    /// bug) or the counter is exhausted.
    pub fn seal(&mut self, datagram: &[u8]) -> Option<Vec<u8>> {
        let mut payload = cobs_payload(datagram, MAX_FRAME_LEN)?;
        let n = payload.len().checked_sub(CRC_LEN)?;
        payload.truncate(n);
        let (header, hlen) = wire::parse_header_len(&payload)?;
        let beacon = header.receiver.is_none() && payload.get(hlen) == Some(&BEACON_TAG);
        if self.counter >= COUNTER_LIMIT {
            return None;
        }
        let counter = self.counter;
        self.counter += 1;
        let tag = self.keys.send.tag(self.my_epoch, counter, &payload);
        if beacon {
            payload.extend_from_slice(&counter.to_be_bytes()[8 - BEACON_COUNTER_LEN..]);
        } else {
            payload.extend_from_slice(&(counter as u16).to_le_bytes());
        }
        payload.extend_from_slice(&tag);
        let mut out = Vec::with_capacity(cobs::max_encoded_len(payload.len()) + 1);
        cobs::encode_into(&payload, &mut out);
        out.push(FRAME_DELIMITER);
        Some(out)
    }

    fn authentic(&self, epoch: u32, counter: u64, body: &[u8], tag: &[u8]) -> bool {
        self.keys.send.verify(epoch, counter, body, tag)
            || self
                .keys
                .also_accept
                .as_ref()
                .is_some_and(|k| k.verify(epoch, counter, body, tag))
    }

    /// Open one received datagram heard at `now`: on success, the frame in its
    /// unauthenticated form (valid CRC-32C, same postcard bytes) for the machine's handlers.
    pub fn open(&mut self, now: Instant, datagram: &[u8]) -> Result<Opened, Refused> {
        let payload =
            cobs_payload(datagram, MAX_FRAME_LEN + BEACON_COUNTER_LEN).ok_or(Refused::Corrupt)?;
        let n = payload.len();
        if !(1 + SHORT_COUNTER_LEN + LINK_TAG_LEN..=MAX_SEALED_PAYLOAD).contains(&n) {
            return Err(Refused::Corrupt);
        }
        let missing_or = |r: Refused| {
            let (rest, crc) = payload.split_at(n - CRC_LEN);
            if CRC32C.checksum(rest).to_le_bytes() == crc {
                Refused::MissingTag
            } else {
                r
            }
        };
        if payload[0] != PROTOCOL_VERSION {
            return Err(missing_or(Refused::Corrupt));
        }
        let (header, hlen) = wire::parse_header_len(&payload).ok_or(Refused::Corrupt)?;
        if header.sender == self.me {
            return Err(Refused::Own);
        }
        let beacon = header.receiver.is_none() && payload.get(hlen) == Some(&BEACON_TAG);
        let counter_len = if beacon {
            BEACON_COUNTER_LEN
        } else {
            SHORT_COUNTER_LEN
        };
        let Some(body_len) = n.checked_sub(counter_len + LINK_TAG_LEN) else {
            return Err(missing_or(Refused::Corrupt));
        };
        if body_len <= hlen {
            return Err(missing_or(Refused::Corrupt));
        }
        let (body, trailer) = payload.split_at(body_len);
        let (counter_bytes, tag) = trailer.split_at(counter_len);
        let variant = payload[hlen];
        let restored_beacon = if beacon { Some(restore(body)) } else { None };
        let tracks: &[Track] = self
            .senders
            .get(&header.sender)
            .map_or(&[], |s| &s.tracks[..]);
        let (epoch, counter) = if beacon {
            let Ok(Frame {
                message: Message::Beacon(b),
                ..
            }) = borelink_proto::decode_datagram(restored_beacon.as_deref().unwrap_or_default())
            else {
                return Err(missing_or(Refused::Corrupt));
            };
            let mut full = [0u8; 8];
            full[8 - BEACON_COUNTER_LEN..].copy_from_slice(counter_bytes);
            let (epoch, counter) = (b.boot_epoch, u64::from_be_bytes(full));
            if !self.authentic(epoch, counter, body, tag) {
                return Err(missing_or(Refused::BadTag));
            }
            (epoch, counter)
        } else {
            if tracks.is_empty() {
                return Err(missing_or(Refused::UnknownSender));
            }
            // The low 16 bits extended against each track (at most TRACKS_PER_SENDER
            // tags): the one whose epoch and full counter the tag binds, the most
            // recently heard first.
            let low = u64::from(u16::from_le_bytes([counter_bytes[0], counter_bytes[1]]));
            let mut order: Vec<&Track> = tracks.iter().collect();
            order.sort_by_key(|t| core::cmp::Reverse(t.heard));
            let Some(found) = order.iter().find_map(|t| {
                let c = t.window.extend(low, 16);
                self.authentic(t.epoch, c, body, tag)
                    .then_some((t.epoch, c))
            }) else {
                return Err(missing_or(Refused::BadTag));
            };
            found
        };
        let (datagram, e2e) = match restored_beacon {
            Some(d) => (d, None),
            None if carries_e2e(variant) => {
                let Some(msg_len) = body.len().checked_sub(E2E_TAG_LEN).filter(|&l| l > hlen)
                else {
                    return Err(Refused::Corrupt);
                };
                let (msg, tag) = body.split_at(msg_len);
                let mut t = [0u8; E2E_TAG_LEN];
                t.copy_from_slice(tag);
                (restore(msg), Some(t))
            }
            None => (restore(body), None),
        };
        // Authentic: now freshness, then (only then) the sender's state moves.
        let floor = self.senders.get(&header.sender).and_then(|s| s.floor);
        let place = place(tracks, floor, epoch, counter)?;
        self.accepted += 1;
        let order = self.accepted;
        let stale = self.stale;
        if !self.senders.contains_key(&header.sender) && self.senders.len() >= self.capacity {
            if let Some(old) = self.senders.iter().min_by_key(|(_, s)| s.last) {
                let old = *old.0;
                self.senders.remove(&old);
            }
        }
        let sender = self.senders.entry(header.sender).or_insert(Sender {
            tracks: Vec::new(),
            floor: None,
            last: order,
        });
        sender.last = order;
        match place {
            Place::Track(i) => {
                let t = &mut sender.tracks[i];
                t.window.accept(counter);
                t.heard = now;
                merge_overlapping(&mut sender.tracks, i);
                // Tracks unheard for `stale` are forgotten (the one just heard stays).
                sender.forget_stale(now, stale);
            }
            Place::New => {
                // A new track needs a free place: a burst of forged epochs or jumps cannot
                // push out a track that is still heard (refused instead, as a replay).
                sender.forget_stale(now, stale);
                if sender.tracks.len() >= TRACKS_PER_SENDER {
                    return Err(Refused::Replay);
                }
                let mut window = ReplayWindow::new();
                window.accept(counter);
                sender.tracks.push(Track {
                    epoch,
                    window,
                    heard: now,
                });
            }
        }
        Ok(Opened { datagram, e2e })
    }
}

impl Sender {
    /// Forget the tracks unheard for `stale`; one forgotten below a track still heard
    /// raises the floor to its epoch.
    fn forget_stale(&mut self, now: Instant, stale: Duration) {
        let live = |t: &Track| now.saturating_duration_since(t.heard) < stale;
        let highest_live = self
            .tracks
            .iter()
            .filter(|t| live(t))
            .map(|t| t.epoch)
            .max();
        for t in self.tracks.iter().filter(|t| !live(t)) {
            if highest_live.is_some_and(|h| h > t.epoch) {
                self.floor = Some(self.floor.map_or(t.epoch, |f| f.max(t.epoch)));
            }
        }
        self.tracks.retain(live);
    }
}

/// Where an authentic `(epoch, counter)` goes among a sender's `tracks`, or why it is a
/// replay. The track of that epoch with the highest top among those it fits is the judge;
/// a frame fitting none starts a track only if it is beyond every track of its epoch (a
/// jump ahead) or, of an epoch not remembered, above `floor` (a reboot; the epoch need not
/// be above a forger's): a frame below a window, or of an epoch over, is refused.
fn place(tracks: &[Track], floor: Option<u32>, epoch: u32, counter: u64) -> Result<Place, Refused> {
    if tracks.is_empty() {
        return Ok(Place::New);
    }
    let judge = tracks
        .iter()
        .enumerate()
        .filter(|(_, t)| t.epoch == epoch && t.fits(counter))
        .max_by_key(|(_, t)| t.top());
    if let Some((i, t)) = judge {
        return match t.window.check(counter) {
            Freshness::Fresh => Ok(Place::Track(i)),
            _ => Err(Refused::Replay),
        };
    }
    let same: Vec<&Track> = tracks.iter().filter(|t| t.epoch == epoch).collect();
    let beyond = if same.is_empty() {
        floor.is_none_or(|f| epoch > f)
    } else {
        same.iter()
            .all(|t| counter > t.top().saturating_add(TRACK_JUMP))
    };
    if beyond {
        Ok(Place::New)
    } else {
        Err(Refused::Replay)
    }
}

/// After track `i` moved: a track of the same epoch whose window it now overlaps is
/// merged into whichever of the two is ahead (one window, the union of both bitmaps).
fn merge_overlapping(tracks: &mut Vec<Track>, i: usize) {
    let (epoch, top) = (tracks[i].epoch, tracks[i].top());
    let Some(j) = (0..tracks.len()).find(|&j| {
        j != i && tracks[j].epoch == epoch && tracks[j].top().abs_diff(top) < borelink_auth::WINDOW
    }) else {
        return;
    };
    let (keep, drop) = if tracks[i].top() >= tracks[j].top() {
        (i, j)
    } else {
        (j, i)
    };
    let other = tracks[drop].clone();
    let k = &mut tracks[keep];
    k.window.absorb(&other.window);
    k.heard = k.heard.max(other.heard);
    tracks.remove(drop);
}

/// The COBS-decoded payload of a datagram (delimiter optional, only as the last byte), or
/// `None`.
fn cobs_payload(datagram: &[u8], max_block: usize) -> Option<Vec<u8>> {
    let block = match datagram.iter().position(|&b| b == FRAME_DELIMITER) {
        Some(end) if end + 1 != datagram.len() => return None,
        Some(end) => &datagram[..end],
        None => datagram,
    };
    if block.is_empty() || block.len() >= max_block {
        return None;
    }
    let mut buf = block.to_vec();
    let n = cobs::decode_in_place(&mut buf).ok()?;
    buf.truncate(n);
    Some(buf)
}

/// `COBS(body ++ CRC-32C(body)) ++ 0x00`: the unauthenticated datagram of `body`.
fn restore(body: &[u8]) -> Vec<u8> {
    let mut payload = Vec::with_capacity(body.len() + CRC_LEN);
    payload.extend_from_slice(body);
    payload.extend_from_slice(&CRC32C.checksum(body).to_le_bytes());
    let mut out = Vec::with_capacity(cobs::max_encoded_len(payload.len()) + 1);
    cobs::encode_into(&payload, &mut out);
    out.push(FRAME_DELIMITER);
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use borelink_auth::MasterKey;
    use borelink_proto::{encode_frame, Beacon, LinkAck};

    const STALE: Duration = Duration::from_secs(20);
    const T0: Instant = Instant(1_000_000);

    fn keys(seed: u8) -> LinkKeys {
        LinkKeys {
            send: MasterKey::from_bytes([seed; 32]).link_key(),
            also_accept: None,
        }
    }

    fn beacon(sender: NodeId, seq: u16, epoch: u32) -> Vec<u8> {
        encode_frame(&wire::frame(
            sender,
            None,
            0,
            Message::Beacon(Beacon {
                rank: 16,
                hops: 1,
                parent: Some(0),
                seq,
                boot_epoch: epoch,
                route_seq: 0,
            }),
        ))
        .unwrap()
    }

    fn unicast(sender: NodeId, to: NodeId, seq: u16) -> Vec<u8> {
        encode_frame(&wire::frame(
            sender,
            Some(to),
            seq,
            Message::LinkAck(LinkAck {
                cumulative: seq,
                selective: 0,
            }),
        ))
        .unwrap()
    }

    #[test]
    fn sealed_frames_open_to_the_same_frame_and_tamper_fails() {
        let mut a = LinkAuth::new(1, 7, keys(1), 8, STALE);
        let mut b = LinkAuth::new(2, 3, keys(1), 8, STALE);
        let plain = beacon(1, 1, 7);
        let sealed = a.seal(&plain).unwrap();
        assert_ne!(sealed, plain);
        // Trailer: the CRC (4) becomes counter (6, a beacon) + tag (4).
        assert_eq!(
            cobs_payload(&sealed, 9000).unwrap().len(),
            cobs_payload(&plain, 9000).unwrap().len() + 6
        );
        assert_eq!(b.open(T0, &sealed).map(|o| o.datagram), Ok(plain));
        let data = unicast(1, 2, 40);
        let sealed = a.seal(&data).unwrap();
        assert_eq!(
            cobs_payload(&sealed, 9000).unwrap().len(),
            cobs_payload(&data, 9000).unwrap().len() + 2
        );
        let mut bad = sealed.clone();
        let mid = bad.len() / 2;
        bad[mid] ^= 0x04;
        assert!(matches!(
            b.open(T0, &bad),
            Err(Refused::BadTag | Refused::Corrupt)
        ));
        assert_eq!(
            b.open(T0, &sealed).map(|o| (o.datagram, o.e2e)),
            Ok((data, None))
        );
        assert_eq!(
            b.open(T0, &sealed),
            Err(Refused::Replay),
            "the same transmission twice"
        );
        assert_eq!(b.open(T0, &unicast(1, 2, 41)), Err(Refused::MissingTag));
        assert_eq!(b.open(T0, &beacon(1, 2, 7)), Err(Refused::MissingTag));
        let mut stranger = LinkAuth::new(1, 7, keys(2), 8, STALE);
        assert_eq!(
            b.open(T0, &stranger.seal(&unicast(1, 2, 42)).unwrap()),
            Err(Refused::BadTag)
        );
        assert_eq!(
            b.open(T0, &stranger.seal(&beacon(1, 3, 99)).unwrap()),
            Err(Refused::BadTag)
        );
        assert_eq!(
            b.open(T0, &a.seal(&unicast(2, 1, 1)).unwrap()),
            Err(Refused::Own)
        );
    }

    #[test]
    fn frames_before_the_senders_first_beacon_are_refused_then_accepted() {
        let mut a = LinkAuth::new(1, 7, keys(1), 8, STALE);
        let mut b = LinkAuth::new(2, 3, keys(1), 8, STALE);
        let early = a.seal(&unicast(1, 2, 5)).unwrap();
        assert_eq!(b.open(T0, &early), Err(Refused::UnknownSender));
        b.open(T0, &a.seal(&beacon(1, 1, 7)).unwrap()).unwrap();
        b.open(T0, &a.seal(&unicast(1, 2, 5)).unwrap()).unwrap();
        // The early frame is older than the beacon but inside the window and never seen:
        // still accepted once (reordering).
        assert!(b.open(T0, &early).is_ok());
        assert_eq!(b.open(T0, &early), Err(Refused::Replay));
    }

    /// The counter's 16 bits wrap many times; every transmission is accepted exactly once,
    /// and a frame recorded one wrap ago is refused (its full counter differs).
    #[test]
    fn replays_across_u16_wrap_are_refused_and_fresh_frames_pass() {
        let mut a = LinkAuth::new(1, 7, keys(1), 8, STALE);
        let mut b = LinkAuth::new(2, 3, keys(1), 8, STALE);
        b.open(T0, &a.seal(&beacon(1, 1, 7)).unwrap()).unwrap();
        let mut recorded = Vec::new();
        for i in 0..200_000u32 {
            let s = a.seal(&unicast(1, 2, i as u16)).unwrap();
            if i % 1000 == 0 {
                recorded.push(s.clone());
            }
            // Every 37th frame is lost (the receiver never sees it).
            if i % 37 != 0 {
                assert!(b.open(T0, &s).is_ok(), "frame {i}");
            }
        }
        assert!(a.counter() > 3 * 65_536);
        for r in &recorded {
            assert!(matches!(
                b.open(T0, r),
                Err(Refused::Replay | Refused::BadTag)
            ));
        }
        assert!(b.open(T0, &a.seal(&unicast(1, 2, 9)).unwrap()).is_ok());
    }

    #[test]
    fn a_rebooted_sender_is_accepted_from_its_new_beacon_and_old_epochs_refused() {
        let mut b = LinkAuth::new(2, 3, keys(1), 8, STALE);
        let mut old = LinkAuth::new(1, 7, keys(1), 8, STALE);
        let old_beacon = old.seal(&beacon(1, 1, 7)).unwrap();
        b.open(T0, &old_beacon).unwrap();
        for i in 0..100 {
            b.open(T0, &old.seal(&unicast(1, 2, i)).unwrap()).unwrap();
        }
        let old_frame = old.seal(&unicast(1, 2, 100)).unwrap();
        let late_old_frame = old.seal(&unicast(1, 2, 101)).unwrap();
        // Reboot: epoch 8, counter from 0 again.
        let mut new = LinkAuth::new(1, 8, keys(1), 8, STALE);
        assert_eq!(
            b.open(T0, &new.seal(&unicast(1, 2, 0)).unwrap()),
            Err(Refused::BadTag)
        );
        b.open(T0, &new.seal(&beacon(1, 1, 8)).unwrap()).unwrap();
        b.open(T0, &new.seal(&unicast(1, 2, 1)).unwrap()).unwrap();
        // The old boot's track lasts while it is recent (its genuine, never-seen frames
        // pass once; what was heard stays a replay) ...
        assert!(b.open(T0, &old_frame).is_ok());
        assert_eq!(b.open(T0, &old_frame), Err(Refused::Replay));
        assert_eq!(b.open(T0, &old_beacon), Err(Refused::Replay));
        // ... and is forgotten once unheard for STALE while the new boot is heard: then
        // everything of the old boot is refused.
        let later = T0 + STALE + Duration::from_secs(1);
        b.open(later, &new.seal(&unicast(1, 2, 2)).unwrap())
            .unwrap();
        assert_eq!(b.senders[&1].tracks.len(), 1);
        assert_eq!(b.open(later, &late_old_frame), Err(Refused::BadTag));
        assert_eq!(b.open(later, &old_beacon), Err(Refused::Replay));
        assert_eq!(
            b.open(later, &old.seal(&beacon(1, 2, 7)).unwrap()),
            Err(Refused::Replay)
        );
        assert!(b.open(later, &new.seal(&beacon(1, 2, 8)).unwrap()).is_ok());
    }

    /// The real sender 1 (epoch 7) and an insider holding the string key who seals frames
    /// under sender 1 with a forged epoch or a counter far ahead. Every genuine frame of 1
    /// must still pass exactly once (replays of it refused), whatever the insider sent.
    fn real_sender_survives(forge: impl Fn(&mut LinkAuth, &mut LinkAuth, Instant)) {
        let mut b = LinkAuth::new(2, 3, keys(1), 8, STALE);
        let mut real = LinkAuth::new(1, 7, keys(1), 8, STALE);
        b.open(T0, &real.seal(&beacon(1, 1, 7)).unwrap()).unwrap();
        let mut heard = Vec::new();
        for round in 0..50u64 {
            let now = T0 + Duration::from_millis(100 * round);
            forge(&mut b, &mut real, now);
            for i in 0..20 {
                let f = real.seal(&unicast(1, 2, i)).unwrap();
                assert!(b.open(now, &f).is_ok(), "round {round}, frame {i}");
                heard.push(f);
            }
            if round % 10 == 0 {
                let bcn = real.seal(&beacon(1, round as u16, 7)).unwrap();
                assert!(b.open(now, &bcn).is_ok(), "round {round}, beacon");
                heard.push(bcn);
            }
        }
        let now = T0 + Duration::from_secs(5);
        for f in heard.iter().rev().take(200) {
            assert!(b.open(now, f).is_err(), "a replay of a genuine frame");
        }
        assert!(b.senders[&1].tracks.len() <= TRACKS_PER_SENDER);
    }

    #[test]
    fn an_insiders_higher_epoch_under_a_senders_id_does_not_lock_the_sender_out() {
        real_sender_survives(|b, _, now| {
            let mut insider = LinkAuth::new(1, u32::MAX, keys(1), 8, STALE);
            insider.counter = (now.as_micros() - T0.as_micros()) / 10_000;
            assert!(b
                .open(now, &insider.seal(&beacon(1, 9, u32::MAX)).unwrap())
                .is_ok());
            assert!(b
                .open(now, &insider.seal(&unicast(1, 2, 3)).unwrap())
                .is_ok());
        });
    }

    #[test]
    fn an_insiders_counter_far_ahead_under_a_senders_epoch_does_not_lock_the_sender_out() {
        real_sender_survives(|b, real, now| {
            // Beacons carry the full counter: one at 2^40, and frames 30 000 ahead of the
            // real sender's counter (its 16 low bits extend to that).
            let mut insider = LinkAuth::new(1, 7, keys(1), 8, STALE);
            insider.counter = 1 << 40;
            let _ = b.open(now, &insider.seal(&beacon(1, 9, 7)).unwrap());
            insider.counter = real.counter + 30_000;
            let _ = b.open(now, &insider.seal(&unicast(1, 2, 3)).unwrap());
            insider.counter = real.counter + 5_000;
            let _ = b.open(now, &insider.seal(&unicast(1, 2, 4)).unwrap());
        });
    }

    #[test]
    fn a_burst_of_forged_epochs_cannot_push_out_a_heard_track_and_expires() {
        let mut b = LinkAuth::new(2, 3, keys(1), 8, STALE);
        let mut real = LinkAuth::new(1, 7, keys(1), 8, STALE);
        b.open(T0, &real.seal(&beacon(1, 1, 7)).unwrap()).unwrap();
        let mut refused = 0;
        for e in 100..110 {
            let mut insider = LinkAuth::new(1, e, keys(1), 8, STALE);
            if b.open(T0, &insider.seal(&beacon(1, 1, e)).unwrap())
                .is_err()
            {
                refused += 1;
            }
        }
        assert_eq!(refused, 10 - (TRACKS_PER_SENDER - 1));
        assert!(b.open(T0, &real.seal(&unicast(1, 2, 1)).unwrap()).is_ok());
        // The real sender reboots to epoch 8, below the forged ones: refused while they are
        // recent, accepted once they went unheard for STALE (the real one was heard).
        let mut rebooted = LinkAuth::new(1, 8, keys(1), 8, STALE);
        assert_eq!(
            b.open(T0, &rebooted.seal(&beacon(1, 1, 8)).unwrap()),
            Err(Refused::Replay)
        );
        let later = T0 + STALE + Duration::from_secs(1);
        assert!(b
            .open(later, &real.seal(&unicast(1, 2, 2)).unwrap())
            .is_ok());
        assert!(b
            .open(later, &rebooted.seal(&beacon(1, 2, 8)).unwrap())
            .is_ok());
        assert!(b
            .open(later, &rebooted.seal(&unicast(1, 2, 3)).unwrap())
            .is_ok());
    }

    /// A forger under sender 1 with a far newer epoch is heard first and keeps sending; the
    /// real sender 1 joins at epoch 1, goes quiet longer than STALE (its track forgotten,
    /// the floor at 1) and reboots to epoch 2, below the forger's: accepted; its old boot
    /// stays refused.
    #[test]
    fn a_real_reboot_below_a_forgers_epoch_is_accepted_and_the_old_boot_refused() {
        let mut b = LinkAuth::new(2, 3, keys(1), 8, STALE);
        let mut forger = LinkAuth::new(1, 1_000_000, keys(1), 8, STALE);
        let mut real = LinkAuth::new(1, 1, keys(1), 8, STALE);
        assert!(b
            .open(T0, &forger.seal(&beacon(1, 1, 1_000_000)).unwrap())
            .is_ok());
        let old_beacon = real.seal(&beacon(1, 1, 1)).unwrap();
        assert!(b.open(T0, &old_beacon).is_ok());
        assert!(b.open(T0, &real.seal(&unicast(1, 2, 1)).unwrap()).is_ok());
        let later = T0 + STALE + Duration::from_secs(1);
        assert!(b
            .open(later, &forger.seal(&unicast(1, 2, 2)).unwrap())
            .is_ok());
        assert_eq!(b.senders[&1].floor, Some(1));
        let mut rebooted = LinkAuth::new(1, 2, keys(1), 8, STALE);
        assert!(b
            .open(later, &rebooted.seal(&beacon(1, 1, 2)).unwrap())
            .is_ok());
        assert!(b
            .open(later, &rebooted.seal(&unicast(1, 2, 3)).unwrap())
            .is_ok());
        assert_eq!(b.open(later, &old_beacon), Err(Refused::Replay));
        assert_eq!(
            b.open(later, &real.seal(&beacon(1, 2, 1)).unwrap()),
            Err(Refused::Replay)
        );
    }

    /// Rotation: a receiver that also accepts the next key talks to senders on either key;
    /// after everyone switched, the old key is refused.
    #[test]
    fn a_changeover_accepts_both_keys_then_only_the_new() {
        let (old, new) = (keys(1).send, keys(2).send);
        let mut on_old = LinkAuth::new(
            1,
            1,
            LinkKeys {
                send: old.clone(),
                also_accept: None,
            },
            8,
            STALE,
        );
        let mut on_new = LinkAuth::new(
            3,
            1,
            LinkKeys {
                send: new.clone(),
                also_accept: None,
            },
            8,
            STALE,
        );
        let mut both = LinkAuth::new(
            2,
            1,
            LinkKeys {
                send: new.clone(),
                also_accept: Some(old.clone()),
            },
            8,
            STALE,
        );
        assert!(both
            .open(T0, &on_old.seal(&beacon(1, 1, 1)).unwrap())
            .is_ok());
        assert!(both
            .open(T0, &on_new.seal(&beacon(3, 1, 1)).unwrap())
            .is_ok());
        let mut only_new = LinkAuth::new(
            2,
            1,
            LinkKeys {
                send: new,
                also_accept: None,
            },
            8,
            STALE,
        );
        assert_eq!(
            only_new.open(T0, &on_old.seal(&beacon(1, 2, 1)).unwrap()),
            Err(Refused::BadTag)
        );
        assert!(only_new
            .open(T0, &on_new.seal(&beacon(3, 2, 1)).unwrap())
            .is_ok());
    }

    #[test]
    fn the_sender_table_is_bounded() {
        let mut b = LinkAuth::new(0, 1, keys(1), 4, STALE);
        for id in 1..50u16 {
            let mut s = LinkAuth::new(id, 1, keys(1), 4, STALE);
            b.open(T0, &s.seal(&beacon(id, 1, 1)).unwrap()).unwrap();
        }
        assert_eq!(b.senders.len(), 4);
    }

    #[test]
    fn garbage_never_panics() {
        let mut b = LinkAuth::new(0, 1, keys(1), 4, STALE);
        let mut x = 0x1234_5678u32;
        for len in 0..300 {
            let bytes: Vec<u8> = (0..len)
                .map(|_| {
                    x ^= x << 13;
                    x ^= x >> 17;
                    x ^= x << 5;
                    x as u8
                })
                .collect();
            assert!(b.open(T0, &bytes).is_err());
        }
    }
}
