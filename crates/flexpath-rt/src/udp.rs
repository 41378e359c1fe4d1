//! Live offsets (and force samples) over UDP: from a sensor process on the same machine over
//! loopback, or, with a shared key that authenticates every datagram, from another machine.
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
//! # Authenticated datagrams (`--key FILE`)
//! With a shared key ([`Key`]: 32 bytes, `flexpath keygen`), every datagram is the 32 bytes
//! above followed by their HMAC-SHA256 tag (RFC 2104, the key as it is), 64 bytes in all:
//!
//! | bytes | field |
//! |---|---|
//! | 0..32 | the datagram above (magic, kind, sequence number, send time, value) |
//! | 32..64 | `HMAC-SHA256(key, bytes 0..32)` |
//!
//! From Python: `body = struct.pack("<4sIQQd", b"FPO1", 0, seq, time.time_ns(), y_m)` and
//! `body + hmac.new(key, body, hashlib.sha256).digest()`. An authenticated receiver
//! ([`UdpOffsets::bind_authenticated`]) checks the tag first (in constant time), before it
//! reads anything else, and then needs a send time within its window of its own clock (in
//! both directions; 0, "unknown", is refused), so a recorded datagram can be replayed neither
//! later (its time) nor sooner (its sequence number). The sequence number is the sender's to
//! keep strictly increasing across its restarts: `flexpath send-offsets` starts at its clock
//! in microseconds. A receiver without a key listens on loopback only ([`UdpOffsets::bind`]
//! refuses any other address: any host that reaches it could move the probe).
//!
//! # What is dropped (and counted)
//! Datagrams of another length, magic or kind (*malformed*); without a valid tag where a key
//! is set, unauthenticated 32-byte datagrams included (*bad tag*); a non-finite value or an
//! index that is not a whole number (*non-finite*); a sequence number not above the last
//! accepted one (*out of order*: replays and duplicates); a send time older than the
//! receiver's clock by more than the maximum age, or none where a key is set (*stale*); a
//! send time ahead of the receiver's clock by more than the maximum age (*future*). Both
//! clocks must agree: on one machine they do; across machines they need a common time source
//! (PTP or NTP) well within the window.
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

use hmac::digest::KeyInit;
use hmac::{Hmac, Mac};
use sha2::Sha256;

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
    /// No valid tag for the receiver's key (an unauthenticated datagram included).
    BadTag,
    /// The send time is ahead of the receiver's clock by more than the maximum age.
    Future,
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

/// An authenticated datagram's tag length, bytes (HMAC-SHA256).
pub const TAG_LEN: usize = 32;
/// An authenticated datagram's length, bytes: the datagram and its tag.
pub const SEALED_LEN: usize = DATAGRAM_LEN + TAG_LEN;
/// A key's length, bytes.
pub const KEY_LEN: usize = 32;

/// A shared secret for authenticated datagrams (module documentation): 32 bytes, kept as the
/// keyed HMAC-SHA256 state, so that each datagram costs two SHA-256 blocks and no
/// allocation. Its `Debug` output does not show the key.
#[derive(Clone)]
pub struct Key {
    mac: Hmac<Sha256>,
}

impl std::fmt::Debug for Key {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Key(..)")
    }
}

impl Key {
    /// The key of these 32 bytes.
    pub fn from_bytes(bytes: &[u8; KEY_LEN]) -> Self {
        // HMAC pads a key shorter than SHA-256's 64-byte block with zeros (RFC 2104): the
        // padded key gives the same tags, and the fixed size cannot fail.
        let mut block = [0u8; 64];
        block[..KEY_LEN].copy_from_slice(bytes);
        Self {
            mac: <Hmac<Sha256> as KeyInit>::new(&block.into()),
        }
    }

