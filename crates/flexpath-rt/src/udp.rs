//! Live offsets over UDP, for a sensor process on the same machine (or, named explicitly,
//! another interface).
//!
//! # The datagram
//! 32 bytes, little-endian, one offset per datagram, sent once per sampling point or faster:
//!
//! | bytes | type | field |
//! |---|---|---|
//! | 0..4 | `[u8; 4]` | magic `FPO1` |
//! | 4..8 | `u32` | kind: 0 = metres along the path normal, 1 = offset index `k` |
//! | 8..16 | `u64` | sequence number, strictly increasing per sender |
//! | 16..24 | `u64` | send time, nanoseconds since the Unix epoch (0: unknown, never stale) |
//! | 24..32 | `f64` | the offset: metres, or the index as a whole number |
//!
//! From Python: `struct.pack("<4sIQQd", b"FPO1", 0, seq, time.time_ns(), y_m)`.
//!
//! # The force datagram (an external force/torque sensor, for force following)
//! The same layout with magic `FPF1` and kind 0: the normal force along the probe axis in
//! newtons, positive when pressing (before the tare and the sign setting), one sample per
//! datagram ([`ForceDatagram`], received by [`UdpForce`]). From Python:
//! `struct.pack("<4sIQQd", b"FPF1", 0, seq, time.time_ns(), force_n)`.
//!
//! # What is dropped (and counted)
//! Datagrams of another length, magic or kind (*malformed*); a non-finite value or an index
//! that is not a whole number (*non-finite*); a sequence number not above the last accepted
//! one (*out of order*, duplicates included); a send time older than the receiver's clock by
//! more than the maximum age (*stale*; both clocks must agree, as they do on one machine).
//!
//! # What the executor reads
//! At each sampling point, the offset at that moment: the newest accepted offset in metres,
//! moved along the line through it and the one before by the time since it was sent (at most
//! one sending interval, and at most [`MAX_EXTRAPOLATION_S`]; the send times give the slope,
//! the receive times stand in when a sender gives none). Without this, a sensor sending at
//! 200 Hz read at 100 Hz sampling points that drift against it (the robot's clock is not the
//! sender's) gives offsets that are up to one sending interval old, a sawtooth that the arm
//! would have to follow. [`UdpOffsets::hold_newest`] turns it off (the newest value as it
//! is); offset indices are always taken as they are.
//!
//! # Real time
//! The socket is non-blocking; each cycle [`UdpOffsets::poll`] drains at most
//! [`MAX_DATAGRAMS_PER_POLL`] datagrams into a buffer on the stack. Nothing is allocated per
//! datagram and nothing waits.

use std::net::{IpAddr, Ipv4Addr, SocketAddr, UdpSocket};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use crate::control::OffsetSource;
use crate::executor::Offset;

/// The datagram's first four bytes.
pub const MAGIC: [u8; 4] = *b"FPO1";
/// The datagram's length, bytes.
pub const DATAGRAM_LEN: usize = 32;
/// Most datagrams read per cycle (the rest wait for the next cycle).
pub const MAX_DATAGRAMS_PER_POLL: usize = 64;

/// One offset message.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Datagram {
    /// Sequence number.
    pub seq: u64,
    /// Send time, ns since the Unix epoch (0: unknown).
    pub sent_unix_ns: u64,
    /// The offset ([`Offset::Metres`] or [`Offset::Index`]).
    pub offset: Offset,
}

/// Why a datagram was dropped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Drop {
    /// Wrong length, magic or kind.
    Malformed,
    /// NaN, infinite, or a fractional index.
    NonFinite,
    /// Sequence number not above the last accepted one.
    OutOfOrder,
    /// Older than the maximum age.
    Stale,
}

impl Datagram {
    /// The 32 bytes of this datagram. [`Offset::Missing`] is not a message and encodes as a
    /// NaN in metres (which receivers drop).
    pub fn encode(&self) -> [u8; DATAGRAM_LEN] {
        let (kind, value) = match self.offset {
            Offset::Metres(y) => (0u32, y),
            Offset::Index(k) => (1u32, f64::from(k)),
            Offset::Missing => (0u32, f64::NAN),
        };
        encode_words(&MAGIC, kind, self.seq, self.sent_unix_ns, value)
    }

