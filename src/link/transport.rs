//! Byte transports the link runs over, all plain `Read + Write`:
//! - a real serial port (`serialport` crate), opened exclusively, with errors
//!   that name the port (missing, busy, not a terminal);
//! - a pseudo-terminal pair, so the simulated device sits behind the same
//!   serial code path a real arm uses;
//! - an in-memory duplex pipe for fast tests;
//! - [`FaultyTransport`], a seeded fault-injection wrapper for any of them
//!   (corrupted bytes, dropped lines, delay, stall, disconnect).
//!
//! Reads follow the serial port's convention: when nothing arrives in time a
//! read fails with `TimedOut` or `WouldBlock`; callers treat both as "no data
//! yet".

use std::collections::VecDeque;
use std::io::{self, Read, Write};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Condvar, Mutex};
use std::time::Duration;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serialport::{SerialPort, TTYPort};

use super::clock::Clock;

/// Why a port could not be opened. Every variant names the port.
#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    #[error(
        "serial port {port}: no such device (is the arm's board plugged in, or `pickcell sim-device --link {port}` running?)"
    )]
    Missing { port: String },
    #[error("serial port {port}: in use by another program (close it, or stop the other pickcell)")]
    Busy { port: String },
    #[error("serial port {port}: not a terminal device")]
    NotATty { port: String },
    #[error("serial port {port}: permission denied (add yourself to the `dialout` group)")]
    Permission { port: String },
    #[error("serial port {port}: {reason}")]
    Open { port: String, reason: String },
    #[error("pseudo-terminal: {reason}")]
    Pty { reason: String },
}

/// Open a serial port exclusively (TIOCEXCL and an exclusive `flock`), 8N1
/// at `baud`, with reads that wait at most `read_timeout_ms`.
///
/// The port is opened once: every open of an Arduino Uno's port pulses DTR
/// and resets the board, so a second open (e.g. to ask whether it is a
/// terminal first) would reset it twice.
pub fn open_serial(port: &str, baud: u32, read_timeout_ms: u64) -> Result<TTYPort, TransportError> {
    use std::os::fd::{AsRawFd, FromRawFd, IntoRawFd};
    use std::os::unix::fs::OpenOptionsExt;
    let p = Path::new(port);
    let owned = || port.to_string();
    let open_err = |e: &dyn std::fmt::Display| TransportError::Open {
        port: owned(),
        reason: e.to_string(),
    };
    // stat, which does not open it
    match std::fs::metadata(p) {
        Err(e) if e.kind() == io::ErrorKind::NotFound => {
            return Err(TransportError::Missing { port: owned() });
        }
        Err(e) if e.kind() == io::ErrorKind::PermissionDenied => {
            return Err(TransportError::Permission { port: owned() });
        }
        Err(e) => return Err(open_err(&e)),
        Ok(m) => {
            use std::os::unix::fs::FileTypeExt;
            if !m.file_type().is_char_device() {
                return Err(TransportError::NotATty { port: owned() });
            }
        }
    }
    // the one open
    let file = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .custom_flags(libc::O_NONBLOCK | libc::O_NOCTTY)
        .open(p)
        .map_err(|e| match e.kind() {
            io::ErrorKind::NotFound => TransportError::Missing { port: owned() },
            io::ErrorKind::PermissionDenied => TransportError::Permission { port: owned() },
            _ if e.raw_os_error() == Some(libc::EBUSY) => TransportError::Busy { port: owned() },
            _ => open_err(&e),
        })?;
    let fd = file.as_raw_fd();
    // SAFETY: isatty, ioctl, flock, tcgetattr / tcsetattr and fcntl only
    // act on the descriptor `file` owns; termios is initialised by tcgetattr.
    unsafe {
        if libc::isatty(fd) != 1 {
            return Err(TransportError::NotATty { port: owned() });
        }
        // exclusive: further opens fail (EBUSY; root passes, the flock not)
        if libc::ioctl(fd, libc::TIOCEXCL) != 0 {
            return Err(open_err(&io::Error::last_os_error()));
        }
        if libc::flock(fd, libc::LOCK_EX | libc::LOCK_NB) != 0 {
            let e = io::Error::last_os_error();
            return Err(if e.raw_os_error() == Some(libc::EWOULDBLOCK) {
                TransportError::Busy { port: owned() }
            } else {
                open_err(&e)
            });
        }
        // raw, receiver on, modem lines ignored (as serialport's open does)
        let mut t = std::mem::MaybeUninit::<libc::termios>::uninit();
        if libc::tcgetattr(fd, t.as_mut_ptr()) != 0 {
            return Err(open_err(&io::Error::last_os_error()));
        }
        let mut t = t.assume_init();
        t.c_cflag |= libc::CREAD | libc::CLOCAL;
        libc::cfmakeraw(&mut t);
        if libc::tcsetattr(fd, libc::TCSANOW, &t) != 0 {
            return Err(open_err(&io::Error::last_os_error()));
        }
        // blocking from here on; reads wait through poll with the timeout
        if libc::fcntl(fd, libc::F_SETFL, 0) != 0 {
            return Err(open_err(&io::Error::last_os_error()));
        }
    }
    // SAFETY: the descriptor is open, a terminal, and handed over whole.
    let mut tty = unsafe { TTYPort::from_raw_fd(file.into_raw_fd()) };
    tty.set_baud_rate(baud).map_err(|e| open_err(&e))?;
    tty.set_data_bits(serialport::DataBits::Eight)
        .map_err(|e| open_err(&e))?;
    tty.set_parity(serialport::Parity::None)
        .map_err(|e| open_err(&e))?;
    tty.set_stop_bits(serialport::StopBits::One)
        .map_err(|e| open_err(&e))?;
    tty.set_flow_control(serialport::FlowControl::None)
        .map_err(|e| open_err(&e))?;
    tty.set_timeout(Duration::from_millis(read_timeout_ms.max(1)))
        .map_err(|e| open_err(&e))?;
    Ok(tty)
}

