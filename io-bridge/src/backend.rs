//! Buses: one [`Bus`] trait over every way the bench reaches CAN, chosen by a URL-like string.
//!
//! | spec | what |
//! |---|---|
//! | `socketcan:IFACE` | a Linux SocketCAN interface (real adapter, vcan); fails at open on a kernel without CAN |
//! | `slcan:PATH[@BITRATE][?baud=N]` | the host of an SLCAN adapter on a serial port (CANable...): sends `C`, `Sn` for the CAN bitrate (default 1 Mbit/s), `O`; `baud` is the serial line's (default 115200, ignored by USB CDC adapters) |
//! | `slcan-pty:LINK` | a virtual SLCAN adapter: a pseudo-terminal whose slave is symlinked at `LINK`, for a host (python-can, slcand) to open |
//! | `udp://REMOTE:PORT[?bind=LOCAL:PORT]` | cannelloni's UDP format to a cannelloni peer |
//! | `log:FILE` | replays a candump log at its recorded timing (read-only) |
//!
//! Bad input never stops a bus: malformed lines and packets are skipped and counted
//! ([`BusStats`]), with a rate-limited warning on stderr; error frames and bus-off are counted.
//!
//! Nor does a slow or absent peer. Nothing blocks on a peer: what it does not take waits in a
//! bounded queue ([`TX_QUEUE_LINES`] lines for a tty, the kernel's buffer for a socket); when
//! that is full the oldest waiting frame is dropped (a controller needs the newest state, not
//! the oldest) and counted in `tx_dropped`; frames received and not taken by the caller wait in
//! a queue of [`RX_QUEUE_FRAMES`], beyond which the oldest go, counted in `rx_overrun`. A pty
//! whose host stopped reading, or closed it, takes traffic again when a host reads. Whether
//! drops fail a run is the run's verdict's business, not the bus's.

use std::io::{BufRead, Read, Write};
use std::net::UdpSocket;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use crate::slcan::{Chunk, Line, LineSplitter};
use crate::{CanFrame, candump, cannelloni, slcan};

/// Counters of a bus.
#[derive(
    Debug,
    Clone,
    Copy,
    Default,
    PartialEq,
    Eq,
    serde::Serialize,
    serde::Deserialize,
    schemars::JsonSchema,
)]
pub struct BusStats {
    /// Frames received.
    pub frames_in: u64,
    /// Frames sent.
    pub frames_out: u64,
    /// Malformed lines or packets skipped.
    pub malformed: u64,
    /// Error frames received.
    pub error_frames: u64,
    /// Error frames that reported bus-off.
    pub bus_off: u64,
    /// Frames not sent (channel closed, no peer yet).
    pub dropped: u64,
    /// Frames dropped on the way out: the peer did not take them (queue full, buffer full,
    /// peer unreachable).
    #[serde(default)]
    pub tx_dropped: u64,
    /// Frames received and dropped before the caller took them (receive queue full).
    #[serde(default)]
    pub rx_overrun: u64,
    /// cannelloni: packets missing from the peer's sequence numbers.
    #[serde(default)]
    pub packets_lost: u64,
    /// cannelloni: packets that came after a later one (a sequence number behind).
    #[serde(default)]
    pub packets_reordered: u64,
    /// cannelloni: packets from an address other than the configured peer's (ignored).
    #[serde(default)]
    pub foreign_packets: u64,
}

/// An I/O error that only means "nothing now" (a timed-out or non-blocking call, a signal).
fn not_now(e: &std::io::Error) -> bool {
    matches!(
        e.kind(),
        std::io::ErrorKind::TimedOut
            | std::io::ErrorKind::WouldBlock
            | std::io::ErrorKind::Interrupted
    )
}

/// Lines waiting for a slow tty reader, at most.
pub const TX_QUEUE_LINES: usize = 1024;
/// Frames received and not yet taken, at most.
pub const RX_QUEUE_FRAMES: usize = 4096;

/// Pushes a received frame, dropping the oldest when the queue is full.
fn push_rx(queue: &mut std::collections::VecDeque<CanFrame>, stats: &mut BusStats, f: CanFrame) {
    if queue.len() >= RX_QUEUE_FRAMES {
        queue.pop_front();
        stats.rx_overrun += 1;
    }
    queue.push_back(f);
}

/// Whole lines for a tty that may not read: written without blocking, at most [`TX_QUEUE_LINES`]
/// held (the oldest not yet begun dropped beyond), one allocation at creation.
struct TxQueue {
    bytes: std::collections::VecDeque<u8>,
    lines: std::collections::VecDeque<usize>,
    /// Bytes of the first line already written.
    begun: usize,
}

impl TxQueue {
    fn new() -> TxQueue {
        TxQueue {
            bytes: std::collections::VecDeque::with_capacity(TX_QUEUE_LINES * 32),
            lines: std::collections::VecDeque::with_capacity(TX_QUEUE_LINES),
            begun: 0,
        }
    }

    /// Queues a line; true when an older one was dropped for it.
    fn push(&mut self, line: &[u8]) -> bool {
        let mut dropped = false;
        if self.lines.len() >= TX_QUEUE_LINES {
            // The oldest line not yet begun: the first, or the second when the first is half out.
            let i = usize::from(self.begun > 0).min(self.lines.len() - 1);
            let start: usize = self.lines.iter().take(i).sum();
            let n = self.lines.remove(i).unwrap_or(0);
            self.bytes.drain(start..start + n);
            dropped = true;
        }
        self.bytes.extend(line);
        self.lines.push_back(line.len());
        dropped
    }

    /// Writes what `port` takes now (its timeout must be zero); an error other than "not now".
    fn flush(&mut self, port: &mut dyn Write) -> std::io::Result<()> {
        while let Some(&len) = self.lines.front() {
            let (a, b) = self.bytes.as_slices();
            let chunk = if a.is_empty() { b } else { a };
            let want = (len - self.begun).min(chunk.len());
            match port.write(&chunk[..want]) {
                Ok(0) => return Ok(()),
                Ok(n) => {
                    self.bytes.drain(..n);
                    self.begun += n;
                    if self.begun == len {
                        self.lines.pop_front();
                        self.begun = 0;
                    }
                }
                Err(e) if not_now(&e) => {
                    return Ok(());
                }
                Err(e) => return Err(e),
            }
        }
        Ok(())
    }

    fn waiting(&self) -> usize {
        self.lines.len()
    }
}

