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
//! A receiver keeps, per authenticated sender, the sender's boot epoch (learned only from
//! its authenticated beacons; epochs only go up) and a [`ReplayWindow`] over its counter.
//! A beacon carries its counter in full, so a receiver that missed 2^15 frames of a sender
//! resynchronises at its next beacon, and a sender's reboot (higher epoch, counter from 0)
//! resets the window instead of locking the sender out. Everything the machine does with a
//! frame happens after the frame was opened, on the frame with a valid CRC restored, so
//! the handlers are those of the unauthenticated protocol.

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

#[derive(Clone, Debug)]
struct Sender {
    epoch: u32,
    window: ReplayWindow,
    /// Order of the last accepted frame (eviction of the least recently heard).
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
}

/// A received frame as the handlers take it, and its message's end-to-end tag.
pub(crate) type Received<'a> = (Cow<'a, [u8]>, Option<[u8; E2E_TAG_LEN]>);

/// What a machine does first with a heard datagram: without `[auth]` it is taken as it is;
/// with it, it is opened (the frame in its unauthenticated form and the message's end-to-end
/// tag) or refused with the reason to count (`None`: the station's own frame, not counted).
pub(crate) fn receive<'a>(
    auth: Option<&mut LinkAuth>,
    datagram: &'a [u8],
) -> Result<Received<'a>, Option<DropReason>> {
    match auth {
        None => Ok((Cow::Borrowed(datagram), None)),
        Some(a) => match a.open(datagram) {
            Ok(o) => Ok((Cow::Owned(o.datagram), o.e2e)),
            Err(refused) => Err(refused.reason()),
        },
    }
}