/// A pseudo-terminal pair: the device side (`master`), the side a host opens
/// by `path` with [`open_serial`], and an open handle on that side kept so
/// the master never sees a hang-up while no host is connected.
pub struct PtyPair {
    pub master: TTYPort,
    pub slave_keepalive: TTYPort,
    pub path: PathBuf,
}

/// Make a pseudo-terminal pair (`TTYPort::pair`).
pub fn pty_pair() -> Result<PtyPair, TransportError> {
    let (master, slave) = TTYPort::pair().map_err(|e| TransportError::Pty {
        reason: e.to_string(),
    })?;
    let path = slave
        .name()
        .map(PathBuf::from)
        .ok_or_else(|| TransportError::Pty {
            reason: "the slave side has no name".into(),
        })?;
    Ok(PtyPair {
        master,
        slave_keepalive: slave,
        path,
    })
}

// ------------------------------------------------------------ memory pipe

#[derive(Debug, Default)]
struct Channel {
    buf: Mutex<(VecDeque<u8>, bool)>,
    ready: Condvar,
}

/// One end of an in-memory duplex pipe. Reads wait up to the end's read
/// timeout (0 = not at all) and then fail with `WouldBlock`; once the other
/// end is dropped, reads of an empty pipe give `BrokenPipe`.
#[derive(Debug)]
pub struct PipeEnd {
    rx: Arc<Channel>,
    tx: Arc<Channel>,
    read_timeout: Duration,
}

/// An in-memory duplex pipe: what one end writes, the other reads.
pub fn pipe() -> (PipeEnd, PipeEnd) {
    let a = Arc::new(Channel::default());
    let b = Arc::new(Channel::default());
    (
        PipeEnd {
            rx: a.clone(),
            tx: b.clone(),
            read_timeout: Duration::ZERO,
        },
        PipeEnd {
            rx: b,
            tx: a,
            read_timeout: Duration::ZERO,
        },
    )
}

impl PipeEnd {
    pub fn set_read_timeout(&mut self, t: Duration) {
        self.read_timeout = t;
    }
}

impl Drop for PipeEnd {
    fn drop(&mut self) {
        if let Ok(mut g) = self.tx.buf.lock() {
            g.1 = true;
        }
        self.tx.ready.notify_all();
        if let Ok(mut g) = self.rx.buf.lock() {
            g.1 = true;
        }
    }
}