/// A bus that cannot be opened or used.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum BusError {
    /// The spec or the device is wrong; the message says what to do.
    #[error("{0}")]
    Open(String),
    /// An I/O failure on an open bus.
    #[error("{0}")]
    Io(String),
    /// The bus cannot send (a replayed log).
    #[error("{0} is read-only")]
    ReadOnly(String),
}

/// A CAN bus.
pub trait Bus: Send {
    /// Sends one frame.
    fn send(&mut self, f: &CanFrame) -> Result<(), BusError>;
    /// The next frame, waiting at most `timeout` (zero: do not wait).
    fn recv(&mut self, timeout: Duration) -> Result<Option<CanFrame>, BusError>;
    /// Counters.
    fn stats(&self) -> BusStats;
    /// What this bus is (for messages).
    fn describe(&self) -> String;
    /// Whether frames sent now reach a peer (a virtual adapter: once its host opened the
    /// channel). Polls the bus.
    fn ready(&mut self) -> Result<bool, BusError> {
        Ok(true)
    }
    /// Whether the bus has nothing more to give, ever (a replayed log at its end).
    fn finished(&self) -> bool {
        false
    }
    /// Frames queued for a peer that has not taken them yet.
    fn pending_tx(&self) -> usize {
        0
    }
}

/// A warning printed at most once per second, with the count of the ones held back.
#[derive(Debug, Default)]
pub struct RateLimited {
    last: Option<Instant>,
    held: u64,
}

impl RateLimited {
    /// Prints `msg` unless one was printed within the last second.
    pub fn warn(&mut self, what: &str, msg: &str) {
        let now = Instant::now();
        if self
            .last
            .is_some_and(|t| now.duration_since(t) < Duration::from_secs(1))
        {
            self.held += 1;
            return;
        }
        if self.held > 0 {
            eprintln!(
                "{what}: warning: {msg} ({} more since the last warning)",
                self.held
            );
        } else {
            eprintln!("{what}: warning: {msg}");
        }
        self.held = 0;
        self.last = Some(now);
    }
}

/// The bus kinds a spec can name.
pub const SCHEMES: [&str; 5] = ["socketcan:", "slcan:", "slcan-pty:", "udp://", "log:"];

/// Checks a spec's form without opening anything (for early, clear errors).
pub fn check_spec(spec: &str) -> Result<(), BusError> {
    if SCHEMES
        .iter()
        .any(|s| spec.starts_with(s) && spec.len() > s.len())
    {
        Ok(())
    } else {
        Err(BusError::Open(format!(
            "unknown bus {spec:?}: use socketcan:IFACE, slcan:/dev/ttyX[@BITRATE], slcan-pty:LINK, udp://HOST:PORT[?bind=HOST:PORT] or log:FILE"
        )))
    }
}

/// Opens a bus from its spec (module docs).
pub fn open(spec: &str) -> Result<Box<dyn Bus>, BusError> {
    let (path, query) = match spec.split_once('?') {
        Some((p, q)) => (p, Some(q)),
        None => (spec, None),
    };
    let param = |key: &str| {
        query.and_then(|q| {
            q.split('&')
                .find_map(|kv| kv.strip_prefix(key).and_then(|v| v.strip_prefix('=')))
        })
    };
    if let Some(iface) = path.strip_prefix("socketcan:") {
        return Ok(Box::new(SocketCanBus::open(iface)?));
    }
    if let Some(rest) = path.strip_prefix("slcan:") {
        let (dev, bitrate) = match rest.rsplit_once('@') {
            Some((d, b)) => (
                d,
                b.parse::<u32>().map_err(|_| {
                    BusError::Open(format!("{spec}: CAN bitrate {b:?} is not a number"))
                })?,
            ),
            None => (rest, 1_000_000),
        };
        let baud = match param("baud") {
            Some(b) => b.parse::<u32>().map_err(|_| {
                BusError::Open(format!("{spec}: serial baud {b:?} is not a number"))
            })?,
            None => 115_200,
        };
        return Ok(Box::new(SlcanHost::open(dev, baud, bitrate)?));
    }
    if let Some(link) = path.strip_prefix("slcan-pty:") {
        return Ok(Box::new(SlcanPty::create(PathBuf::from(link))?));
    }
    if let Some(addr) = path.strip_prefix("udp://") {
        // Loopback unless told: a bench does not listen on every interface by default.
        let bind = param("bind").unwrap_or("127.0.0.1:0");
        let any = match param("accept") {
            None | Some("peer") => false,
            Some("any") => true,
            Some(x) => {
                return Err(BusError::Open(format!(
                    "{spec}: accept={x:?}: use accept=peer (default: only the remote's packets) or accept=any"
                )));
            }
        };
        let mut b = UdpBus::open(addr, bind)?;
        b.accept_any = any;
        return Ok(Box::new(b));
    }
    if let Some(file) = path.strip_prefix("log:") {
        return Ok(Box::new(LogReplay::open(file)?));
    }
    Err(BusError::Open(format!(
        "unknown bus {spec:?}: use socketcan:IFACE, slcan:/dev/ttyX[@BITRATE], slcan-pty:LINK, udp://HOST:PORT[?bind=HOST:PORT] or log:FILE"
    )))
}

// ---------------------------------------------------------------------------------------------
// SocketCAN

/// A SocketCAN interface, classic and CAN FD frames (a `CAN_RAW_FD_FRAMES` socket: an FD frame
/// on an interface without FD is refused by the kernel, counted as a send error).
pub struct SocketCanBus {
    sock: socketcan::CanFdSocket,
    iface: String,
    stats: BusStats,
}

impl SocketCanBus {
    /// Opens `iface`; on a kernel without CAN the error says so and what to use instead.
    pub fn open(iface: &str) -> Result<SocketCanBus, BusError> {
        use socketcan::Socket;
        match socketcan::CanFdSocket::open(iface) {
            Ok(sock) => Ok(SocketCanBus {
                sock,
                iface: iface.to_string(),
                stats: BusStats::default(),
            }),
            Err(e) => {
                let no_can = !std::path::Path::new("/proc/net/can").exists()
                    || matches!(e.raw_os_error(), Some(libc::EAFNOSUPPORT));
                let hint = if no_can {
                    " (this kernel has no SocketCAN support: no /proc/net/can, AF_CAN unavailable; use slcan:, slcan-pty:, udp:// or log: instead)"
                } else {
                    " (is the interface up? `ip link set IFACE up type can bitrate 1000000`, or `ip link add IFACE type vcan`)"
                };
                Err(BusError::Open(format!("socketcan:{iface}: {e}{hint}")))
            }
        }
    }
}