impl LinkAuth {
    /// `capacity` bounds the senders remembered (the least recently heard is forgotten
    /// first; a forgotten sender is learned again from its next beacon).
    pub fn new(me: NodeId, my_epoch: u32, keys: LinkKeys, capacity: usize) -> Self {
        LinkAuth {
            me,
            my_epoch,
            keys,
            counter: 0,
            senders: BTreeMap::new(),
            capacity: capacity.max(4),
            accepted: 0,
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

    /// Open one received datagram: on success, the frame in its unauthenticated form (valid
    /// CRC-32C, same postcard bytes) for the machine's handlers.
    pub fn open(&mut self, datagram: &[u8]) -> Result<Opened, Refused> {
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
        let known = self.senders.get(&header.sender);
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
            (b.boot_epoch, u64::from_be_bytes(full))
        } else {
            let Some(s) = known else {
                return Err(missing_or(Refused::UnknownSender));
            };
            let low = u16::from_le_bytes([counter_bytes[0], counter_bytes[1]]);
            (s.epoch, s.window.extend(u64::from(low), 16))
        };
        let authentic = self.keys.send.verify(epoch, counter, body, tag)
            || self
                .keys
                .also_accept
                .as_ref()
                .is_some_and(|k| k.verify(epoch, counter, body, tag));
        if !authentic {
            return Err(missing_or(Refused::BadTag));
        }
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
        let fresh = match known {
            None => true,
            Some(s) if epoch > s.epoch => true,
            Some(s) if epoch < s.epoch => false,
            Some(s) => s.window.check(counter) == Freshness::Fresh,
        };
        if !fresh {
            return Err(Refused::Replay);
        }
        self.accepted += 1;
        let order = self.accepted;
        match self.senders.get_mut(&header.sender) {
            Some(s) if s.epoch == epoch => {
                s.window.accept(counter);
                s.last = order;
            }
            Some(s) => {
                // The sender restarted: its counter starts again under the new epoch.
                s.epoch = epoch;
                s.window = ReplayWindow::new();
                s.window.accept(counter);
                s.last = order;
            }
            None => {
                if self.senders.len() >= self.capacity {
                    if let Some(old) = self.senders.iter().min_by_key(|(_, s)| s.last) {
                        let old = *old.0;
                        self.senders.remove(&old);
                    }
                }
                let mut window = ReplayWindow::new();
                window.accept(counter);
                self.senders.insert(
                    header.sender,
                    Sender {
                        epoch,
                        window,
                        last: order,
                    },
                );
            }
        }
        Ok(Opened { datagram, e2e })
    }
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
        let mut a = LinkAuth::new(1, 7, keys(1), 8);
        let mut b = LinkAuth::new(2, 3, keys(1), 8);
        let plain = beacon(1, 1, 7);
        let sealed = a.seal(&plain).unwrap();
        assert_ne!(sealed, plain);
        // Trailer: the CRC (4) becomes counter (6, a beacon) + tag (4).
        assert_eq!(
            cobs_payload(&sealed, 9000).unwrap().len(),
            cobs_payload(&plain, 9000).unwrap().len() + 6
        );
        assert_eq!(b.open(&sealed).map(|o| o.datagram), Ok(plain));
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
            b.open(&bad),
            Err(Refused::BadTag | Refused::Corrupt)
        ));
        assert_eq!(
            b.open(&sealed).map(|o| (o.datagram, o.e2e)),
            Ok((data, None))
        );
        assert_eq!(
            b.open(&sealed),
            Err(Refused::Replay),
            "the same transmission twice"
        );
        assert_eq!(b.open(&unicast(1, 2, 41)), Err(Refused::MissingTag));
        assert_eq!(b.open(&beacon(1, 2, 7)), Err(Refused::MissingTag));
        let mut stranger = LinkAuth::new(1, 7, keys(2), 8);
        assert_eq!(
            b.open(&stranger.seal(&unicast(1, 2, 42)).unwrap()),
            Err(Refused::BadTag)
        );
        assert_eq!(
            b.open(&stranger.seal(&beacon(1, 3, 99)).unwrap()),
            Err(Refused::BadTag)
        );
        assert_eq!(
            b.open(&a.seal(&unicast(2, 1, 1)).unwrap()),
            Err(Refused::Own)
        );
    }

    #[test]
    fn frames_before_the_senders_first_beacon_are_refused_then_accepted() {
        let mut a = LinkAuth::new(1, 7, keys(1), 8);
        let mut b = LinkAuth::new(2, 3, keys(1), 8);
        let early = a.seal(&unicast(1, 2, 5)).unwrap();
        assert_eq!(b.open(&early), Err(Refused::UnknownSender));
        b.open(&a.seal(&beacon(1, 1, 7)).unwrap()).unwrap();
        b.open(&a.seal(&unicast(1, 2, 5)).unwrap()).unwrap();
        // The early frame is older than the beacon but inside the window and never seen:
        // still accepted once (reordering).
        assert!(b.open(&early).is_ok());
        assert_eq!(b.open(&early), Err(Refused::Replay));
    }

    /// The counter's 16 bits wrap many times; every transmission is accepted exactly once,
    /// and a frame recorded one wrap ago is refused (its full counter differs).
    #[test]
    fn replays_across_u16_wrap_are_refused_and_fresh_frames_pass() {
        let mut a = LinkAuth::new(1, 7, keys(1), 8);
        let mut b = LinkAuth::new(2, 3, keys(1), 8);
        b.open(&a.seal(&beacon(1, 1, 7)).unwrap()).unwrap();
        let mut recorded = Vec::new();
        for i in 0..200_000u32 {
            let s = a.seal(&unicast(1, 2, i as u16)).unwrap();
            if i % 1000 == 0 {
                recorded.push(s.clone());
            }
            // Every 37th frame is lost (the receiver never sees it).
            if i % 37 != 0 {
                assert!(b.open(&s).is_ok(), "frame {i}");
            }
        }
        assert!(a.counter() > 3 * 65_536);
        for r in &recorded {
            assert!(matches!(b.open(r), Err(Refused::Replay | Refused::BadTag)));
        }
        assert!(b.open(&a.seal(&unicast(1, 2, 9)).unwrap()).is_ok());
    }

    #[test]
    fn a_rebooted_sender_is_accepted_from_its_new_beacon_and_old_epochs_refused() {
        let mut b = LinkAuth::new(2, 3, keys(1), 8);
        let mut old = LinkAuth::new(1, 7, keys(1), 8);
        let old_beacon = old.seal(&beacon(1, 1, 7)).unwrap();
        b.open(&old_beacon).unwrap();
        for i in 0..100 {
            b.open(&old.seal(&unicast(1, 2, i)).unwrap()).unwrap();
        }
        let old_frame = old.seal(&unicast(1, 2, 100)).unwrap();
        // Reboot: epoch 8, counter from 0 again.
        let mut new = LinkAuth::new(1, 8, keys(1), 8);
        assert_eq!(
            b.open(&new.seal(&unicast(1, 2, 0)).unwrap()),
            Err(Refused::BadTag)
        );
        b.open(&new.seal(&beacon(1, 1, 8)).unwrap()).unwrap();
        b.open(&new.seal(&unicast(1, 2, 1)).unwrap()).unwrap();
        // The old boot's frames and beacons are replays now.
        assert!(b.open(&old_frame).is_err());
        assert_eq!(b.open(&old_beacon), Err(Refused::Replay));
        assert_eq!(
            b.open(&old.seal(&beacon(1, 2, 7)).unwrap()),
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
        );
        let mut on_new = LinkAuth::new(
            3,
            1,
            LinkKeys {
                send: new.clone(),
                also_accept: None,
            },
            8,
        );
        let mut both = LinkAuth::new(
            2,
            1,
            LinkKeys {
                send: new.clone(),
                also_accept: Some(old.clone()),
            },
            8,
        );
        assert!(both.open(&on_old.seal(&beacon(1, 1, 1)).unwrap()).is_ok());
        assert!(both.open(&on_new.seal(&beacon(3, 1, 1)).unwrap()).is_ok());
        let mut only_new = LinkAuth::new(
            2,
            1,
            LinkKeys {
                send: new,
                also_accept: None,
            },
            8,
        );
        assert_eq!(
            only_new.open(&on_old.seal(&beacon(1, 2, 1)).unwrap()),
            Err(Refused::BadTag)
        );
        assert!(only_new
            .open(&on_new.seal(&beacon(3, 2, 1)).unwrap())
            .is_ok());
    }

    #[test]
    fn the_sender_table_is_bounded() {
        let mut b = LinkAuth::new(0, 1, keys(1), 4);
        for id in 1..50u16 {
            let mut s = LinkAuth::new(id, 1, keys(1), 4);
            b.open(&s.seal(&beacon(id, 1, 1)).unwrap()).unwrap();
        }
        assert_eq!(b.senders.len(), 4);
    }

    #[test]
    fn garbage_never_panics() {
        let mut b = LinkAuth::new(0, 1, keys(1), 4);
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
            assert!(b.open(&bytes).is_err());
        }
    }
}