fn poisoned() -> io::Error {
    io::Error::other("pipe lock poisoned")
}

impl Read for PipeEnd {
    fn read(&mut self, out: &mut [u8]) -> io::Result<usize> {
        if out.is_empty() {
            return Ok(0);
        }
        let mut g = self.rx.buf.lock().map_err(|_| poisoned())?;
        if g.0.is_empty() && !g.1 && !self.read_timeout.is_zero() {
            g = self
                .rx
                .ready
                .wait_timeout(g, self.read_timeout)
                .map_err(|_| poisoned())?
                .0;
        }
        if g.0.is_empty() {
            return Err(if g.1 {
                io::Error::new(io::ErrorKind::BrokenPipe, "the other end is closed")
            } else {
                io::Error::new(io::ErrorKind::WouldBlock, "no data")
            });
        }
        let n = out.len().min(g.0.len());
        for (o, b) in out.iter_mut().zip(g.0.drain(..n)) {
            *o = b;
        }
        Ok(n)
    }
}

impl Write for PipeEnd {
    fn write(&mut self, data: &[u8]) -> io::Result<usize> {
        let mut g = self.tx.buf.lock().map_err(|_| poisoned())?;
        if g.1 {
            return Err(io::Error::new(
                io::ErrorKind::BrokenPipe,
                "the other end is closed",
            ));
        }
        g.0.extend(data);
        self.tx.ready.notify_all();
        Ok(data.len())
    }
    fn flush(&mut self) -> io::Result<()> {
        Ok(())
    }
}

// -------------------------------------------------------- fault injection

/// What a [`FaultyTransport`] does to the bytes through it. Faults apply in
/// both directions unless a field says otherwise.
#[derive(Debug, Clone, PartialEq)]
pub struct FaultConfig {
    /// probability that a byte is corrupted (one random bit flipped)
    pub corrupt_p: f64,
    /// probability that a whole line (up to and including its `\n`) is dropped
    pub drop_line_q: f64,
    /// bytes from the inner transport are held this long before delivery (ms)
    pub delay_ms: u64,
    /// from `.0` ms (transport clock) for `.1` ms nothing is delivered either way
    pub stall: Option<(u64, u64)>,
    /// after this many bytes in total (both ways) the link is cut for good
    pub disconnect_after_bytes: Option<u64>,
    /// never corrupt a byte into the e-stop byte 0x18 (a real line can do
    /// that, and the device then stops; tests of delivery turn this on)
    pub spare_estop: bool,
    pub seed: u64,
}

impl Default for FaultConfig {
    fn default() -> Self {
        FaultConfig {
            corrupt_p: 0.0,
            drop_line_q: 0.0,
            delay_ms: 0,
            stall: None,
            disconnect_after_bytes: None,
            spare_estop: true,
            seed: 0,
        }
    }
}

/// What a [`FaultyTransport`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FaultStats {
    pub bytes: u64,
    pub corrupted: u64,
    pub dropped_lines: u64,
    pub disconnected: bool,
}

/// Wraps any transport and damages what goes through it, reproducibly from
/// a seed. Time (for delay and stall) comes from the given clock.
pub struct FaultyTransport<T> {
    inner: T,
    cfg: FaultConfig,
    clock: Arc<dyn Clock>,
    rng: ChaCha8Rng,
    tx_line: Vec<u8>,
    rx_line: Vec<u8>,
    /// bytes read from inner, damaged, with their delivery time
    rx_ready: VecDeque<(u64, u8)>,
    tx_held: Vec<u8>,
    stats: FaultStats,
}

impl<T: Read + Write> FaultyTransport<T> {
    pub fn new(inner: T, cfg: FaultConfig, clock: Arc<dyn Clock>) -> Self {
        let rng = ChaCha8Rng::seed_from_u64(cfg.seed);
        FaultyTransport {
            inner,
            cfg,
            clock,
            rng,
            tx_line: Vec::new(),
            rx_line: Vec::new(),
            rx_ready: VecDeque::new(),
            tx_held: Vec::new(),
            stats: FaultStats::default(),
        }
    }