impl Bus for SocketCanBus {
    fn send(&mut self, f: &CanFrame) -> Result<(), BusError> {
        use socketcan::{ExtendedId, Id, Socket, StandardId};
        let id: Id = if f.extended {
            ExtendedId::new(f.id).map(Id::Extended)
        } else {
            StandardId::new(f.id as u16).map(Id::Standard)
        }
        .ok_or_else(|| BusError::Io(format!("identifier {:#x} out of range", f.id)))?;
        let built = || BusError::Io("frame cannot be built".into());
        let written = if f.fd {
            let mut flags = socketcan::frame::FdFlags::empty();
            if f.brs {
                flags |= socketcan::frame::FdFlags::BRS;
            }
            if f.esi {
                flags |= socketcan::frame::FdFlags::ESI;
            }
            let fr = socketcan::CanFdFrame::with_flags(id, f.payload(), flags).ok_or_else(built)?;
            self.sock.write_frame(&fr)
        } else {
            use socketcan::EmbeddedFrame;
            let fr = if f.rtr {
                socketcan::CanFrame::new_remote(id, f.dlc as usize)
            } else {
                socketcan::CanFrame::new(id, f.payload())
            }
            .ok_or_else(built)?;
            self.sock.write_frame(&fr)
        };
        match written {
            Ok(()) => self.stats.frames_out += 1,
            // The interface's queue is full (ENOBUFS: the bus is busy or nobody acknowledges):
            // the frame is lost, counted, and the next one tried.
            Err(e)
                if e.raw_os_error() == Some(libc::ENOBUFS)
                    || e.kind() == std::io::ErrorKind::WouldBlock =>
            {
                self.stats.tx_dropped += 1;
            }
            Err(e) => return Err(BusError::Io(format!("socketcan:{}: {e}", self.iface))),
        }
        Ok(())
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<CanFrame>, BusError> {
        use socketcan::{EmbeddedFrame, Frame, Socket};
        use std::os::fd::AsRawFd;
        // The crate's own timed read polls in whole ms (a 20 µs wait would spin): ppoll.
        if !wait_readable(self.sock.as_raw_fd(), timeout) {
            return Ok(None);
        }
        let fr = match self.sock.read_frame() {
            Ok(fr) => fr,
            Err(e) if not_now(&e) => {
                return Ok(None);
            }
            Err(e) => return Err(BusError::Io(format!("socketcan:{}: {e}", self.iface))),
        };
        let mut f = CanFrame {
            id: fr.raw_id() & 0x1FFF_FFFF,
            extended: fr.is_extended(),
            ..Default::default()
        };
        let d: &[u8] = match &fr {
            socketcan::CanAnyFrame::Normal(x) => x.data(),
            socketcan::CanAnyFrame::Remote(x) => {
                f.rtr = true;
                f.dlc = x.dlc().min(8) as u8;
                &[]
            }
            socketcan::CanAnyFrame::Error(x) => {
                f.error = true;
                f.extended = false;
                self.stats.error_frames += 1;
                x.data()
            }
            socketcan::CanAnyFrame::Fd(x) => {
                f.fd = true;
                f.brs = x.is_brs();
                f.esi = x.is_esi();
                x.data()
            }
        };
        let n = d.len().min(64);
        f.data[..n].copy_from_slice(&d[..n]);
        if !f.rtr {
            f.dlc = n as u8;
        }
        if f.is_bus_off() {
            self.stats.bus_off += 1;
        }
        self.stats.frames_in += 1;
        Ok(Some(f))
    }

    fn stats(&self) -> BusStats {
        self.stats
    }

    fn describe(&self) -> String {
        format!("socketcan:{}", self.iface)
    }
}

// ---------------------------------------------------------------------------------------------
// SLCAN, both roles

fn read_some(port: &mut dyn Read, buf: &mut [u8]) -> Result<usize, BusError> {
    match port.read(buf) {
        Ok(n) => Ok(n),
        Err(e) if not_now(&e) => Ok(0),
        Err(e) => Err(BusError::Io(e.to_string())),
    }
}

/// The host of an SLCAN adapter on a serial port.
pub struct SlcanHost {
    port: Box<dyn serialport::SerialPort>,
    dev: String,
    split: LineSplitter,
    tx: TxQueue,
    queue: std::collections::VecDeque<CanFrame>,
    stats: BusStats,
    warn: RateLimited,
    buf: [u8; 256],
}

impl SlcanHost {
    /// Opens the adapter at `dev` (serial `baud`), sets the CAN `bitrate` and opens the channel.
    pub fn open(dev: &str, baud: u32, bitrate: u32) -> Result<SlcanHost, BusError> {
        let cmd = slcan::bitrate_command(bitrate).ok_or_else(|| {
            BusError::Open(format!(
                "slcan:{dev}: bitrate {bitrate} is not one of {:?}",
                slcan::BITRATES
            ))
        })?;
        let port = serialport::new(dev, baud)
            .timeout(Duration::from_millis(1))
            .open()
            .map_err(|e| BusError::Open(format!("slcan:{dev}: {e}")))?;
        let mut h = SlcanHost {
            port,
            dev: dev.to_string(),
            split: LineSplitter::default(),
            tx: TxQueue::new(),
            queue: Default::default(),
            stats: BusStats::default(),
            warn: RateLimited::default(),
            buf: [0; 256],
        };
        for c in ["C\r", &cmd, "O\r"] {
            h.write(c.as_bytes())?;
        }
        Ok(h)
    }