    /// Parses a datagram (without the order and age checks, which need the receiver's state).
    ///
    /// # Errors
    /// [`Drop::Malformed`] or [`Drop::NonFinite`].
    pub fn decode(bytes: &[u8]) -> Result<Self, Drop> {
        let (kind, seq, sent_unix_ns, value) = decode_words(bytes, &MAGIC)?;
        let offset = match kind {
            0 => Offset::Metres(value),
            1 => {
                if value.fract() != 0.0 || value.abs() > f64::from(i16::MAX) {
                    return Err(Drop::NonFinite);
                }
                Offset::Index(value as i32)
            }
            _ => return Err(Drop::Malformed),
        };
        Ok(Self {
            seq,
            sent_unix_ns,
            offset,
        })
    }
}

/// The 32 bytes of a datagram: `magic`, `kind`, `seq`, `sent_unix_ns`, `value`.
fn encode_words(
    magic: &[u8; 4],
    kind: u32,
    seq: u64,
    sent_unix_ns: u64,
    value: f64,
) -> [u8; DATAGRAM_LEN] {
    let mut b = [0u8; DATAGRAM_LEN];
    b[0..4].copy_from_slice(magic);
    b[4..8].copy_from_slice(&kind.to_le_bytes());
    b[8..16].copy_from_slice(&seq.to_le_bytes());
    b[16..24].copy_from_slice(&sent_unix_ns.to_le_bytes());
    b[24..32].copy_from_slice(&value.to_le_bytes());
    b
}

/// `(kind, seq, sent_unix_ns, value)` of a datagram with `magic`; the value is finite.
fn decode_words(bytes: &[u8], magic: &[u8; 4]) -> Result<(u32, u64, u64, f64), Drop> {
    let b: &[u8; DATAGRAM_LEN] = bytes.try_into().map_err(|_| Drop::Malformed)?;
    if &b[0..4] != magic {
        return Err(Drop::Malformed);
    }
    let word = |r: std::ops::Range<usize>| {
        let mut a = [0u8; 8];
        a.copy_from_slice(&b[r]);
        a
    };
    let kind = u32::from_le_bytes([b[4], b[5], b[6], b[7]]);
    let value = f64::from_le_bytes(word(24..32));
    if !value.is_finite() {
        return Err(Drop::NonFinite);
    }
    Ok((
        kind,
        u64::from_le_bytes(word(8..16)),
        u64::from_le_bytes(word(16..24)),
        value,
    ))
}

/// The force datagram's first four bytes.
pub const FORCE_MAGIC: [u8; 4] = *b"FPF1";

/// One force sample of an external sensor (see the module documentation).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ForceDatagram {
    /// Sequence number.
    pub seq: u64,
    /// Send time, ns since the Unix epoch (0: unknown).
    pub sent_unix_ns: u64,
    /// The normal force, N (positive when pressing; before the tare and the sign setting).
    pub force_n: f64,
}

impl ForceDatagram {
    /// The 32 bytes of this datagram.
    pub fn encode(&self) -> [u8; DATAGRAM_LEN] {
        encode_words(&FORCE_MAGIC, 0, self.seq, self.sent_unix_ns, self.force_n)
    }

    /// Parses a datagram (without the order and age checks).
    ///
    /// # Errors
    /// [`Drop::Malformed`] (length, magic, a kind other than 0) or [`Drop::NonFinite`].
    pub fn decode(bytes: &[u8]) -> Result<Self, Drop> {
        let (kind, seq, sent_unix_ns, force_n) = decode_words(bytes, &FORCE_MAGIC)?;
        if kind != 0 {
            return Err(Drop::Malformed);
        }
        Ok(Self {
            seq,
            sent_unix_ns,
            force_n,
        })
    }
}

/// Counters of a receiver.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub struct UdpStats {
    /// Datagrams read from the socket.
    pub received: u64,
    /// Accepted.
    pub accepted: u64,
    /// Dropped: wrong length, magic or kind.
    pub malformed: u64,
    /// Dropped: non-finite value or fractional index.
    pub non_finite: u64,
    /// Dropped: sequence number not above the last accepted one.
    pub out_of_order: u64,
    /// Dropped: older than the maximum age.
    pub stale: u64,
}

/// The longest extrapolation of a live offset, seconds (see the module documentation).
pub const MAX_EXTRAPOLATION_S: f64 = 0.02;

/// The receiving end: a non-blocking UDP socket and the newest accepted offsets.
#[derive(Debug)]
pub struct UdpOffsets {
    link: Link,
    newest: Offset,
    /// The two newest accepted offsets in metres with their times, ns (send times, or receive
    /// times since `epoch` when the sender gives none), newest last.
    samples: [Option<(f64, i128)>; 2],
    /// The newest sample's time is a send time (else a receive time since `epoch`).
    sent_clock: bool,
    epoch: Instant,
    extrapolate: bool,
    last_accept_cycle: Option<u64>,
    last_cycle: u64,
}

