//! CAN buses behind one trait: an in-process bus (tests), a socketcand TCP
//! client (the `taps can-hub` hub and remote buses) and, with the `socketcan`
//! feature, SocketCAN (vcan, Kvaser, PEAK through their Linux drivers).

use std::collections::VecDeque;
use std::io::{ErrorKind, Read, Write};
use std::net::TcpStream;
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

use nix::poll::{poll, PollFd, PollFlags, PollTimeout};

use crate::codec::CanFrame;
use crate::error::{DeployError, Result};

/// A CAN bus endpoint.
pub trait Bus: Send {
    /// Sends one frame.
    fn send(&mut self, frame: &CanFrame) -> Result<()>;
    /// Receives one frame, waiting at most `timeout` (None: nothing arrived).
    fn recv(&mut self, timeout: Duration) -> Result<Option<CanFrame>>;
    /// Protocol errors seen and survived (malformed lines, non-hex ids, ...).
    fn errors(&self) -> u64 {
        0
    }
    /// What it is, for reports.
    fn describe(&self) -> String;
}

#[derive(Debug, Default)]
struct Hub {
    queues: Vec<VecDeque<CanFrame>>,
}

/// An in-process bus: every endpoint receives what the others send (not its own).
#[derive(Debug, Clone)]
pub struct InProcBus {
    hub: Arc<(Mutex<Hub>, Condvar)>,
    me: usize,
}

impl InProcBus {
    /// A new bus with its first endpoint.
    pub fn new() -> Self {
        let hub = Arc::new((
            Mutex::new(Hub {
                queues: vec![VecDeque::with_capacity(1024)],
            }),
            Condvar::new(),
        ));
        Self { hub, me: 0 }
    }

    /// Another endpoint on the same bus.
    pub fn endpoint(&self) -> Self {
        let (lock, _) = &*self.hub;
        let me = match lock.lock() {
            Ok(mut h) => {
                h.queues.push(VecDeque::with_capacity(1024));
                h.queues.len() - 1
            }
            Err(_) => usize::MAX,
        };
        Self {
            hub: Arc::clone(&self.hub),
            me,
        }
    }
}

impl Default for InProcBus {
    fn default() -> Self {
        Self::new()
    }
}

fn poisoned() -> DeployError {
    DeployError::Bus("in-process bus lock poisoned".into())
}

impl Bus for InProcBus {
    fn send(&mut self, frame: &CanFrame) -> Result<()> {
        let (lock, cv) = &*self.hub;
        let mut h = lock.lock().map_err(|_| poisoned())?;
        for (i, q) in h.queues.iter_mut().enumerate() {
            if i != self.me {
                q.push_back(*frame);
            }
        }
        cv.notify_all();
        Ok(())
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<CanFrame>> {
        let (lock, cv) = &*self.hub;
        let deadline = Instant::now() + timeout;
        let mut h = lock.lock().map_err(|_| poisoned())?;
        loop {
            if let Some(f) = h.queues.get_mut(self.me).and_then(VecDeque::pop_front) {
                return Ok(Some(f));
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(None);
            }
            h = cv
                .wait_timeout(h, deadline - now)
                .map_err(|_| poisoned())?
                .0;
        }
    }

    fn describe(&self) -> String {
        format!("in-process bus (endpoint {})", self.me)
    }
}

/// Parses one socketcand `< frame ID SEC.USEC HEXDATA >` body (without the brackets).
/// Returns None for anything else; `Err` for a frame line that is malformed (a non-hex
/// id, odd or too many data digits). Allocates nothing on success.
pub fn parse_frame_line(body: &str) -> std::result::Result<Option<CanFrame>, &'static str> {
    let mut parts = body.split_ascii_whitespace();
    if parts.next() != Some("frame") {
        return Ok(None);
    }
    let id_s = parts.next().ok_or("frame without id")?;
    if id_s.is_empty() || id_s.len() > 8 || !id_s.bytes().all(|b| b.is_ascii_hexdigit()) {
        return Err("frame id is not hex");
    }
    let id = u32::from_str_radix(id_s, 16).map_err(|_| "frame id is not hex")?;
    let _stamp = parts.next().ok_or("frame without time stamp")?;
    let mut data = [0u8; 8];
    let mut nibbles = 0usize;
    for part in parts {
        for b in part.bytes() {
            let v = match b {
                b'0'..=b'9' => b - b'0',
                b'a'..=b'f' => b - b'a' + 10,
                b'A'..=b'F' => b - b'A' + 10,
                _ => return Err("frame data is not hex"),
            };
            if nibbles >= 16 {
                return Err("frame data longer than 8 bytes");
            }
            data[nibbles / 2] |= if nibbles % 2 == 0 { v << 4 } else { v };
            nibbles += 1;
        }
    }
    if nibbles % 2 != 0 {
        return Err("frame data has an odd number of hex digits");
    }
    // socketcand writes a standard id with 3 digits and an extended one with 8: an id beyond
    // its width (0x7FF, 0x1FFFFFFF) is garbage, not a frame to read modulo the width.
    let extended = id_s.len() > 3;
    if !extended && id > 0x7FF {
        return Err("standard frame id above 0x7FF");
    }
    if id > 0x1FFF_FFFF {
        return Err("extended frame id above 0x1FFFFFFF");
    }
    let mut f = CanFrame::new(id, &data[..nibbles / 2]);
    f.extended = extended;
    Ok(Some(f))
}