    fn write(&mut self, b: &[u8]) -> Result<(), BusError> {
        // No flush: on a tty it is tcdrain(), which waits for the line to empty (hundreds of µs
        // on a pty); the write itself is unbuffered.
        self.port
            .write_all(b)
            .map_err(|e| BusError::Io(format!("slcan:{}: {e}", self.dev)))
    }
}

impl SlcanHost {
    /// Writes what the adapter takes now of the queued lines.
    fn flush_tx(&mut self) -> Result<(), BusError> {
        if self.tx.waiting() == 0 {
            return Ok(());
        }
        let _ = self.port.set_timeout(Duration::ZERO);
        self.tx
            .flush(&mut *self.port)
            .map_err(|e| BusError::Io(format!("slcan:{}: {e}", self.dev)))
    }
}

impl Bus for SlcanHost {
    fn send(&mut self, f: &CanFrame) -> Result<(), BusError> {
        // Queued, never blocking on an adapter that stalls (a full USB buffer).
        if self.tx.push(slcan::frame_line(f).as_bytes()) {
            self.stats.tx_dropped += 1;
            self.warn.warn(
                &format!("slcan:{}", self.dev),
                "the adapter does not take frames: dropping the oldest waiting",
            );
        }
        self.flush_tx()?;
        self.stats.frames_out += 1;
        Ok(())
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<CanFrame>, BusError> {
        let until = Instant::now() + timeout;
        loop {
            if let Some(f) = self.queue.pop_front() {
                return Ok(Some(f));
            }
            // Wait at most what is left (zero: poll without blocking).
            self.flush_tx()?;
            let left = until.saturating_duration_since(Instant::now());
            let _ = self.port.set_timeout(left.min(Duration::from_millis(1)));
            let n = read_some(&mut *self.port, &mut self.buf)?;
            let (queue, stats, warn, dev) =
                (&mut self.queue, &mut self.stats, &mut self.warn, &self.dev);
            self.split.feed(&self.buf[..n], |c| match c {
                Chunk::Line(l) => match slcan::parse_line(&l) {
                    Ok(Line::Frame(f)) => {
                        stats.frames_in += 1;
                        push_rx(queue, stats, f);
                    }
                    Ok(_) => {} // OK / acks / answers
                    Err(e) => {
                        stats.malformed += 1;
                        warn.warn(&format!("slcan:{dev}"), &e.to_string());
                    }
                },
                Chunk::Bell => stats.dropped += 1, // the adapter refused a command
                Chunk::TooLong => {
                    stats.malformed += 1;
                    warn.warn(&format!("slcan:{dev}"), "line too long, skipped");
                }
            });
            if !self.queue.is_empty() {
                continue;
            }
            if Instant::now() >= until {
                return Ok(None);
            }
        }
    }

    fn stats(&self) -> BusStats {
        self.stats
    }

    fn describe(&self) -> String {
        format!("slcan:{}", self.dev)
    }

    fn pending_tx(&self) -> usize {
        self.tx.waiting()
    }
}

/// A virtual SLCAN adapter on a pseudo-terminal: a host opens `LINK` (a symlink to the pty's
/// slave) and talks to the bench as to a USB adapter. Frames the host transmits are received
/// here; frames sent here reach the host once it has opened the channel (`O`).
pub struct SlcanPty {
    master: serialport::TTYPort,
    tx: TxQueue,
    // Held open so the master never sees a hang-up while no host is connected.
    _slave: serialport::TTYPort,
    link: PathBuf,
    split: LineSplitter,
    queue: std::collections::VecDeque<CanFrame>,
    open: bool,
    stats: BusStats,
    warn: RateLimited,
    buf: [u8; 256],
}

impl SlcanPty {
    /// Creates the pty and the symlink `link` to its slave (replacing a stale link).
    pub fn create(link: PathBuf) -> Result<SlcanPty, BusError> {
        use serialport::SerialPort;
        let (master, slave) = serialport::TTYPort::pair()
            .map_err(|e| BusError::Open(format!("slcan-pty: creating a pseudo-terminal: {e}")))?;
        let name = slave
            .name()
            .ok_or_else(|| BusError::Open("slcan-pty: the pty has no name".into()))?;
        if std::fs::symlink_metadata(&link).is_ok() {
            std::fs::remove_file(&link).map_err(|e| {
                BusError::Open(format!("slcan-pty: replacing {}: {e}", link.display()))
            })?;
        }
        std::os::unix::fs::symlink(&name, &link).map_err(|e| {
            BusError::Open(format!(
                "slcan-pty: linking {} to {name}: {e}",
                link.display()
            ))
        })?;
        Ok(SlcanPty {
            master,
            tx: TxQueue::new(),
            _slave: slave,
            link,
            split: LineSplitter::default(),
            queue: Default::default(),
            open: false,
            stats: BusStats::default(),
            warn: RateLimited::default(),
            buf: [0; 256],
        })
    }

    /// Whether the host has opened the channel.
    pub fn is_open(&self) -> bool {
        self.open
    }

    /// Queues `b` for the host and writes what it takes now: a host that stops reading fills
    /// the pty's buffer, then this queue, then loses the oldest lines (counted), never blocks us.
    fn reply(&mut self, b: &[u8]) -> Result<(), BusError> {
        if self.tx.push(b) {
            self.stats.tx_dropped += 1;
            self.warn.warn(
                &format!("slcan-pty:{}", self.link.display()),
                "the host is not reading: dropping the oldest waiting frames",
            );
        }
        self.flush_tx()
    }

    fn flush_tx(&mut self) -> Result<(), BusError> {
        use serialport::SerialPort;
        if self.tx.waiting() == 0 {
            return Ok(());
        }
        let _ = self.master.set_timeout(Duration::ZERO);
        self.tx
            .flush(&mut self.master)
            .map_err(|e| BusError::Io(format!("slcan-pty:{}: {e}", self.link.display())))
    }

    fn pump(&mut self) -> Result<(), BusError> {
        self.pump_for(Duration::ZERO)
    }