    pub fn stats(&self) -> FaultStats {
        self.stats
    }

    pub fn inner(&self) -> &T {
        &self.inner
    }

    pub fn inner_mut(&mut self) -> &mut T {
        &mut self.inner
    }

    fn stalled(&self) -> bool {
        match self.cfg.stall {
            Some((from, len)) => {
                let now = self.clock.now_ms();
                now >= from && now < from.saturating_add(len)
            }
            None => false,
        }
    }

    fn cut(&mut self) -> bool {
        if let Some(n) = self.cfg.disconnect_after_bytes
            && self.stats.bytes >= n
        {
            self.stats.disconnected = true;
        }
        self.stats.disconnected
    }

    fn broken() -> io::Error {
        io::Error::new(io::ErrorKind::BrokenPipe, "link cut (fault injection)")
    }

    fn damage(&mut self, b: u8) -> u8 {
        if self.cfg.corrupt_p > 0.0 && self.rng.gen_bool(self.cfg.corrupt_p.clamp(0.0, 1.0)) {
            loop {
                let d = b ^ (1u8 << self.rng.gen_range(0..8));
                if !(self.cfg.spare_estop && d == 0x18) {
                    self.stats.corrupted += 1;
                    return d;
                }
            }
        }
        b
    }

    fn drop_line(&mut self) -> bool {
        let q = self.cfg.drop_line_q.clamp(0.0, 1.0);
        let drop = q > 0.0 && self.rng.gen_bool(q);
        if drop {
            self.stats.dropped_lines += 1;
        }
        drop
    }

    fn flush_held(&mut self) -> io::Result<()> {
        if !self.tx_held.is_empty() && !self.stalled() {
            let held = std::mem::take(&mut self.tx_held);
            self.inner.write_all(&held)?;
        }
        Ok(())
    }

    fn pull_inner(&mut self) -> io::Result<()> {
        let mut buf = [0u8; 256];
        match self.inner.read(&mut buf) {
            Ok(n) => {
                let now = self.clock.now_ms();
                for &b in &buf[..n] {
                    self.stats.bytes += 1;
                    let d = self.damage(b);
                    self.rx_line.push(d);
                    if d == b'\n' {
                        let line = std::mem::take(&mut self.rx_line);
                        if !self.drop_line() {
                            for x in line {
                                self.rx_ready.push_back((now + self.cfg.delay_ms, x));
                            }
                        }
                    }
                }
                Ok(())
            }
            Err(e)
                if matches!(
                    e.kind(),
                    io::ErrorKind::WouldBlock
                        | io::ErrorKind::TimedOut
                        | io::ErrorKind::Interrupted
                ) =>
            {
                Ok(())
            }
            Err(e) => Err(e),
        }
    }
}

impl<T: Read + Write> Read for FaultyTransport<T> {
    fn read(&mut self, out: &mut [u8]) -> io::Result<usize> {
        if self.cut() {
            return Err(Self::broken());
        }
        self.flush_held()?;
        if !self.stalled() {
            self.pull_inner()?;
        }
        if self.cut() {
            return Err(Self::broken());
        }
        let now = self.clock.now_ms();
        let mut n = 0;
        if !self.stalled() {
            while n < out.len() {
                match self.rx_ready.front() {
                    Some(&(t, b)) if t <= now => {
                        out[n] = b;
                        n += 1;
                        self.rx_ready.pop_front();
                    }
                    _ => break,
                }
            }
        }
        if n == 0 {
            Err(io::Error::new(io::ErrorKind::WouldBlock, "no data"))
        } else {
            Ok(n)
        }
    }
}

