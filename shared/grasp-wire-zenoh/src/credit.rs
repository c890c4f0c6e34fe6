//! Credit-based flow control, the network equivalent of a shared-memory queue of fixed size.
//!
//! A receiver grants each sender `buffer` messages up front. As it consumes a sender's messages
//! it publishes a new grant: the total that sender may have sent so far (consumed + buffer).
//! Grants are cumulative, so a lost or repeated grant is harmless and the next one corrects
//! it; the receiver also repeats its grants now and then, so none is lost for good. A sender
//! sends only when every live receiver of the topic has credit left (a zenoh put reaches all
//! of them), which is what a full shared-memory receiver means too: nothing is sent, the
//! sender keeps the message and retries.

use std::collections::HashMap;

#[derive(Debug, Default, Clone, Copy)]
struct Account {
    live: bool,
    sent: u64,
    granted: u64,
}

/// A sender's view of its receivers.
#[derive(Debug)]
pub struct SenderCredits {
    buffer: u64,
    accounts: HashMap<u64, Account>,
}

impl SenderCredits {
    pub fn new(buffer: usize) -> Self {
        SenderCredits { buffer: buffer.max(1) as u64, accounts: HashMap::new() }
    }

    /// Receiver `rx` appeared (its liveliness token).
    pub fn joined(&mut self, rx: u64) {
        self.accounts.entry(rx).or_default().live = true;
    }

    /// Receiver `rx` left: what it owed no longer matters.
    pub fn left(&mut self, rx: u64) {
        self.accounts.remove(&rx);
    }

    /// `rx` allows `total` messages from this sender in all (a grant may come before its token).
    pub fn granted(&mut self, rx: u64, total: u64) {
        let a = self.accounts.entry(rx).or_default();
        a.granted = a.granted.max(total);
    }

    pub fn receivers(&self) -> usize {
        self.accounts.values().filter(|a| a.live).count()
    }

    /// Takes one credit of every live receiver and returns how many there are, or `None` (and
    /// takes nothing) when one of them has none left.
    pub fn take(&mut self) -> Option<usize> {
        let buffer = self.buffer;
        let room = |a: &Account| a.sent < a.granted.max(buffer);
        if !self.accounts.values().filter(|a| a.live).all(room) {
            return None;
        }
        let mut n = 0;
        for a in self.accounts.values_mut().filter(|a| a.live) {
            a.sent += 1;
            n += 1;
        }
        Some(n)
    }
}

/// A receiver's account of each sender.
#[derive(Debug)]
pub struct ReceiverCredits {
    buffer: u64,
    /// Grants go out every `step` consumed messages (every message for small buffers).
    step: u64,
    senders: HashMap<u64, (u64, u64)>,
}

impl ReceiverCredits {
    pub fn new(buffer: usize) -> Self {
        let buffer = buffer.max(1) as u64;
        ReceiverCredits { buffer, step: (buffer / 4).max(1), senders: HashMap::new() }
    }

    /// One message of `tx` consumed; returns the grant to publish now, if one is due.
    pub fn consumed(&mut self, tx: u64) -> Option<u64> {
        let buffer = self.buffer;
        let (consumed, granted) = self.senders.entry(tx).or_insert((0, buffer));
        *consumed += 1;
        let total = *consumed + buffer;
        if total - *granted >= self.step {
            *granted = total;
            return Some(total);
        }
        None
    }

    /// Every sender's current grant (repeated now and then, in case one was lost).
    pub fn grants(&self) -> Vec<(u64, u64)> {
        self.senders.iter().map(|(&tx, &(consumed, _))| (tx, consumed + self.buffer)).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_sender_stops_at_the_slowest_receivers_grant_and_goes_on_with_the_next() {
        let mut s = SenderCredits::new(2);
        assert_eq!(s.take(), Some(0), "nobody listens: nothing to wait for");
        s.joined(1);
        s.joined(2);
        assert_eq!((s.take(), s.take(), s.take()), (Some(2), Some(2), None));
        // Receiver 1 consumed both; receiver 2 none: still full.
        let mut r1 = ReceiverCredits::new(2);
        let g1: Vec<u64> = (0..2).filter_map(|_| r1.consumed(7)).collect();
        s.granted(1, *g1.last().unwrap());
        assert_eq!(s.take(), None);
        s.granted(2, 3);
        assert_eq!(s.take(), Some(2));
        // A lost grant is made good by a later, larger one; an old one changes nothing.
        s.granted(2, 1);
        assert_eq!(s.take(), None);
        // Receiver 2 leaves: only receiver 1's grant (4, 3 sent) counts now.
        s.left(2);
        assert_eq!((s.receivers(), s.take(), s.take()), (1, Some(1), None));
        assert_eq!(r1.grants(), vec![(7, 4)]);
    }

    #[test]
    fn large_buffers_grant_every_quarter() {
        let mut r = ReceiverCredits::new(256);
        let grants: Vec<u64> = (0..256).filter_map(|_| r.consumed(1)).collect();
        assert_eq!(grants, vec![256 + 64, 256 + 128, 256 + 192, 256 + 256]);
        let mut s = SenderCredits::new(256);
        s.joined(9);
        assert_eq!((0..300).filter(|_| s.take().is_some()).count(), 256, "the initial grant is the buffer");
    }
}