    /// Reads what the host sent, waiting at most `wait` for the first byte.
    fn pump_for(&mut self, wait: Duration) -> Result<(), BusError> {
        use serialport::SerialPort;
        self.flush_tx()?;
        let _ = self.master.set_timeout(wait);
        let n = read_some(&mut self.master, &mut self.buf)?;
        let mut replies: Vec<&'static [u8]> = Vec::new();
        let mut frames = Vec::new();
        let mut open = self.open;
        let (stats, warn, link) = (&mut self.stats, &mut self.warn, &self.link);
        self.split.feed(&self.buf[..n], |c| match c {
            Chunk::Line(l) => match slcan::parse_line(&l) {
                Ok(Line::Frame(f)) => {
                    if open {
                        stats.frames_in += 1;
                        frames.push(f);
                        replies.push(if f.extended { b"Z\r" } else { b"z\r" });
                    } else {
                        stats.dropped += 1;
                        replies.push(&[slcan::ERROR]);
                    }
                }
                Ok(Line::Open) | Ok(Line::ListenOnly) => {
                    open = true;
                    replies.push(b"\r");
                }
                Ok(Line::Close) => {
                    open = false;
                    replies.push(b"\r");
                }
                Ok(Line::Version) => replies.push(b"V1013\r"),
                Ok(Line::Serial) => replies.push(b"NHIL1\r"),
                Ok(Line::Status) => replies.push(b"F00\r"),
                Ok(Line::Ok) => {}
                Ok(_) => replies.push(b"\r"),
                Err(e) => {
                    stats.malformed += 1;
                    warn.warn(&format!("slcan-pty:{}", link.display()), &e.to_string());
                    replies.push(&[slcan::ERROR]);
                }
            },
            Chunk::Bell => {}
            Chunk::TooLong => {
                stats.malformed += 1;
                warn.warn(
                    &format!("slcan-pty:{}", link.display()),
                    "line too long, skipped",
                );
                replies.push(&[slcan::ERROR]);
            }
        });
        self.open = open;
        for f in frames {
            push_rx(&mut self.queue, &mut self.stats, f);
        }
        for r in replies {
            self.reply(r)?;
        }
        Ok(())
    }
}

impl Bus for SlcanPty {
    fn send(&mut self, f: &CanFrame) -> Result<(), BusError> {
        if !self.open {
            // No host has opened the channel: a real adapter would not transmit either.
            self.pump()?;
            if !self.open {
                self.stats.dropped += 1;
                return Ok(());
            }
        }
        let line = slcan::frame_line(f);
        self.reply(line.as_bytes())?;
        self.stats.frames_out += 1;
        Ok(())
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<CanFrame>, BusError> {
        let until = Instant::now() + timeout;
        loop {
            if let Some(f) = self.queue.pop_front() {
                return Ok(Some(f));
            }
            let left = until.saturating_duration_since(Instant::now());
            self.pump_for(left.min(Duration::from_millis(1)))?;
            if self.queue.is_empty() && Instant::now() >= until {
                return Ok(None);
            }
        }
    }

    fn stats(&self) -> BusStats {
        self.stats
    }

    fn describe(&self) -> String {
        format!("slcan-pty:{}", self.link.display())
    }

    fn ready(&mut self) -> Result<bool, BusError> {
        self.pump()?;
        Ok(self.open)
    }

    fn pending_tx(&self) -> usize {
        self.tx.waiting()
    }
}

impl Drop for SlcanPty {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.link);
    }
}

// ---------------------------------------------------------------------------------------------
// cannelloni over UDP

/// Whether `from` is the peer `remote` (the same port, and the same address, or any local
/// address when the peer was given as an unspecified one).
fn same_peer(from: std::net::SocketAddr, remote: std::net::SocketAddr) -> bool {
    from.port() == remote.port() && (from.ip() == remote.ip() || remote.ip().is_unspecified())
}

/// Waits until `fd` is readable or `timeout` has passed, to the nanosecond (`ppoll`): a socket's
/// SO_RCVTIMEO rounds up to the scheduler tick (4 ms here), which kept a bridge waiting for an
/// ECU answer from seeing the plant's next state in time, and answered most steps a step late.
#[allow(unsafe_code)]
fn wait_readable(fd: std::os::fd::RawFd, timeout: Duration) -> bool {
    let mut p = libc::pollfd {
        fd,
        events: libc::POLLIN,
        revents: 0,
    };
    let ts = libc::timespec {
        tv_sec: timeout.as_secs().min(i64::MAX as u64) as libc::time_t,
        tv_nsec: timeout.subsec_nanos() as libc::c_long,
    };
    // SAFETY: one valid pollfd and a valid timespec, both on this stack; no signal mask.
    unsafe { libc::ppoll(&mut p, 1, &ts, std::ptr::null()) > 0 }
}

/// cannelloni's UDP format to a peer.
pub struct UdpBus {
    sock: UdpSocket,
    remote: std::net::SocketAddr,
    seq: u8,
    queue: std::collections::VecDeque<CanFrame>,
    stats: BusStats,
    warn: RateLimited,
    out: Vec<u8>,
    buf: Box<[u8; 2048]>,
    last_seq: Option<u8>,
    /// Take packets from any address, not only `remote`'s.
    pub accept_any: bool,
}

impl UdpBus {
    /// Binds `bind` and sends to `remote` (both `HOST:PORT`).
    pub fn open(remote: &str, bind: &str) -> Result<UdpBus, BusError> {
        use std::net::ToSocketAddrs;
        let remote_addr = remote
            .to_socket_addrs()
            .ok()
            .and_then(|mut a| a.next())
            .ok_or_else(|| BusError::Open(format!("udp://{remote}: not HOST:PORT")))?;
        let sock = UdpSocket::bind(bind)
            .map_err(|e| BusError::Open(format!("udp://{remote}: binding {bind}: {e}")))?;
        // Reads never block in the socket: waits are `wait_readable`'s.
        sock.set_nonblocking(true)
            .map_err(|e| BusError::Open(format!("udp://{remote}: {e}")))?;
        Ok(UdpBus {
            sock,
            remote: remote_addr,
            seq: 0,
            queue: Default::default(),
            stats: BusStats::default(),
            warn: RateLimited::default(),
            out: Vec::with_capacity(64),
            buf: Box::new([0; 2048]),
            last_seq: None,
            accept_any: false,
        })
    }

