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
        let bind = param("bind").unwrap_or("0.0.0.0:0");
        return Ok(Box::new(UdpBus::open(addr, bind)?));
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

/// A SocketCAN interface.
pub struct SocketCanBus {
    sock: socketcan::CanSocket,
    iface: String,
    stats: BusStats,
}

impl SocketCanBus {
    /// Opens `iface`; on a kernel without CAN the error says so and what to use instead.
    pub fn open(iface: &str) -> Result<SocketCanBus, BusError> {
        use socketcan::Socket;
        match socketcan::CanSocket::open(iface) {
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
        use socketcan::{EmbeddedFrame, ExtendedId, Id, Socket, StandardId};
        let id: Id = if f.extended {
            ExtendedId::new(f.id).map(Id::Extended)
        } else {
            StandardId::new(f.id as u16).map(Id::Standard)
        }
        .ok_or_else(|| BusError::Io(format!("identifier {:#x} out of range", f.id)))?;
        let frame = if f.rtr {
            socketcan::CanFrame::new_remote(id, f.dlc as usize)
        } else {
            socketcan::CanFrame::new(id, f.payload())
        }
        .ok_or_else(|| BusError::Io("frame cannot be built".into()))?;
        self.sock
            .write_frame(&frame)
            .map_err(|e| BusError::Io(format!("socketcan:{}: {e}", self.iface)))?;
        self.stats.frames_out += 1;
        Ok(())
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<CanFrame>, BusError> {
        use socketcan::{EmbeddedFrame, Frame, Socket};
        let fr = match self
            .sock
            .read_frame_timeout(timeout.max(Duration::from_micros(1)))
        {
            Ok(fr) => fr,
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock
                        | std::io::ErrorKind::TimedOut
                        | std::io::ErrorKind::Interrupted
                ) =>
            {
                return Ok(None);
            }
            Err(e) => return Err(BusError::Io(format!("socketcan:{}: {e}", self.iface))),
        };
        let raw = fr.raw_id();
        let mut f = CanFrame {
            id: raw & 0x1FFF_FFFF,
            extended: fr.is_extended(),
            rtr: fr.is_remote_frame(),
            dlc: fr.dlc().min(8) as u8,
            ..Default::default()
        };
        if let socketcan::CanFrame::Error(_) = fr {
            f.error = true;
            f.extended = false;
            self.stats.error_frames += 1;
            if f.is_bus_off() {
                self.stats.bus_off += 1;
            }
        }
        let d = fr.data();
        f.data[..d.len().min(8)].copy_from_slice(&d[..d.len().min(8)]);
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
        Err(e)
            if matches!(
                e.kind(),
                std::io::ErrorKind::TimedOut
                    | std::io::ErrorKind::WouldBlock
                    | std::io::ErrorKind::Interrupted
            ) =>
        {
            Ok(0)
        }
        Err(e) => Err(BusError::Io(e.to_string())),
    }
}

/// The host of an SLCAN adapter on a serial port.
pub struct SlcanHost {
    port: Box<dyn serialport::SerialPort>,
    dev: String,
    split: LineSplitter,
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

impl Bus for SlcanHost {
    fn send(&mut self, f: &CanFrame) -> Result<(), BusError> {
        self.write(slcan::frame_line(f).as_bytes())?;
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
            let left = until.saturating_duration_since(Instant::now());
            let _ = self.port.set_timeout(left.min(Duration::from_millis(1)));
            let n = read_some(&mut *self.port, &mut self.buf)?;
            let (queue, stats, warn, dev) =
                (&mut self.queue, &mut self.stats, &mut self.warn, &self.dev);
            self.split.feed(&self.buf[..n], |c| match c {
                Chunk::Line(l) => match slcan::parse_line(&l) {
                    Ok(Line::Frame(f)) => {
                        stats.frames_in += 1;
                        queue.push_back(f);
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
}

/// A virtual SLCAN adapter on a pseudo-terminal: a host opens `LINK` (a symlink to the pty's
/// slave) and talks to the bench as to a USB adapter. Frames the host transmits are received
/// here; frames sent here reach the host once it has opened the channel (`O`).
pub struct SlcanPty {
    master: serialport::TTYPort,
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

    fn reply(&mut self, b: &[u8]) -> Result<(), BusError> {
        self.master
            .write_all(b)
            .map_err(|e| BusError::Io(format!("slcan-pty:{}: {e}", self.link.display())))
    }

    fn pump(&mut self) -> Result<(), BusError> {
        self.pump_for(Duration::ZERO)
    }

    /// Reads what the host sent, waiting at most `wait` for the first byte.
    fn pump_for(&mut self, wait: Duration) -> Result<(), BusError> {
        use serialport::SerialPort;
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
        self.queue.extend(frames);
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
}

impl Drop for SlcanPty {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.link);
    }
}

// ---------------------------------------------------------------------------------------------
// cannelloni over UDP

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
    /// Packets missing from the peer's sequence numbers.
    pub lost_packets: u64,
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
            lost_packets: 0,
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
        self.sock
            .send_to(&self.out, self.remote)
            .map_err(|e| BusError::Io(format!("udp://{}: {e}", self.remote)))?;
        self.stats.frames_out += 1;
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
            Ok((n, _)) => match cannelloni::decode(&self.buf[..n]) {
                Ok((seq, frames)) => {
                    if let Some(prev) = self.last_seq {
                        self.lost_packets += seq.wrapping_sub(prev).wrapping_sub(1) as u64;
                    }
                    self.last_seq = Some(seq);
                    for f in frames {
                        if f.error {
                            self.stats.error_frames += 1;
                            self.stats.bus_off += f.is_bus_off() as u64;
                        }
                        self.stats.frames_in += 1;
                        self.queue.push_back(f);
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
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock
                        | std::io::ErrorKind::TimedOut
                        | std::io::ErrorKind::Interrupted
                ) =>
            {
                Ok(None)
            }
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
        })
    }

    /// Whether the whole log has been replayed.
    pub fn finished(&self) -> bool {
        self.done && self.next.is_none()
    }

    fn fill(&mut self) -> Result<(), BusError> {
        while self.next.is_none() && !self.done {
            match self.lines.next() {
                None => self.done = true,
                Some(Err(e)) => return Err(BusError::Io(format!("log:{}: {e}", self.file))),
                Some(Ok(l)) => {
                    self.line_no += 1;
                    if l.trim().is_empty() {
                        continue;
                    }
                    match candump::parse_line(&l) {
                        Ok(p) => self.next = Some((p.t_us, p.frame)),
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

/// Records frames to a candump log (`(seconds.micros) IFACE ID#DATA` per line).
pub struct LogWriter {
    out: std::io::BufWriter<std::fs::File>,
    iface: String,
}

impl LogWriter {
    /// Creates `file`; lines name the interface `iface`.
    pub fn create(file: &str, iface: &str) -> Result<LogWriter, BusError> {
        let f = std::fs::File::create(file).map_err(|e| BusError::Open(format!("{file}: {e}")))?;
        Ok(LogWriter {
            out: std::io::BufWriter::new(f),
            iface: iface.to_string(),
        })
    }

    /// Writes one frame with the wall-clock time now.
    pub fn write(&mut self, f: &CanFrame) -> Result<(), BusError> {
        let t_us = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_micros() as u64)
            .unwrap_or(0);
        writeln!(self.out, "{}", candump::format_line(t_us, &self.iface, f))
            .map_err(|e| BusError::Io(e.to_string()))
    }

    /// Flushes to disk.
    pub fn flush(&mut self) -> Result<(), BusError> {
        self.out.flush().map_err(|e| BusError::Io(e.to_string()))
    }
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
        // Garbage is counted, not fatal.
        std::net::UdpSocket::bind("127.0.0.1:0")
            .unwrap()
            .send_to(b"junk", b_addr)
            .unwrap();
        assert_eq!(b.recv(Duration::from_secs(2)).unwrap(), None);
        assert_eq!(b.stats().malformed, 1);
    }

    #[test]
    fn log_replay_skips_bad_lines_and_keeps_order() {
        let p = std::env::temp_dir().join(format!("replay-{}.log", std::process::id()));
        std::fs::write(
            &p,
            "(100.000000) can0 100#01\nnot a line\n(100.002000) can0 101#02\n(100.004000) can0 20000040#0000000000000000\n",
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