    /// A key file's contents: 64 hexadecimal digits (what `flexpath keygen` writes; white
    /// space around them is ignored), or exactly 32 bytes of any value.
    ///
    /// # Errors
    /// A message saying what the contents are instead.
    pub fn parse(contents: &[u8]) -> Result<Self, String> {
        if let Ok(raw) = <&[u8; KEY_LEN]>::try_from(contents) {
            return Ok(Self::from_bytes(raw));
        }
        let text = contents.trim_ascii();
        let digit = |c: u8| (c as char).to_digit(16);
        if text.len() == 2 * KEY_LEN && text.iter().all(|&c| digit(c).is_some()) {
            let mut key = [0u8; KEY_LEN];
            for (k, pair) in key.iter_mut().zip(text.chunks_exact(2)) {
                let (hi, lo) = (digit(pair[0]).unwrap_or(0), digit(pair[1]).unwrap_or(0));
                *k = (hi * 16 + lo) as u8;
            }
            return Ok(Self::from_bytes(&key));
        }
        Err(format!(
            "a key is 64 hexadecimal digits (`flexpath keygen` writes one) or exactly 32 bytes; \
             this is {} bytes{}",
            contents.len(),
            if text.len() == 2 * KEY_LEN {
                " that are not all hexadecimal digits"
            } else {
                ""
            }
        ))
    }

    /// Reads a key file ([`Key::parse`]).
    ///
    /// # Errors
    /// The file cannot be read, or holds no key (the message names the file).
    pub fn read_file(path: &std::path::Path) -> std::io::Result<Self> {
        let contents = std::fs::read(path).map_err(|e| {
            std::io::Error::new(
                e.kind(),
                format!("cannot read key file {}: {e}", path.display()),
            )
        })?;
        Self::parse(&contents).map_err(|e| {
            std::io::Error::new(
                std::io::ErrorKind::InvalidData,
                format!("key file {}: {e}", path.display()),
            )
        })
    }

    /// The tag of a datagram's 32 bytes.
    pub fn tag(&self, body: &[u8; DATAGRAM_LEN]) -> [u8; TAG_LEN] {
        let mut mac = self.mac.clone();
        mac.update(body);
        mac.finalize().into_bytes().into()
    }

    /// A datagram's 32 bytes followed by their tag.
    pub fn seal(&self, body: &[u8; DATAGRAM_LEN]) -> [u8; SEALED_LEN] {
        let mut b = [0u8; SEALED_LEN];
        b[..DATAGRAM_LEN].copy_from_slice(body);
        b[DATAGRAM_LEN..].copy_from_slice(&self.tag(body));
        b
    }

    /// The datagram inside an authenticated one whose tag is valid (compared in constant
    /// time). Allocation-free.
    ///
    /// # Errors
    /// [`Drop::BadTag`] for a wrong tag or an unauthenticated (32-byte) datagram,
    /// [`Drop::Malformed`] for any other length.
    pub fn open<'a>(&self, bytes: &'a [u8]) -> Result<&'a [u8], Drop> {
        if bytes.len() == DATAGRAM_LEN {
            return Err(Drop::BadTag);
        }
        if bytes.len() != SEALED_LEN {
            return Err(Drop::Malformed);
        }
        let (body, tag) = bytes.split_at(DATAGRAM_LEN);
        let mut mac = self.mac.clone();
        mac.update(body);
        mac.verify_slice(tag).map_err(|_| Drop::BadTag)?;
        Ok(body)
    }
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
    /// Whether datagrams had to carry a valid tag (a key was set).
    pub authenticated: bool,
    /// Datagrams read from the socket.
    pub received: u64,
    /// Accepted.
    pub accepted: u64,
    /// Dropped: wrong length, magic or kind.
    pub malformed: u64,
    /// Dropped: no valid tag for the key (unauthenticated datagrams included).
    pub bad_tag: u64,
    /// Dropped: non-finite value or fractional index.
    pub non_finite: u64,
    /// Dropped: sequence number not above the last accepted one.
    pub out_of_order: u64,
    /// Dropped: older than the maximum age (or, with a key, no send time).
    pub stale: u64,
    /// Dropped: a send time ahead of the receiver's clock by more than the maximum age.
    pub future: u64,
}