    /// The bound local address.
    pub fn local_addr(&self) -> Option<std::net::SocketAddr> {
        self.sock.local_addr().ok()
    }
}

impl Bus for UdpBus {
    fn send(&mut self, f: &CanFrame) -> Result<(), BusError> {
        self.out.clear();
        cannelloni::encode(self.seq, std::slice::from_ref(f), &mut self.out);
        self.seq = self.seq.wrapping_add(1);
        match self.sock.send_to(&self.out, self.remote) {
            Ok(_) => self.stats.frames_out += 1,
            // The socket's buffer is full, or the peer is gone (an ICMP refusal): a lost packet,
            // as on the wire, counted; the next one is tried.
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock
                        | std::io::ErrorKind::ConnectionRefused
                        | std::io::ErrorKind::Interrupted
                ) || e.raw_os_error() == Some(libc::ENOBUFS) =>
            {
                self.stats.tx_dropped += 1;
                self.warn
                    .warn(&format!("udp://{}", self.remote), &format!("not sent: {e}"));
            }
            Err(e) => return Err(BusError::Io(format!("udp://{}: {e}", self.remote))),
        }
        Ok(())
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<CanFrame>, BusError> {
        if let Some(f) = self.queue.pop_front() {
            return Ok(Some(f));
        }
        if !timeout.is_zero() {
            use std::os::fd::AsRawFd;
            wait_readable(self.sock.as_raw_fd(), timeout);
        }
        match self.sock.recv_from(&mut self.buf[..]) {
            Ok((_, from)) if !self.accept_any && !same_peer(from, self.remote) => {
                self.stats.foreign_packets += 1;
                self.warn.warn(
                    &format!("udp://{}", self.remote),
                    &format!("packet from {from} ignored (not the peer; ?accept=any takes any)"),
                );
                Ok(None)
            }
            Ok((n, _)) => match cannelloni::decode_packet(&self.buf[..n]) {
                Ok(pk) => {
                    // Sequence numbers wrap at 256: ahead by less than half is new (the gap
                    // lost), behind is a packet that came late.
                    let seq = pk.seq;
                    match self.last_seq.map(|prev| seq.wrapping_sub(prev)) {
                        None => self.last_seq = Some(seq),
                        Some(0) => {}
                        Some(d) if d < 128 => {
                            self.stats.packets_lost += u64::from(d - 1);
                            self.last_seq = Some(seq);
                        }
                        Some(_) => {
                            self.stats.packets_reordered += 1;
                            // It counted as lost when the later one came.
                            self.stats.packets_lost = self.stats.packets_lost.saturating_sub(1);
                        }
                    }
                    if let Some(e) = &pk.problem {
                        self.stats.malformed += pk.bad_frames.max(1) as u64;
                        self.warn.warn(
                            &format!("udp://{}", self.remote),
                            &format!(
                                "packet {seq}: {e} (its {} good frames kept)",
                                pk.frames.len()
                            ),
                        );
                    }
                    for f in pk.frames {
                        if f.error {
                            self.stats.error_frames += 1;
                            self.stats.bus_off += f.is_bus_off() as u64;
                        }
                        self.stats.frames_in += 1;
                        push_rx(&mut self.queue, &mut self.stats, f);
                    }
                    Ok(self.queue.pop_front())
                }
                Err(e) => {
                    self.stats.malformed += 1;
                    self.warn
                        .warn(&format!("udp://{}", self.remote), &e.to_string());
                    Ok(None)
                }
            },
            Err(e) if not_now(&e) => Ok(None),
            Err(e) => Err(BusError::Io(format!("udp://{}: {e}", self.remote))),
        }
    }

    fn stats(&self) -> BusStats {
        self.stats
    }

    fn describe(&self) -> String {
        format!("udp://{}", self.remote)
    }
}

// ---------------------------------------------------------------------------------------------
// candump logs

/// Replays a candump log at its recorded timing: the first frame at once, each next one when its
/// timestamp's offset from the first has elapsed.
pub struct LogReplay {
    lines: std::io::Lines<std::io::BufReader<std::fs::File>>,
    file: String,
    line_no: u64,
    t0: Option<(u64, Instant)>,
    next: Option<(u64, CanFrame)>,
    done: bool,
    stats: BusStats,
    warn: RateLimited,
    asc: Option<crate::asc::AscReader>,
    /// A BLF log, read whole at open (its containers are compressed, not line by line).
    blf: Option<std::collections::VecDeque<(u64, CanFrame)>>,
}

impl LogReplay {
    /// Opens `file`.
    pub fn open(file: &str) -> Result<LogReplay, BusError> {
        let f =
            std::fs::File::open(file).map_err(|e| BusError::Open(format!("log:{file}: {e}")))?;
        Ok(LogReplay {
            lines: std::io::BufReader::new(f).lines(),
            file: file.to_string(),
            line_no: 0,
            t0: None,
            next: None,
            done: false,
            stats: BusStats::default(),
            warn: RateLimited::default(),
            asc: (LogFormat::of(file) == LogFormat::Asc).then(crate::asc::AscReader::default),
            blf: match LogFormat::of(file) {
                LogFormat::Blf => Some(read_blf(file)?.0.into()),
                _ => None,
            },
        })
    }

    /// Whether the whole log has been replayed.
    pub fn finished(&self) -> bool {
        self.done && self.next.is_none()
    }