/// The next `< … >` element of a socketcand stream: its body (between the brackets) and the
/// bytes it used up to its `>`; None until one is complete. Bytes before the `<` are skipped.
pub fn next_body(buf: &[u8]) -> Option<(&[u8], usize)> {
    let start = buf.iter().position(|&b| b == b'<')?;
    let len = buf[start..].iter().position(|&b| b == b'>')?;
    Some((&buf[start + 1..start + len], start + len + 1))
}

fn wait_fd(stream: &TcpStream, flags: PollFlags, timeout: Duration) {
    use std::os::fd::AsFd;
    let ms = (timeout.as_secs_f64() * 1e3).floor().clamp(0.0, 60_000.0) as u16;
    let mut fds = [PollFd::new(stream.as_fd(), flags)];
    // EINTR and errors: the caller retries or reports nothing received.
    let _ = poll(&mut fds, PollTimeout::from(ms));
}

/// `write_all` on a non-blocking socket: waits (poll) up to 100 ms for room in the send buffer.
fn write_all_nb(stream: &mut TcpStream, mut data: &[u8]) -> Result<()> {
    let deadline = Instant::now() + Duration::from_millis(100);
    while !data.is_empty() {
        match stream.write(data) {
            Ok(0) => return Err(DeployError::Bus("socketcand: connection closed".into())),
            Ok(n) => data = &data[n..],
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::Interrupted) => {
                let now = Instant::now();
                if now >= deadline {
                    return Err(DeployError::Bus(
                        "socketcand: send buffer full for 100 ms".into(),
                    ));
                }
                wait_fd(stream, PollFlags::POLLOUT, deadline - now);
            }
            Err(e) => return Err(e.into()),
        }
    }
    Ok(())
}

/// A socketcand client in raw mode (`< open CH >`, `< rawmode >`, `< send ... >`, `< frame ... >`).
#[derive(Debug)]
pub struct SocketcandBus {
    stream: TcpStream,
    buf: Vec<u8>,
    pending: VecDeque<CanFrame>,
    errors: u64,
    last_error: String,
    line: String,
    addr: String,
}

impl SocketcandBus {
    /// Connects, opens `channel` and enters raw mode.
    pub fn connect(host: &str, port: u16, channel: &str, timeout: Duration) -> Result<Self> {
        use std::net::ToSocketAddrs;
        let addr = format!("{host}:{port}");
        let sa = addr
            .to_socket_addrs()?
            .next()
            .ok_or_else(|| DeployError::Bus(format!("no address for {addr}")))?;
        let stream = TcpStream::connect_timeout(&sa, timeout)?;
        stream.set_nodelay(true)?;
        // Non-blocking with poll(2): SO_RCVTIMEO is rounded to the kernel tick (up to 4 ms late).
        stream.set_nonblocking(true)?;
        let mut bus = Self {
            stream,
            buf: Vec::with_capacity(4096),
            pending: VecDeque::with_capacity(256),
            errors: 0,
            last_error: String::with_capacity(64),
            line: String::with_capacity(64),
            addr,
        };
        bus.expect(&["hi"], timeout)?;
        bus.write_line(&format!("< open {channel} >"))?;
        bus.expect(&["ok"], timeout)?;
        bus.write_line("< rawmode >")?;
        bus.expect(&["ok"], timeout)?;
        Ok(bus)
    }