/// A non-blocking socket with the checks every datagram passes (sequence, age) and the
/// counters: what the offset and the force receivers share.
#[derive(Debug)]
struct Link {
    socket: UdpSocket,
    max_age_ns: Option<u64>,
    last_seq: Option<u64>,
    stats: UdpStats,
}

impl Link {
    fn bind(addr: SocketAddr, max_age: Option<Duration>) -> std::io::Result<Self> {
        let socket = UdpSocket::bind(addr)?;
        socket.set_nonblocking(true)?;
        Ok(Self {
            socket,
            max_age_ns: max_age.map(|d| d.as_nanos().min(u128::from(u64::MAX)) as u64),
            last_seq: None,
            stats: UdpStats::default(),
        })
    }

    /// Reads what has arrived (at most [`MAX_DATAGRAMS_PER_POLL`]) without waiting: each
    /// datagram is parsed by `parse` into `(value, seq, sent_unix_ns)`, checked for order and
    /// age, counted, and handed to `on` if accepted. Allocation-free.
    fn drain<T>(
        &mut self,
        parse: impl Fn(&[u8]) -> Result<(T, u64, u64), Drop>,
        mut on: impl FnMut(T, u64),
    ) {
        // Larger than a datagram, so that a longer one shows as such.
        let mut buf = [0u8; 2 * DATAGRAM_LEN];
        for _ in 0..MAX_DATAGRAMS_PER_POLL {
            let n = match self.socket.recv(&mut buf) {
                Ok(n) => n,
                // WouldBlock: nothing more; any other error: try again next cycle.
                Err(_) => break,
            };
            self.stats.received += 1;
            match parse(&buf[..n])
                .and_then(|(v, seq, sent)| self.check(seq, sent).map(|()| (v, sent)))
            {
                Ok((v, sent)) => {
                    self.stats.accepted += 1;
                    on(v, sent);
                }
                Err(Drop::Malformed) => self.stats.malformed += 1,
                Err(Drop::NonFinite) => self.stats.non_finite += 1,
                Err(Drop::OutOfOrder) => self.stats.out_of_order += 1,
                Err(Drop::Stale) => self.stats.stale += 1,
            }
        }
    }

    fn check(&mut self, seq: u64, sent_unix_ns: u64) -> Result<(), Drop> {
        if self.last_seq.is_some_and(|last| seq <= last) {
            return Err(Drop::OutOfOrder);
        }
        if let (Some(max_age), true) = (self.max_age_ns, sent_unix_ns != 0) {
            if unix_now_ns().saturating_sub(sent_unix_ns) > max_age {
                return Err(Drop::Stale);
            }
        }
        self.last_seq = Some(seq);
        Ok(())
    }
}

/// Parses `udp://HOST:PORT` (or `udp://:PORT`, or `udp://PORT`: loopback).
///
/// # Errors
/// A message saying what is wrong.
pub fn parse_udp_url(url: &str) -> Result<SocketAddr, String> {
    let rest = url
        .strip_prefix("udp://")
        .ok_or_else(|| format!("`{url}` is not a udp://HOST:PORT address"))?;
    let loopback = IpAddr::V4(Ipv4Addr::LOCALHOST);
    if let Ok(port) = rest.trim_start_matches(':').parse::<u16>() {
        return Ok(SocketAddr::new(loopback, port));
    }
    rest.parse::<SocketAddr>()
        .map_err(|e| format!("`{url}`: {e} (expected udp://127.0.0.1:PORT)"))
}

impl UdpOffsets {
    /// Binds a non-blocking receiver at `addr`. `max_age`: drop datagrams whose send time is
    /// older than this (None: no age check).
    ///
    /// # Errors
    /// The socket could not be bound or made non-blocking.
    pub fn bind(addr: SocketAddr, max_age: Option<Duration>) -> std::io::Result<Self> {
        Ok(Self {
            link: Link::bind(addr, max_age)?,
            newest: Offset::Missing,
            samples: [None, None],
            sent_clock: false,
            epoch: Instant::now(),
            extrapolate: true,
            last_accept_cycle: None,
            last_cycle: 0,
        })
    }

    /// The bound address (to learn the port after binding port 0).
    ///
    /// # Errors
    /// As [`UdpSocket::local_addr`].
    pub fn local_addr(&self) -> std::io::Result<SocketAddr> {
        self.link.socket.local_addr()
    }