    fn fill(&mut self) -> Result<(), BusError> {
        if let Some(q) = self.blf.as_mut() {
            if self.next.is_none() {
                self.next = q.pop_front();
                self.done = self.next.is_none();
            }
            return Ok(());
        }
        while self.next.is_none() && !self.done {
            match self.lines.next() {
                None => self.done = true,
                Some(Err(e)) => return Err(BusError::Io(format!("log:{}: {e}", self.file))),
                Some(Ok(l)) => {
                    self.line_no += 1;
                    let got = match self.asc.as_mut() {
                        Some(r) => match r.line(&l) {
                            Ok(crate::asc::Event::Frame { t_s, frame, .. }) => {
                                Ok(((t_s * 1e6).round() as u64, frame))
                            }
                            Ok(_) => continue,
                            Err(e) => Err(e.to_string()),
                        },
                        // Blank lines and `#` comments, as canplayer reads them.
                        None if candump::is_comment(&l) => continue,
                        None => candump::parse_line(&l)
                            .map(|p| (p.t_us, p.frame))
                            .map_err(|e| e.to_string()),
                    };
                    match got {
                        Ok(x) => self.next = Some(x),
                        Err(e) => {
                            self.stats.malformed += 1;
                            self.warn.warn(
                                &format!("log:{}", self.file),
                                &format!("line {}: {e}", self.line_no),
                            );
                        }
                    }
                }
            }
        }
        Ok(())
    }
}

impl Bus for LogReplay {
    fn send(&mut self, _f: &CanFrame) -> Result<(), BusError> {
        Err(BusError::ReadOnly(format!("log:{}", self.file)))
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<CanFrame>, BusError> {
        self.fill()?;
        let Some((t, f)) = self.next else {
            if !timeout.is_zero() {
                std::thread::sleep(timeout.min(Duration::from_millis(10)));
            }
            return Ok(None);
        };
        let (t_first, start) = *self.t0.get_or_insert((t, Instant::now()));
        let due = start + Duration::from_micros(t.saturating_sub(t_first));
        let now = Instant::now();
        if due > now {
            if due - now > timeout {
                std::thread::sleep(timeout);
                return Ok(None);
            }
            std::thread::sleep(due - now);
        }
        self.next = None;
        if f.error {
            self.stats.error_frames += 1;
            self.stats.bus_off += f.is_bus_off() as u64;
        }
        self.stats.frames_in += 1;
        Ok(Some(f))
    }

    fn stats(&self) -> BusStats {
        self.stats
    }

    fn describe(&self) -> String {
        format!("log:{}", self.file)
    }

    fn finished(&self) -> bool {
        LogReplay::finished(self)
    }
}

/// A log file's format, by its name: `.asc` Vector ASC, `.blf` Vector BLF, anything else
/// candump.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LogFormat {
    /// `(seconds.micros) IFACE ID#DATA` per line (can-utils).
    Candump,
    /// Vector ASC ([`crate::asc`]).
    Asc,
    /// Vector BLF ([`crate::blf`]).
    Blf,
}

impl LogFormat {
    /// The format of `file`, by extension.
    pub fn of(file: &str) -> LogFormat {
        let f = file.to_ascii_lowercase();
        if f.ends_with(".asc") {
            LogFormat::Asc
        } else if f.ends_with(".blf") {
            LogFormat::Blf
        } else {
            LogFormat::Candump
        }
    }
}

/// The frames of a BLF file, µs since the epoch.
fn read_blf(file: &str) -> Result<(Vec<(u64, CanFrame)>, u64), BusError> {
    let bytes = std::fs::read(file).map_err(|e| BusError::Open(format!("{file}: {e}")))?;
    let log = crate::blf::read(&bytes).map_err(|e| BusError::Open(format!("{file}: {e}")))?;
    let frames = log
        .frames
        .iter()
        .map(|(t_ns, _, f)| (log.start_us + t_ns / 1000, *f))
        .collect();
    Ok((frames, log.skipped))
}

/// Records frames to a log: candump, or ASC for a `.asc` file (its header at the first frame,
/// its footer at [`LogWriter::flush`]... the last flush: the file is complete at every flush).
pub struct LogWriter {
    out: std::io::BufWriter<std::fs::File>,
    /// BLF: the writer of the objects (over its own handle of the file).
    blf: Option<crate::blf::BlfWriter<std::io::BufWriter<std::fs::File>>>,
    iface: String,
    format: LogFormat,
    /// ASC: the first frame's wall-clock time, µs (the measurement's start).
    start_us: Option<u64>,
    /// ASC: bytes of the footer last written (rewound before the next frame).
    footer_at: Option<u64>,
}

impl LogWriter {
    /// Creates `file`; candump lines name the interface `iface`.
    pub fn create(file: &str, iface: &str) -> Result<LogWriter, BusError> {
        let f = std::fs::File::create(file).map_err(|e| BusError::Open(format!("{file}: {e}")))?;
        let blf = match LogFormat::of(file) {
            LogFormat::Blf => {
                let now = std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .map_or(0, |d| d.as_micros() as u64);
                let g = f
                    .try_clone()
                    .map_err(|e| BusError::Open(format!("{file}: {e}")))?;
                Some(crate::blf::BlfWriter::new(std::io::BufWriter::new(g), now))
            }
            _ => None,
        };
        Ok(LogWriter {
            blf,
            out: std::io::BufWriter::new(f),
            iface: iface.to_string(),
            format: LogFormat::of(file),
            start_us: None,
            footer_at: None,
        })
    }

    /// Writes one frame with the wall-clock time now.
    pub fn write(&mut self, f: &CanFrame) -> Result<(), BusError> {
        let t_us = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_micros() as u64)
            .unwrap_or(0);
        self.write_at(t_us, f)
    }

    /// Writes one frame at `t_us` (µs since the epoch).
    pub fn write_at(&mut self, t_us: u64, f: &CanFrame) -> Result<(), BusError> {
        let io = |e: std::io::Error| BusError::Io(e.to_string());
        match self.format {
            LogFormat::Blf => match self.blf.as_mut() {
                Some(w) => w.write(t_us, 1, f).map_err(io),
                None => Ok(()),
            },
            LogFormat::Candump => {
                writeln!(self.out, "{}", candump::format_line(t_us, &self.iface, f)).map_err(io)
            }
            LogFormat::Asc => {
                self.rewind_footer()?;
                let start = *self.start_us.get_or_insert_with(|| {
                    let _ = self
                        .out
                        .write_all(crate::asc::header(t_us / 1_000_000).as_bytes());
                    t_us
                });
                let t_s = t_us.saturating_sub(start) as f64 / 1e6;
                writeln!(self.out, "{}", crate::asc::format_frame(t_s, 1, f, false)).map_err(io)
            }
        }
    }

    fn rewind_footer(&mut self) -> Result<(), BusError> {
        use std::io::Seek;
        if let Some(at) = self.footer_at.take() {
            let io = |e: std::io::Error| BusError::Io(e.to_string());
            self.out.flush().map_err(io)?;
            let f = self.out.get_mut();
            f.set_len(at).map_err(io)?;
            f.seek(std::io::SeekFrom::Start(at)).map_err(io)?;
        }
        Ok(())
    }

    /// Flushes to disk (an ASC log gets its footer, a BLF log its header's counts, so the file
    /// is complete as it stands).
    pub fn flush(&mut self) -> Result<(), BusError> {
        use std::io::Seek;
        let io = |e: std::io::Error| BusError::Io(e.to_string());
        if let Some(w) = self.blf.as_mut() {
            w.flush().map_err(io)?;
            let header = w.final_header();
            let f = w.get_mut().get_mut();
            let end = f.stream_position().map_err(io)?;
            f.seek(std::io::SeekFrom::Start(0)).map_err(io)?;
            f.write_all(&header).map_err(io)?;
            f.seek(std::io::SeekFrom::Start(end)).map_err(io)?;
            return f.sync_data().map_err(io);
        }
        if self.format == LogFormat::Asc && self.footer_at.is_none() {
            if self.start_us.is_none() {
                let now = std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .map_or(0, |d| d.as_secs());
                self.out
                    .write_all(crate::asc::header(now).as_bytes())
                    .map_err(io)?;
                self.start_us = Some(now * 1_000_000);
            }
            self.out.flush().map_err(io)?;
            let at = self.out.get_mut().stream_position().map_err(io)?;
            self.out
                .write_all(crate::asc::FOOTER.as_bytes())
                .map_err(io)?;
            self.footer_at = Some(at);
        }
        self.out.flush().map_err(io)
    }
}

