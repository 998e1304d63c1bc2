//! Packing frames that are ready together into one UDP datagram, and splitting a datagram
//! back into frames, sans-IO. A packed datagram is what a serial line would carry: each
//! frame ends with its only `0x00` (COBS framing guarantees it), so frames are simply
//! concatenated, and the receiver cuts after every `0x00`. A datagram holding one frame
//! (with or without its trailing `0x00`) is the unpacked case, so packing and non-packing
//! peers interoperate. This is frame aggregation as radio MACs do it (802.11n A-MSDU):
//! the per-datagram cost at the hosts (a system call, a socket buffer, a wake-up) is paid
//! once for several frames. Nothing waits to be packed: only frames ready at the same
//! moment share a datagram, so light load still sends each frame at once.

/// Whether `frame` can share a datagram: it ends with its only `0x00`.
pub fn packable(frame: &[u8]) -> bool {
    match frame.split_last() {
        Some((0, body)) => !body.contains(&0),
        _ => false,
    }
}

/// Cuts a stream of ready frames into send batches of at most `budget` bytes each (a frame
/// larger than the budget, or one that is not [`packable`], goes alone). Budget 0: every
/// frame is its own batch (no packing).
#[derive(Debug)]
pub struct Packer {
    budget: usize,
    frames: Vec<Vec<u8>>,
    bytes: usize,
    /// Every frame so far is packable (more may join).
    open: bool,
}

impl Packer {
    /// A packer for datagrams of at most `budget` bytes (0 = one frame per datagram).
    pub fn new(budget: usize) -> Self {
        Packer {
            budget,
            frames: Vec::new(),
            bytes: 0,
            open: true,
        }
    }

    /// Adds `frame`. Returns the batch that must be sent before it, when `frame` does not
    /// fit in the same datagram.
    pub fn push(&mut self, frame: Vec<u8>) -> Option<Vec<Vec<u8>>> {
        let alone_ok = packable(&frame);
        let fits = self.frames.is_empty()
            || (self.open && alone_ok && self.bytes + frame.len() <= self.budget);
        let full = if fits { None } else { self.take() };
        self.bytes += frame.len();
        self.open &= alone_ok;
        self.frames.push(frame);
        full
    }

    /// The batch collected so far (None when empty).
    pub fn take(&mut self) -> Option<Vec<Vec<u8>>> {
        if self.frames.is_empty() {
            return None;
        }
        self.bytes = 0;
        self.open = true;
        Some(std::mem::take(&mut self.frames))
    }

    /// Frames waiting in the current batch.
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    /// Whether no frame waits.
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }
}

/// The frames of one datagram, in order: each chunk up to and including a `0x00`, and a
/// final chunk without one if bytes follow the last `0x00`. A chunk that is only `0x00`
/// (an empty frame) is returned too, for the caller to count.
pub fn split_datagram(datagram: &[u8]) -> impl Iterator<Item = &[u8]> {
    let mut rest = datagram;
    std::iter::from_fn(move || {
        if rest.is_empty() {
            return None;
        }
        let end = rest
            .iter()
            .position(|&b| b == 0)
            .map_or(rest.len(), |i| i + 1);
        let (chunk, tail) = rest.split_at(end);
        rest = tail;
        Some(chunk)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(len: usize, fill: u8) -> Vec<u8> {
        let mut f = vec![fill; len - 1];
        f.push(0);
        f
    }

    #[test]
    fn packable_means_ends_with_its_only_zero() {
        assert!(packable(&[5, 6, 0]));
        assert!(packable(&[0]));
        assert!(!packable(&[5, 6]));
        assert!(!packable(&[5, 0, 6, 0]));
        assert!(!packable(&[]));
    }

    #[test]
    fn batches_respect_the_budget_and_keep_order() {
        let mut p = Packer::new(100);
        assert!(p.push(frame(40, 1)).is_none());
        assert!(p.push(frame(40, 2)).is_none());
        // 120 > 100: the first two go out, the third starts a new batch.
        let full = p.push(frame(40, 3)).expect("budget exceeded");
        assert_eq!(full, vec![frame(40, 1), frame(40, 2)]);
        assert_eq!(p.len(), 1);
        // A frame over the budget goes alone.
        let full = p.push(frame(300, 4)).expect("does not fit");
        assert_eq!(full, vec![frame(40, 3)]);
        assert_eq!(p.push(frame(10, 5)), Some(vec![frame(300, 4)]));
        assert_eq!(p.take(), Some(vec![frame(10, 5)]));
        assert!(p.take().is_none() && p.is_empty());
    }

    #[test]
    fn budget_zero_and_undelimited_frames_go_alone() {
        let mut p = Packer::new(0);
        assert!(p.push(frame(10, 1)).is_none());
        assert_eq!(p.push(frame(10, 2)), Some(vec![frame(10, 1)]));
        let mut p = Packer::new(1000);
        assert!(p.push(vec![1, 2, 3]).is_none());
        assert_eq!(p.push(frame(10, 2)), Some(vec![vec![1, 2, 3]]));
        assert_eq!(p.push(vec![7, 0, 7, 0]), Some(vec![frame(10, 2)]));
    }

    #[test]
    fn split_returns_each_frame_and_a_trailing_undelimited_one() {
        let d = [1, 2, 0, 3, 0, 0, 4, 5];
        let parts: Vec<&[u8]> = split_datagram(&d).collect();
        assert_eq!(parts, vec![&[1, 2, 0][..], &[3, 0], &[0], &[4, 5]]);
        assert_eq!(split_datagram(&[]).count(), 0);
        assert_eq!(
            split_datagram(&[9, 9]).collect::<Vec<_>>(),
            vec![&[9, 9][..]]
        );
    }

    #[test]
    fn packed_then_split_gives_the_frames_back() {
        let frames = [frame(75, 1), frame(3, 2), frame(1, 0)];
        let datagram = frames.concat();
        let back: Vec<Vec<u8>> = split_datagram(&datagram).map(<[u8]>::to_vec).collect();
        assert_eq!(back, frames.to_vec());
    }
}