impl UdpStats {
    /// Datagrams dropped, for any reason.
    pub fn dropped(&self) -> u64 {
        self.received - self.accepted
    }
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
    checks: Checks,
}

/// What every datagram passes, in this order: its tag (with a key), its parse, its sequence
/// number and its send time; and the counters. No socket: [`UdpOffsets::take`] feeds it
/// directly.
#[derive(Debug)]
struct Checks {
    key: Option<Key>,
    max_age_ns: Option<u64>,
    last_seq: Option<u64>,
    stats: UdpStats,
}

impl Link {
    /// Binds `addr` without waiting. Without a key only a loopback address is allowed; with
    /// one, a maximum age is needed (it is the replay window).
    fn bind(
        addr: SocketAddr,
        max_age: Option<Duration>,
        key: Option<Key>,
    ) -> std::io::Result<Self> {
        if key.is_none() && !addr.ip().is_loopback() {
            return Err(std::io::Error::new(
                std::io::ErrorKind::PermissionDenied,
                format!(
                    "refusing to listen on {addr} without a key: any host that reaches it could \
                     move the probe; give a shared key (--key FILE, made by `flexpath keygen`) \
                     or listen on loopback (127.0.0.1)"
                ),
            ));
        }
        let max_age_ns = max_age.map(|d| d.as_nanos().min(u128::from(u64::MAX)) as u64);
        if key.is_some() && max_age_ns.is_none_or(|a| a == 0) {
            return Err(std::io::Error::new(
                std::io::ErrorKind::InvalidInput,
                "an authenticated receiver needs a time window (a maximum age above 0): \
                 without one, a recorded datagram could be replayed to a restarted receiver",
            ));
        }
        let socket = UdpSocket::bind(addr)?;
        socket.set_nonblocking(true)?;
        Ok(Self {
            socket,
            checks: Checks {
                stats: UdpStats {
                    authenticated: key.is_some(),
                    ..UdpStats::default()
                },
                key,
                max_age_ns,
                last_seq: None,
            },
        })
    }

    /// Reads what has arrived (at most [`MAX_DATAGRAMS_PER_POLL`]) without waiting, each
    /// through [`Checks::take`]. Allocation-free.
    fn drain<T>(
        &mut self,
        parse: impl Fn(&[u8]) -> Result<(T, u64, u64), Drop>,
        mut on: impl FnMut(T, u64),
    ) {
        // Larger than a datagram, so that a longer one shows as such.
        let mut buf = [0u8; 2 * SEALED_LEN];
        for _ in 0..MAX_DATAGRAMS_PER_POLL {
            let n = match self.socket.recv(&mut buf) {
                Ok(n) => n,
                // WouldBlock: nothing more; any other error: try again next cycle.
                Err(_) => break,
            };
            self.checks.take(&buf[..n], &parse, &mut on);
        }
    }
}

impl Checks {
    /// One datagram: its tag checked (with a key), parsed by `parse` into `(value, seq,
    /// sent_unix_ns)`, checked for order and time, counted, and handed to `on` if accepted.
    /// Allocation-free.
    fn take<T>(
        &mut self,
        bytes: &[u8],
        parse: &impl Fn(&[u8]) -> Result<(T, u64, u64), Drop>,
        on: &mut impl FnMut(T, u64),
    ) {
        self.stats.received += 1;
        let body = match &self.key {
            Some(key) => key.open(bytes),
            None => Ok(bytes),
        };
        match body
            .and_then(parse)
            .and_then(|(v, seq, sent)| self.check(seq, sent).map(|()| (v, sent)))
        {
            Ok((v, sent)) => {
                self.stats.accepted += 1;
                on(v, sent);
            }
            Err(Drop::Malformed) => self.stats.malformed += 1,
            Err(Drop::BadTag) => self.stats.bad_tag += 1,
            Err(Drop::NonFinite) => self.stats.non_finite += 1,
            Err(Drop::OutOfOrder) => self.stats.out_of_order += 1,
            Err(Drop::Stale) => self.stats.stale += 1,
            Err(Drop::Future) => self.stats.future += 1,
        }
    }