    /// Reads the newest offset as it is, without moving it to the time it is read (see the
    /// module documentation).
    #[must_use]
    pub fn hold_newest(mut self) -> Self {
        self.extrapolate = false;
        self
    }

    /// The offset to use now: the newest, extrapolated along the last two in metres (module
    /// documentation). Allocation-free.
    pub fn current(&self) -> Offset {
        let (Offset::Metres(_), true, [Some((y0, t0)), Some((y1, t1))]) =
            (self.newest, self.extrapolate, self.samples)
        else {
            return self.newest;
        };
        let interval = (t1 - t0) as f64 * 1e-9;
        if interval <= 0.0 || interval.is_nan() {
            return self.newest;
        }
        let now = if self.sent_clock {
            i128::from(unix_now_ns())
        } else {
            self.epoch.elapsed().as_nanos() as i128
        };
        let ahead = ((now - t1) as f64 * 1e-9).clamp(0.0, interval.min(MAX_EXTRAPOLATION_S));
        Offset::Metres(y1 + (y1 - y0) / interval * ahead)
    }

    /// The counters so far.
    pub fn stats(&self) -> UdpStats {
        self.link.stats
    }

    /// The newest accepted offset ([`Offset::Missing`] before the first).
    pub fn newest(&self) -> Offset {
        self.newest
    }

    /// Whether any datagram has been accepted yet.
    pub fn has_offset(&self) -> bool {
        self.link.stats.accepted > 0
    }

    /// Reads what has arrived (at most [`MAX_DATAGRAMS_PER_POLL`]) without waiting; `cycle`
    /// dates accepted ones for [`OffsetSource::silent_cycles`].
    pub fn drain(&mut self, cycle: u64) {
        self.last_cycle = cycle;
        let Self {
            link,
            newest,
            last_accept_cycle,
            samples,
            sent_clock: clock,
            epoch,
            ..
        } = self;
        let parse = |b: &[u8]| Datagram::decode(b).map(|d| (d.offset, d.seq, d.sent_unix_ns));
        link.drain(parse, |offset, sent_ns| {
            *newest = offset;
            *last_accept_cycle = Some(cycle);
            let sent_clock = sent_ns != 0;
            *samples = match offset {
                // Both samples on one clock, or only the newest kept.
                Offset::Metres(y) => {
                    let t = if sent_clock {
                        i128::from(sent_ns)
                    } else {
                        epoch.elapsed().as_nanos() as i128
                    };
                    let prev = samples[1].filter(|_| sent_clock == *clock);
                    [prev, Some((y, t))]
                }
                _ => [None, None],
            };
            *clock = sent_clock;
        });
    }
}

impl OffsetSource for UdpOffsets {
    fn poll(&mut self, _point: u32, cycle: u64) -> Offset {
        self.drain(cycle);
        self.current()
    }

    fn silent_cycles(&self, cycle: u64) -> Option<u64> {
        Some(cycle.saturating_sub(self.last_accept_cycle.unwrap_or(0)))
    }
}

/// The receiving end of an external force sensor's datagrams ([`ForceDatagram`]): a
/// non-blocking socket and the newest accepted force.
#[derive(Debug)]
pub struct UdpForce {
    link: Link,
    /// The newest accepted force, N, and the cycle it was read in.
    newest: Option<(f64, u64)>,
}

impl UdpForce {
    /// Binds a non-blocking receiver at `addr`. `max_age`: drop datagrams whose send time is
    /// older than this (None: no age check).
    ///
    /// # Errors
    /// The socket could not be bound or made non-blocking.
    pub fn bind(addr: SocketAddr, max_age: Option<Duration>) -> std::io::Result<Self> {
        Ok(Self {
            link: Link::bind(addr, max_age)?,
            newest: None,
        })
    }

    /// The bound address.
    ///
    /// # Errors
    /// As [`UdpSocket::local_addr`].
    pub fn local_addr(&self) -> std::io::Result<SocketAddr> {
        self.link.socket.local_addr()
    }

    /// The counters so far.
    pub fn stats(&self) -> UdpStats {
        self.link.stats
    }

    /// Reads what has arrived without waiting; `cycle` dates accepted samples.
    /// Allocation-free.
    pub fn drain(&mut self, cycle: u64) {
        let newest = &mut self.newest;
        let parse = |b: &[u8]| ForceDatagram::decode(b).map(|d| (d.force_n, d.seq, d.sent_unix_ns));
        self.link.drain(parse, |f, _| *newest = Some((f, cycle)));
    }