    /// The last protocol error survived.
    pub fn last_error(&self) -> &str {
        &self.last_error
    }

    fn write_line(&mut self, s: &str) -> Result<()> {
        write_all_nb(&mut self.stream, s.as_bytes())
    }

    fn expect(&mut self, words: &[&str], timeout: Duration) -> Result<()> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(body) = self.take_body() {
                let first = body.split_ascii_whitespace().next().unwrap_or("");
                if words.contains(&first) {
                    return Ok(());
                }
                if first == "error" {
                    return Err(DeployError::Bus(format!("socketcand: < {body} >")));
                }
                continue;
            }
            let now = Instant::now();
            if now >= deadline {
                return Err(DeployError::Bus(format!(
                    "socketcand {}: no {words:?} within {timeout:?}",
                    self.addr
                )));
            }
            self.fill(deadline - now)?;
        }
    }

    /// The next `< ... >` body in the buffer, taken out of it (bytes outside brackets are skipped).
    fn take_body(&mut self) -> Option<String> {
        let (body, used) = next_body(&self.buf)?;
        let body = String::from_utf8_lossy(body).trim().to_string();
        self.buf.drain(..used);
        Some(body)
    }

    /// Reads what is there, waiting at most `timeout` (poll(2), 1 ms resolution; below 1 ms
    /// it does not wait, and the caller's loop polls until its deadline).
    fn fill(&mut self, timeout: Duration) -> Result<usize> {
        let mut tmp = [0u8; 4096];
        for attempt in 0..2 {
            match self.stream.read(&mut tmp) {
                Ok(0) => return Err(DeployError::Bus(format!("socketcand {} closed", self.addr))),
                Ok(n) => {
                    self.buf.extend_from_slice(&tmp[..n]);
                    // A peer that never closes a bracket must not grow the buffer without bound.
                    if self.buf.len() > 65_536 {
                        self.buf.clear();
                        self.errors += 1;
                        self.last_error.clear();
                        self.last_error
                            .push_str("over 64 KiB without a complete < > element");
                    }
                    return Ok(n);
                }
                Err(e)
                    if matches!(
                        e.kind(),
                        ErrorKind::WouldBlock | ErrorKind::TimedOut | ErrorKind::Interrupted
                    ) =>
                {
                    if attempt == 0 {
                        wait_fd(&self.stream, PollFlags::POLLIN, timeout);
                    }
                }
                Err(e) => return Err(e.into()),
            }
        }
        Ok(0)
    }

    fn parse_pending(&mut self) {
        let mut used = 0;
        while let Some((body, n)) = next_body(&self.buf[used..]) {
            used += n;
            let parsed = match std::str::from_utf8(body) {
                Ok(text) => parse_frame_line(text.trim()),
                Err(_) => Err("not UTF-8"),
            };
            match parsed {
                Ok(Some(f)) => self.pending.push_back(f),
                Ok(None) => {}
                Err(e) => {
                    self.errors += 1;
                    self.last_error.clear();
                    self.last_error.push_str(e);
                }
            }
        }
        self.buf.drain(..used);
    }
}

impl Bus for SocketcandBus {
    fn send(&mut self, frame: &CanFrame) -> Result<()> {
        use std::fmt::Write as _;
        self.line.clear();
        let _ = if frame.extended {
            write!(self.line, "< send {:08X} {}", frame.id, frame.len)
        } else {
            write!(self.line, "< send {:03X} {}", frame.id, frame.len)
        };
        for b in frame.payload() {
            let _ = write!(self.line, " {b:02X}");
        }
        self.line.push_str(" >");
        write_all_nb(&mut self.stream, self.line.as_bytes())
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<CanFrame>> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(f) = self.pending.pop_front() {
                return Ok(Some(f));
            }
            self.parse_pending();
            if let Some(f) = self.pending.pop_front() {
                return Ok(Some(f));
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(None);
            }
            self.fill(deadline - now)?;
        }
    }

    fn errors(&self) -> u64 {
        self.errors
    }

    fn describe(&self) -> String {
        format!("socketcand {}", self.addr)
    }
}