impl<T: Read + Write> Write for FaultyTransport<T> {
    fn write(&mut self, data: &[u8]) -> io::Result<usize> {
        if self.cut() {
            return Err(Self::broken());
        }
        for &b in data {
            self.stats.bytes += 1;
            if self.cut() {
                return Err(Self::broken());
            }
            let d = self.damage(b);
            if b == 0x18 {
                // the real-time byte is not part of a line: it goes at once
                self.tx_held.push(d);
                continue;
            }
            self.tx_line.push(d);
            if d == b'\n' {
                let line = std::mem::take(&mut self.tx_line);
                if !self.drop_line() {
                    self.tx_held.extend(line);
                }
            }
        }
        self.flush_held()?;
        Ok(data.len())
    }
    fn flush(&mut self) -> io::Result<()> {
        self.flush_held()?;
        self.inner.flush()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::clock::VirtualClock;

    #[test]
    fn pipe_carries_bytes_both_ways_and_reports_a_closed_end() {
        let (mut a, mut b) = pipe();
        a.write_all(b"hello\n").unwrap();
        let mut buf = [0u8; 16];
        let n = b.read(&mut buf).unwrap();
        assert_eq!(&buf[..n], b"hello\n");
        assert_eq!(
            b.read(&mut buf).unwrap_err().kind(),
            io::ErrorKind::WouldBlock
        );
        b.write_all(b"x").unwrap();
        drop(b);
        assert_eq!(a.read(&mut buf).unwrap(), 1);
        assert_eq!(
            a.read(&mut buf).unwrap_err().kind(),
            io::ErrorKind::BrokenPipe
        );
        assert_eq!(a.write(b"y").unwrap_err().kind(), io::ErrorKind::BrokenPipe);
    }

    fn read_all<T: Read>(t: &mut T) -> Vec<u8> {
        let mut out = Vec::new();
        let mut buf = [0u8; 64];
        while let Ok(n) = t.read(&mut buf) {
            out.extend_from_slice(&buf[..n]);
        }
        out
    }

    #[test]
    fn faulty_transport_drops_and_corrupts_reproducibly() {
        let run = |seed| {
            let clock = Arc::new(VirtualClock::new());
            let (a, mut b) = pipe();
            let cfg = FaultConfig {
                corrupt_p: 0.05,
                drop_line_q: 0.2,
                seed,
                ..FaultConfig::default()
            };
            let mut f = FaultyTransport::new(a, cfg, clock);
            for i in 0..200 {
                f.write_all(format!("line {i}\n").as_bytes()).unwrap();
            }
            (read_all(&mut b), f.stats())
        };
        let (out1, s1) = run(7);
        let (out2, s2) = run(7);
        let (out3, _) = run(8);
        assert_eq!(out1, out2);
        assert_eq!(s1, s2);
        assert_ne!(out1, out3);
        assert!(s1.dropped_lines > 10 && s1.dropped_lines < 80, "{s1:?}");
        assert!(s1.corrupted > 20, "{s1:?}");
        assert!(!out1.contains(&0x18));
    }

    #[test]
    fn delay_stall_and_disconnect() {
        let clock = Arc::new(VirtualClock::new());
        let (a, mut b) = pipe();
        let cfg = FaultConfig {
            delay_ms: 30,
            stall: Some((100, 50)),
            disconnect_after_bytes: Some(12),
            ..FaultConfig::default()
        };
        let mut f = FaultyTransport::new(a, cfg, clock.clone());
        b.write_all(b"abc\n").unwrap();
        let mut buf = [0u8; 16];
        assert!(f.read(&mut buf).is_err(), "delivered before the delay");
        clock.advance(30);
        assert_eq!(f.read(&mut buf).unwrap(), 4);
        clock.advance(70); // t = 100: stalled
        f.write_all(b"xy\n").unwrap();
        assert!(b.read(&mut buf).is_err(), "delivered during the stall");
        clock.advance(50);
        assert!(f.read(&mut buf).is_err());
        assert_eq!(b.read(&mut buf).unwrap(), 3);
        // 7 bytes so far; 5 more cut the link
        assert!(f.write_all(b"12345678\n").is_err());
        assert!(f.stats().disconnected);
        assert_eq!(
            f.read(&mut buf).unwrap_err().kind(),
            io::ErrorKind::BrokenPipe
        );
    }

    #[test]
    fn open_serial_names_the_port_in_every_error() {
        let e = open_serial("/nonexistent/ttyFOO", 115200, 5).unwrap_err();
        assert!(matches!(e, TransportError::Missing { .. }), "{e}");
        assert!(e.to_string().contains("/nonexistent/ttyFOO"));
        let dir = std::env::temp_dir();
        let e = open_serial(dir.to_str().unwrap(), 115200, 5).unwrap_err();
        assert!(matches!(e, TransportError::NotATty { .. }), "{e}");
        let e = open_serial("/dev/null", 115200, 5).unwrap_err();
        assert!(matches!(e, TransportError::NotATty { .. }), "{e}");
        assert!(e.to_string().contains("/dev/null"));
    }

    /// Opens of `path` while `f` runs, counted with inotify. Closes are
    /// watched too: inotify merges an event into an identical one still
    /// unread, so two opens in a row would read as one.
    fn opens_during<R>(path: &Path, f: impl FnOnce() -> R) -> (usize, R) {
        use std::os::unix::ffi::OsStrExt;
        // SAFETY: plain inotify calls on a descriptor this function owns;
        // events are read unaligned from a byte buffer.
        unsafe {
            let ino = libc::inotify_init1(libc::IN_NONBLOCK | libc::IN_CLOEXEC);
            assert!(ino >= 0, "inotify_init1");
            let c = std::ffi::CString::new(path.as_os_str().as_bytes()).unwrap();
            let mask = libc::IN_OPEN | libc::IN_CLOSE_WRITE | libc::IN_CLOSE_NOWRITE;
            assert!(libc::inotify_add_watch(ino, c.as_ptr(), mask) >= 0);
            let r = f();
            let mut opens = 0;
            let mut buf = [0u8; 4096];
            loop {
                let n = libc::read(ino, buf.as_mut_ptr().cast(), buf.len());
                if n <= 0 {
                    break;
                }
                let mut off = 0;
                while off < n as usize {
                    let ev: libc::inotify_event =
                        std::ptr::read_unaligned(buf.as_ptr().add(off).cast());
                    if ev.mask & libc::IN_OPEN != 0 {
                        opens += 1;
                    }
                    off += std::mem::size_of::<libc::inotify_event>() + ev.len as usize;
                }
            }
            libc::close(ino);
            (opens, r)
        }
    }

    /// Every open of an Arduino Uno's port pulses DTR and resets the board:
    /// `open_serial` opens the port once.
    #[test]
    fn open_serial_opens_the_port_once() {
        let pair = pty_pair().unwrap();
        let p = pair.path.to_str().unwrap().to_string();
        let (opens, port) = opens_during(&pair.path, || open_serial(&p, 115200, 5));
        let mut port = port.unwrap();
        assert_eq!(opens, 1, "{p} was opened {opens} times");
        // and it is the serial port it should be: raw, 8N1, exclusive
        assert_eq!(port.baud_rate().unwrap(), 115200);
        assert_eq!(port.data_bits().unwrap(), serialport::DataBits::Eight);
        assert_eq!(port.parity().unwrap(), serialport::Parity::None);
        assert_eq!(port.stop_bits().unwrap(), serialport::StopBits::One);
        assert_eq!(port.timeout(), Duration::from_millis(5));
        let mut master = pair.master;
        master.write_all(b"a\r\n\x18").unwrap();
        master.flush().unwrap();
        let mut got = Vec::new();
        let mut buf = [0u8; 16];
        for _ in 0..50 {
            match port.read(&mut buf) {
                Ok(n) => got.extend_from_slice(&buf[..n]),
                Err(_) if got.len() >= 4 => break,
                Err(_) => {}
            }
        }
        assert_eq!(got, b"a\r\n\x18", "not a raw port");
        port.write_all(b"\n").unwrap();
    }

    #[test]
    fn a_pty_opened_by_one_host_is_busy_for_a_second() {
        let pair = pty_pair().unwrap();
        let p = pair.path.to_str().unwrap().to_string();
        let first = open_serial(&p, 115200, 5).unwrap();
        let e = open_serial(&p, 115200, 5).unwrap_err();
        assert!(matches!(e, TransportError::Busy { .. }), "{e}");
        assert!(e.to_string().contains(&p));
        drop(first);
        assert!(open_serial(&p, 115200, 5).is_ok());
    }
}