    /// The newest force if it was read at most `max_hold_cycles` before `cycle`, N.
    pub fn current(&self, cycle: u64, max_hold_cycles: u64) -> Option<f64> {
        self.newest
            .filter(|&(_, at)| cycle.saturating_sub(at) <= max_hold_cycles)
            .map(|(f, _)| f)
    }

    /// The newest force, whenever it came, N.
    pub fn newest(&self) -> Option<f64> {
        self.newest.map(|(f, _)| f)
    }
}

/// The current time in ns since the Unix epoch (for senders' time stamps).
pub fn unix_now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |t| t.as_nanos().min(u128::from(u64::MAX)) as u64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn datagrams_round_trip() {
        for offset in [
            Offset::Metres(-0.0123),
            Offset::Index(-7),
            Offset::Index(10),
        ] {
            let d = Datagram {
                seq: 42,
                sent_unix_ns: 1_700_000_000_000_000_000,
                offset,
            };
            assert_eq!(Datagram::decode(&d.encode()), Ok(d));
        }
        let mut b = Datagram {
            seq: 1,
            sent_unix_ns: 0,
            offset: Offset::Metres(0.0),
        }
        .encode();
        assert_eq!(Datagram::decode(&b[..31]), Err(Drop::Malformed));
        b[4] = 9;
        assert_eq!(Datagram::decode(&b), Err(Drop::Malformed));
        b[4] = 1;
        b[24..32].copy_from_slice(&0.5f64.to_le_bytes());
        assert_eq!(Datagram::decode(&b), Err(Drop::NonFinite));
        b[0] = b'X';
        assert_eq!(Datagram::decode(&b), Err(Drop::Malformed));
    }

    #[test]
    fn force_datagrams_round_trip_and_are_told_from_offsets() {
        let d = ForceDatagram {
            seq: 7,
            sent_unix_ns: 1_700_000_000_000_000_000,
            force_n: 4.25,
        };
        assert_eq!(ForceDatagram::decode(&d.encode()), Ok(d));
        // An offset datagram is not a force one, and the other way round.
        let o = Datagram {
            seq: 1,
            sent_unix_ns: 0,
            offset: Offset::Metres(0.001),
        };
        assert_eq!(ForceDatagram::decode(&o.encode()), Err(Drop::Malformed));
        assert_eq!(Datagram::decode(&d.encode()), Err(Drop::Malformed));
        let mut b = d.encode();
        b[24..32].copy_from_slice(&f64::NAN.to_le_bytes());
        assert_eq!(ForceDatagram::decode(&b), Err(Drop::NonFinite));
        b[4] = 1;
        assert_eq!(ForceDatagram::decode(&b[..]), Err(Drop::NonFinite));
        let mut b = d.encode();
        b[4] = 1;
        assert_eq!(ForceDatagram::decode(&b), Err(Drop::Malformed));
    }

    #[test]
    fn the_force_receiver_checks_order_and_holds_for_a_while() {
        let mut rx = UdpForce::bind("127.0.0.1:0".parse().unwrap(), None).unwrap();
        let addr = rx.local_addr().unwrap();
        let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
        for (seq, f) in [(1u64, 1.0), (3, 3.0), (2, 2.0)] {
            let d = ForceDatagram {
                seq,
                sent_unix_ns: 0,
                force_n: f,
            };
            tx.send_to(&d.encode(), addr).unwrap();
        }
        tx.send_to(b"short", addr).unwrap();
        let t = Instant::now();
        while rx.stats().received < 4 && t.elapsed() < Duration::from_secs(5) {
            rx.drain(10);
        }
        let st = rx.stats();
        assert_eq!(
            (st.accepted, st.out_of_order, st.malformed),
            (2, 1, 1),
            "{st:?}"
        );
        assert_eq!(rx.current(10, 0), Some(3.0));
        assert_eq!(rx.current(30, 20), Some(3.0));
        assert_eq!(rx.current(31, 20), None);
    }

    #[test]
    fn urls() {
        assert_eq!(
            parse_udp_url("udp://127.0.0.1:9000"),
            Ok("127.0.0.1:9000".parse().unwrap())
        );
        assert_eq!(
            parse_udp_url("udp://:9001"),
            Ok("127.0.0.1:9001".parse().unwrap())
        );
        assert_eq!(
            parse_udp_url("udp://0.0.0.0:9002"),
            Ok("0.0.0.0:9002".parse().unwrap())
        );
        assert!(parse_udp_url("tcp://1.2.3.4:5").is_err());
        assert!(parse_udp_url("udp://nonsense").is_err());
    }
}