/// SocketCAN through the `socketcan` crate.
#[cfg(feature = "socketcan")]
#[derive(Debug)]
pub struct SocketCanBus {
    sock: socketcan::CanSocket,
    name: String,
}

#[cfg(feature = "socketcan")]
impl SocketCanBus {
    /// Opens an interface (`can0`, `vcan0`).
    pub fn open(ifname: &str) -> Result<Self> {
        use socketcan::Socket;
        let sock = socketcan::CanSocket::open(ifname)
            .map_err(|e| DeployError::Bus(format!("socketcan {ifname}: {e}")))?;
        Ok(Self {
            sock,
            name: ifname.into(),
        })
    }
}

#[cfg(feature = "socketcan")]
impl Bus for SocketCanBus {
    fn send(&mut self, frame: &CanFrame) -> Result<()> {
        use socketcan::{EmbeddedFrame, Socket, StandardId};
        let id = StandardId::new(frame.id as u16)
            .ok_or_else(|| DeployError::Bus(format!("id {:#x} is not 11-bit", frame.id)))?;
        let f = socketcan::CanFrame::new(id, frame.payload())
            .ok_or_else(|| DeployError::Bus("frame longer than 8 bytes".into()))?;
        self.sock.write_frame(&f)?;
        Ok(())
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<CanFrame>> {
        use socketcan::{EmbeddedFrame, Frame, Socket};
        self.sock
            .set_read_timeout(timeout.max(Duration::from_micros(50)))?;
        match self.sock.read_frame() {
            Ok(f) => {
                let mut out = CanFrame::new(f.raw_id(), f.data());
                out.extended = f.is_extended();
                out.special = f.is_remote_frame() || f.is_error_frame();
                Ok(Some(out))
            }
            Err(e)
                if matches!(
                    e.kind(),
                    ErrorKind::WouldBlock | ErrorKind::TimedOut | ErrorKind::Interrupted
                ) =>
            {
                Ok(None)
            }
            Err(e) => Err(e.into()),
        }
    }

    fn describe(&self) -> String {
        format!("socketcan {}", self.name)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::{next_body, parse_frame_line};

    #[test]
    fn elements_are_cut_at_their_brackets() {
        let buf = b"junk< frame 110 0 01 ><ok>< partial";
        let (body, n) = next_body(buf).unwrap();
        assert_eq!((body, n), (&b" frame 110 0 01 "[..], 22));
        let (body, m) = next_body(&buf[n..]).unwrap();
        assert_eq!((body, m), (&b"ok"[..], 4));
        assert_eq!(next_body(&buf[n + m..]), None);
    }

    #[test]
    fn frame_lines_parse_or_name_what_is_wrong() {
        let f = parse_frame_line("frame 110 1.5 0102").unwrap().unwrap();
        assert_eq!((f.id, f.len, f.extended), (0x110, 2, false));
        assert_eq!(&f.data[..2], &[1, 2]);
        let f = parse_frame_line("frame 1FFFFFFF 0 ").unwrap().unwrap();
        assert_eq!((f.id, f.len, f.extended), (0x1FFF_FFFF, 0, true));
        assert_eq!(parse_frame_line("ok").unwrap(), None);
        for (line, why) in [
            ("frame 1G0 0 00", "not hex"),
            ("frame 800 0 00", "above 0x7FF"),
            ("frame FFF 0 00", "above 0x7FF"),
            ("frame 20000000 0 00", "above 0x1FFFFFFF"),
            ("frame 110 0 0", "odd number"),
            ("frame 110 0 000102030405060708", "longer than 8"),
            ("frame 110", "time stamp"),
        ] {
            assert!(parse_frame_line(line).unwrap_err().contains(why), "{line}");
        }
    }
}