/// Every frame of a log file (candump or ASC, by extension), with its time in µs (ASC: from
/// the measurement's start) and the number of lines skipped as malformed; comments, headers and
/// events are not frames.
pub fn read_log(file: &str) -> Result<(Vec<(u64, CanFrame)>, u64), BusError> {
    if LogFormat::of(file) == LogFormat::Blf {
        return read_blf(file);
    }
    let text = std::fs::read_to_string(file).map_err(|e| BusError::Open(format!("{file}: {e}")))?;
    let mut frames = Vec::new();
    let mut bad = 0u64;
    let mut warn = RateLimited::default();
    let mut asc = crate::asc::AscReader::default();
    let format = LogFormat::of(file);
    for (n, l) in text.lines().enumerate() {
        let got = match format {
            // Read whole above (a binary file has no lines).
            LogFormat::Blf => continue,
            LogFormat::Candump if candump::is_comment(l) => continue,
            LogFormat::Candump => candump::parse_line(l)
                .map(|p| Some((p.t_us, p.frame)))
                .map_err(|e| e.to_string()),
            LogFormat::Asc => asc
                .line(l)
                .map(|e| match e {
                    crate::asc::Event::Frame { t_s, frame, .. } => {
                        Some(((t_s * 1e6).round() as u64, frame))
                    }
                    _ => None,
                })
                .map_err(|e| e.to_string()),
        };
        match got {
            Ok(Some(x)) => frames.push(x),
            Ok(None) => {}
            Err(e) => {
                bad += 1;
                warn.warn(file, &format!("line {}: {e}", n + 1));
            }
        }
    }
    Ok((frames, bad))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn socketcan_on_a_kernel_without_can_says_what_to_use() {
        match open("socketcan:can0") {
            Ok(_) => {} // a host with CAN and a can0: nothing to check here
            Err(e) => {
                let m = e.to_string();
                assert!(m.starts_with("socketcan:can0: "), "{m}");
                if !std::path::Path::new("/proc/net/can").exists() {
                    assert!(
                        m.contains("no SocketCAN support") && m.contains("slcan"),
                        "{m}"
                    );
                }
            }
        }
    }

    #[test]
    fn unknown_specs_list_the_choices() {
        let e = open("can0").err().unwrap().to_string();
        assert!(
            e.contains("socketcan:IFACE") && e.contains("log:FILE"),
            "{e}"
        );
        assert!(open("slcan:/dev/null@fast").is_err());
        let e = open("slcan:/dev/null@123456").err().unwrap().to_string();
        assert!(e.contains("bitrate 123456"), "{e}");
        assert!(open("udp://nohost").is_err());
    }

    #[test]
    fn udp_peers_exchange_frames() {
        let mut a = UdpBus::open("127.0.0.1:1", "127.0.0.1:0").unwrap();
        let b_addr = {
            let b = UdpBus::open("127.0.0.1:1", "127.0.0.1:0").unwrap();
            b.local_addr().unwrap()
        };
        // Re-bind b on the same port, pointing at a.
        let mut b =
            UdpBus::open(&a.local_addr().unwrap().to_string(), &b_addr.to_string()).unwrap();
        a.remote = b_addr;
        let f = CanFrame::new(0x321, false, &[1, 2, 3]).unwrap();
        a.send(&f).unwrap();
        assert_eq!(b.recv(Duration::from_secs(2)).unwrap(), Some(f));
        b.send(&f).unwrap();
        assert_eq!(a.recv(Duration::from_secs(2)).unwrap(), Some(f));
        // A stranger's packet is ignored, the peer's garbage counted: neither is fatal.
        std::net::UdpSocket::bind("127.0.0.1:0")
            .unwrap()
            .send_to(b"junk", b_addr)
            .unwrap();
        assert_eq!(b.recv(Duration::from_secs(2)).unwrap(), None);
        assert_eq!((b.stats().foreign_packets, b.stats().malformed), (1, 0));
        a.sock.send_to(b"junk", b_addr).unwrap();
        assert_eq!(b.recv(Duration::from_secs(2)).unwrap(), None);
        assert_eq!(b.stats().malformed, 1);
        // Sequence numbers: a gap is lost packets, one behind is a reordered one (not lost).
        for seq in [10u8, 11, 13, 12, 14] {
            let mut p = Vec::new();
            crate::cannelloni::encode(seq, &[f], &mut p);
            a.sock.send_to(&p, b_addr).unwrap();
        }
        for _ in 0..5 {
            assert_eq!(b.recv(Duration::from_secs(2)).unwrap(), Some(f));
        }
        let st = b.stats();
        // a's first packet was 0: 0 → 10 lost 9; 13 after 11 lost one more, which 12 brings
        // back as reordered.
        assert_eq!((st.packets_lost, st.packets_reordered), (9, 1), "{st:?}");
        let lost_before = st.packets_lost;
        for seq in [15u8, 16] {
            let mut p = Vec::new();
            crate::cannelloni::encode(seq, &[f], &mut p);
            a.sock.send_to(&p, b_addr).unwrap();
            b.recv(Duration::from_secs(2)).unwrap();
        }
        assert_eq!(b.stats().packets_lost, lost_before, "no gap, no loss");
    }

    #[test]
    fn log_replay_skips_bad_lines_and_keeps_order() {
        let p = std::env::temp_dir().join(format!("replay-{}.log", std::process::id()));
        std::fs::write(
            &p,
            "# a comment, as canplayer skips\n(100.000000) can0 100#01\nnot a line\n(100.002000) can0 101#02\n(100.004000) can0 20000040#0000000000000000\n",
        )
        .unwrap();
        let mut r = LogReplay::open(p.to_str().unwrap()).unwrap();
        let start = Instant::now();
        let mut got = Vec::new();
        while let Some(f) = r.recv(Duration::from_secs(1)).unwrap() {
            got.push(f.id);
        }
        assert_eq!(got, vec![0x100, 0x101, 0x40]);
        assert!(
            start.elapsed() >= Duration::from_millis(4),
            "replayed at its timing"
        );
        let s = r.stats();
        assert_eq!((s.malformed, s.error_frames, s.bus_off), (1, 1, 1));
        assert!(r.send(&CanFrame::default()).is_err());
        let _ = std::fs::remove_file(p);
    }
}