    fn check(&mut self, seq: u64, sent_unix_ns: u64) -> Result<(), Drop> {
        if self.last_seq.is_some_and(|last| seq <= last) {
            return Err(Drop::OutOfOrder);
        }
        if sent_unix_ns == 0 && self.key.is_some() {
            return Err(Drop::Stale);
        }
        if let (Some(max_age), true) = (self.max_age_ns, sent_unix_ns != 0) {
            let now = unix_now_ns();
            if now.saturating_sub(sent_unix_ns) > max_age {
                return Err(Drop::Stale);
            }
            if sent_unix_ns.saturating_sub(now) > max_age {
                return Err(Drop::Future);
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
    /// Binds a non-blocking receiver of unauthenticated datagrams at `addr`, a loopback
    /// address. `max_age`: drop datagrams whose send time is older than this (None: no age
    /// check).
    ///
    /// # Errors
    /// `addr` is not a loopback address (`PermissionDenied`: use
    /// [`UdpOffsets::bind_authenticated`]), or the socket could not be bound or made
    /// non-blocking.
    pub fn bind(addr: SocketAddr, max_age: Option<Duration>) -> std::io::Result<Self> {
        Self::with_link(Link::bind(addr, max_age, None)?)
    }

    /// Binds a non-blocking receiver of authenticated datagrams (module documentation) at
    /// `addr`, any address: only datagrams with a valid tag for `key` and a send time within
    /// `window` of this machine's clock are accepted.
    ///
    /// # Errors
    /// A zero window, or the socket could not be bound or made non-blocking.
    pub fn bind_authenticated(
        addr: SocketAddr,
        key: Key,
        window: Duration,
    ) -> std::io::Result<Self> {
        Self::with_link(Link::bind(addr, Some(window), Some(key))?)
    }

    fn with_link(link: Link) -> std::io::Result<Self> {
        Ok(Self {
            link,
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
        self.link.checks.stats
    }

    /// The newest accepted offset ([`Offset::Missing`] before the first).
    pub fn newest(&self) -> Offset {
        self.newest
    }

    /// Whether any datagram has been accepted yet.
    pub fn has_offset(&self) -> bool {
        self.link.checks.stats.accepted > 0
    }

    /// Reads what has arrived (at most [`MAX_DATAGRAMS_PER_POLL`]) without waiting; `cycle`
    /// dates accepted ones for [`OffsetSource::silent_cycles`].
    pub fn drain(&mut self, cycle: u64) {
        self.receive(cycle, None);
    }

    /// Handles `bytes` as a datagram that arrived in `cycle`, through the same checks as
    /// those read from the socket (for tests, and for replaying recorded traffic).
    /// Allocation-free.
    pub fn take(&mut self, bytes: &[u8], cycle: u64) {
        self.receive(cycle, Some(bytes));
    }

    /// What [`UdpOffsets::drain`] (`bytes` None) and [`UdpOffsets::take`] share.
    fn receive(&mut self, cycle: u64, bytes: Option<&[u8]>) {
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
        let mut on = |offset: Offset, sent_ns: u64| {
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
        };
        match bytes {
            Some(b) => link.checks.take(b, &parse, &mut on),
            None => link.drain(parse, on),
        }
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
    /// Binds a non-blocking receiver of unauthenticated force datagrams at `addr`, a loopback
    /// address. `max_age`: drop datagrams whose send time is older than this (None: no age
    /// check).
    ///
    /// # Errors
    /// As [`UdpOffsets::bind`].
    pub fn bind(addr: SocketAddr, max_age: Option<Duration>) -> std::io::Result<Self> {
        Ok(Self {
            link: Link::bind(addr, max_age, None)?,
            newest: None,
        })
    }

    /// Binds a non-blocking receiver of authenticated force datagrams at `addr` (as
    /// [`UdpOffsets::bind_authenticated`]).
    ///
    /// # Errors
    /// As [`UdpOffsets::bind_authenticated`].
    pub fn bind_authenticated(
        addr: SocketAddr,
        key: Key,
        window: Duration,
    ) -> std::io::Result<Self> {
        Ok(Self {
            link: Link::bind(addr, Some(window), Some(key))?,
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
        self.link.checks.stats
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

    fn hex(bytes: &[u8]) -> String {
        bytes.iter().map(|b| format!("{b:02x}")).collect()
    }

    #[test]
    fn tags_agree_with_pythons_hmac() {
        // Python's own hmac module (an implementation nobody here wrote):
        // hmac.new(bytes(range(32)), struct.pack("<4sIQQd", b"FPO1", 0, 42,
        // 1700000000000000000, 0.0125), hashlib.sha256).hexdigest(), and the same for a force
        // datagram `b"FPF1", 0, 7, 1700000000000000001, 5.5`.
        let raw: [u8; KEY_LEN] = std::array::from_fn(|i| i as u8);
        let key = Key::from_bytes(&raw);
        let d = Datagram {
            seq: 42,
            sent_unix_ns: 1_700_000_000_000_000_000,
            offset: Offset::Metres(0.0125),
        };
        assert_eq!(
            hex(&key.tag(&d.encode())),
            "b12cb4978b8fb039b679a78f35b4350d95b5717a3e0315d29845f9fb96407f5b"
        );
        let f = ForceDatagram {
            seq: 7,
            sent_unix_ns: 1_700_000_000_000_000_001,
            force_n: 5.5,
        };
        assert_eq!(
            hex(&key.tag(&f.encode())),
            "34998650def9ac43a6a20df7edf255821095c12299f02a0eec65826acd8e2619"
        );
        let sealed = key.seal(&d.encode());
        assert_eq!(key.open(&sealed), Ok(&d.encode()[..]));
        // The same key from its file forms.
        let text = format!("{}\n", hex(&raw));
        for contents in [text.as_bytes(), &raw[..], text.to_uppercase().as_bytes()] {
            let k = Key::parse(contents).unwrap();
            assert_eq!(k.tag(&d.encode()), key.tag(&d.encode()));
        }
        for bad in [&b"abc"[..], &[0u8; 33][..], "g".repeat(64).as_bytes()] {
            let e = Key::parse(bad).unwrap_err();
            assert!(e.contains("64 hexadecimal digits"), "{e}");
        }
        assert_eq!(format!("{key:?}"), "Key(..)");
    }

    #[test]
    fn an_authenticated_receiver_drops_forged_replayed_and_untimely_datagrams() {
        let raw = [7u8; KEY_LEN];
        let key = Key::from_bytes(&raw);
        let mut rx = UdpOffsets::bind_authenticated(
            "127.0.0.1:0".parse().unwrap(),
            key.clone(),
            Duration::from_millis(100),
        )
        .unwrap()
        .hold_newest();
        let now = unix_now_ns();
        let body = |seq: u64, t: u64, y: f64| {
            Datagram {
                seq,
                sent_unix_ns: t,
                offset: Offset::Metres(y),
            }
            .encode()
        };
        let good = key.seal(&body(10, now, 0.001));
        rx.take(&good, 1);
        assert_eq!(rx.newest(), Offset::Metres(0.001));
        // A tag of another key; an unauthenticated datagram; a changed bit in the body or
        // the tag; cut short; too long; the tag alone (32 bytes: an unauthenticated one).
        let other = Key::from_bytes(&[8u8; KEY_LEN]).seal(&body(11, now, 0.03));
        let mut flipped = key.seal(&body(12, now, 0.03));
        flipped[26] ^= 0x10;
        let mut bad_tag = key.seal(&body(13, now, 0.03));
        bad_tag[63] ^= 1;
        for bytes in [
            &other[..],
            &body(14, now, 0.03)[..],
            &flipped[..],
            &bad_tag[..],
            &good[..63],
            &[good.as_slice(), &[0]].concat()[..],
            &good[32..],
        ] {
            rx.take(bytes, 2);
        }
        // Replayed, and an older sequence number with a valid tag.
        rx.take(&good, 3);
        rx.take(&key.seal(&body(9, now, 0.03)), 3);
        // Valid tags, but no time, 2 s old, 2 s ahead.
        rx.take(&key.seal(&body(20, 0, 0.03)), 4);
        rx.take(&key.seal(&body(21, now - 2_000_000_000, 0.03)), 4);
        rx.take(&key.seal(&body(22, now + 2_000_000_000, 0.03)), 4);
        assert_eq!(rx.newest(), Offset::Metres(0.001), "nothing moved it");
        let st = rx.stats();
        assert_eq!(
            (st.received, st.accepted, st.bad_tag, st.malformed),
            (13, 1, 5, 2),
            "{st:?}"
        );
        assert_eq!(
            (st.out_of_order, st.stale, st.future, st.non_finite),
            (2, 2, 1, 0),
            "{st:?}"
        );
        assert!(st.authenticated);
        assert_eq!(st.dropped(), 12);
        // A forged datagram did not advance the sequence number: the next valid one, just
        // above the first, is accepted.
        rx.take(&key.seal(&body(11, unix_now_ns(), -0.002)), 5);
        assert_eq!(rx.newest(), Offset::Metres(-0.002));
        // The force receiver shares the checks.
        let mut f = UdpForce::bind_authenticated(
            "127.0.0.1:0".parse().unwrap(),
            key.clone(),
            Duration::from_millis(100),
        )
        .unwrap();
        let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
        let addr = f.local_addr().unwrap();
        let fd = |seq: u64, force_n: f64| ForceDatagram {
            seq,
            sent_unix_ns: unix_now_ns(),
            force_n,
        };
        tx.send_to(&fd(1, 3.0).encode(), addr).unwrap();
        tx.send_to(
            &Key::from_bytes(&[1; KEY_LEN]).seal(&fd(2, 9.0).encode()),
            addr,
        )
        .unwrap();
        tx.send_to(&key.seal(&fd(3, 4.5).encode()), addr).unwrap();
        let t = Instant::now();
        while f.stats().received < 3 && t.elapsed() < Duration::from_secs(5) {
            f.drain(1);
        }
        assert_eq!((f.stats().accepted, f.stats().bad_tag), (1, 2));
        assert_eq!(f.newest(), Some(4.5));
    }

    #[test]
    fn listening_beyond_loopback_needs_a_key() {
        let any: SocketAddr = "0.0.0.0:0".parse().unwrap();
        let e = UdpOffsets::bind(any, None).unwrap_err();
        assert_eq!(e.kind(), std::io::ErrorKind::PermissionDenied);
        let msg = e.to_string();
        assert!(
            msg.contains("without a key") && msg.contains("--key"),
            "{msg}"
        );
        assert!(UdpForce::bind(any, None).is_err());
        let key = Key::from_bytes(&[3; KEY_LEN]);
        assert!(
            UdpOffsets::bind_authenticated(any, key.clone(), Duration::from_millis(50)).is_ok()
        );
        let e = UdpOffsets::bind_authenticated(any, key, Duration::ZERO).unwrap_err();
        assert!(e.to_string().contains("time window"), "{e}");
        assert!(UdpOffsets::bind("[::1]:0".parse().unwrap(), None).is_ok() || cfg!(not(unix)));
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
