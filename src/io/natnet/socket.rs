//! A UDP socket that says when each datagram arrived, how much is queued behind it, and how
//! many the kernel threw away — the facts a mocap client needs to know the age of its data.
//!
//! The age of a pose is `now − camera mid-exposure`. Motive's ticks give `transmit −
//! mid-exposure`; the rest is the time from the wire to our read, which a receive timestamp
//! taken at *read* time hides (a datagram that sat in the socket queue for 10 s looks fresh).
//! On Linux the kernel stamps every datagram on arrival (`SO_TIMESTAMPNS`, delivered as an
//! `SCM_TIMESTAMPNS` control message by `recvmsg(2)`), counts the datagrams it dropped
//! because the queue was full (`SO_RXQ_OVFL`), and reports the bytes queued (`SO_MEMINFO`,
//! what `ss -m` shows as `r`). Elsewhere the read time stands in for the arrival and
//! [`ArrivalSource::ReadTime`] says so.
//!
//! The kernel's stamp is on `CLOCK_REALTIME`; the flight clock is monotonic (or simulated).
//! The two are never compared: a datagram's **queue delay** is `realtime at read − realtime
//! at arrival`, and its arrival on the flight clock is `read time − queue delay`. A step of
//! the wall clock between the two readings makes the delay negative or absurd (and under
//! libfaketime the process's realtime differs from the kernel's for good): such a stamp is
//! not believed — the read time stands in, exactly as without kernel stamps — and the
//! datagram is flagged ([`Datagram::stamp_implausible`]) for the caller to count.
//!
//! Linux switches arrival stamping on lazily: when the first socket on the host asks for
//! stamps, the switch is queued on a kernel work queue, and until it has run, a datagram is
//! stamped when it is read (queue delay ≈ 0). That affects at most the first milliseconds
//! after the client opens (whatever they left queued, the start-up flush throws away), never
//! a flight.
//!
//! Reads never block (`MSG_DONTWAIT`); waiting is [`wait_readable`] (`poll(2)` on every
//! socket at once), so a client can drain all its sockets without a timeout per datagram.

use std::io;
use std::net::{SocketAddr, UdpSocket};
use std::time::Duration;

/// A queue delay beyond this is not believed (the wall clock stepped between arrival and
/// read), s: far more than a socket buffer holds at mocap rates (1 MiB ≈ 8 s at 120 Hz).
pub const MAX_QUEUE_DELAY_S: f64 = 60.0;
/// A kernel stamp this far after the read is not believed either, s (the two clock reads
/// are microseconds apart; a little slack for their order).
const MAX_STAMP_AFTER_READ_S: f64 = 0.001;

/// Where a datagram's arrival time came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ArrivalSource {
    /// The kernel's receive timestamp (`SO_TIMESTAMPNS`).
    Kernel,
    /// No kernel timestamp on this platform (or it was refused): the read time.
    ReadTime,
}

/// One datagram read into the caller's buffer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Datagram {
    pub len: usize,
    pub src: SocketAddr,
    /// Arrival → read, s (0 with [`ArrivalSource::ReadTime`], or when the stamp is not
    /// believed).
    pub queue_delay_s: f64,
    /// The kernel's stamp was implausible (after the read, or older than
    /// [`MAX_QUEUE_DELAY_S`]: the wall clock stepped between arrival and read): the read
    /// time was used.
    pub stamp_implausible: bool,
    pub arrival: ArrivalSource,
}

/// A non-blocking UDP socket with arrival stamps.
#[derive(Debug)]
pub struct StampedSocket {
    sock: UdpSocket,
    kernel_stamps: bool,
    overflow_counter: bool,
    /// The kernel's count of datagrams dropped on a full queue, as of the last read that
    /// carried it.
    kernel_drops: u32,
}

impl StampedSocket {
    /// Wrap `sock`: non-blocking, with kernel arrival stamps and drop counts asked for.
    pub fn new(sock: UdpSocket) -> io::Result<Self> {
        sock.set_nonblocking(true)?;
        let kernel_stamps = enable(&sock, sys::TIMESTAMP_OPT);
        let overflow_counter = enable(&sock, sys::OVERFLOW_OPT);
        Ok(Self {
            sock,
            kernel_stamps,
            overflow_counter,
            kernel_drops: 0,
        })
    }

    pub fn socket(&self) -> &UdpSocket {
        &self.sock
    }

    pub fn local_addr(&self) -> io::Result<SocketAddr> {
        self.sock.local_addr()
    }

    pub fn send_to(&self, buf: &[u8], to: SocketAddr) -> io::Result<usize> {
        self.sock.send_to(buf, to)
    }

    /// Where arrival times come from on this socket.
    pub fn arrival_source(&self) -> ArrivalSource {
        if self.kernel_stamps {
            ArrivalSource::Kernel
        } else {
            ArrivalSource::ReadTime
        }
    }

    /// Datagrams the kernel dropped because this socket's queue was full, since it was
    /// opened (`None` where the kernel does not count them).
    pub fn kernel_drops(&self) -> Option<u32> {
        self.overflow_counter.then_some(self.kernel_drops)
    }

    /// Bytes queued for reading, kernel accounting included (`ss -m`'s `r`); `None` where
    /// unknown.
    pub fn queued_bytes(&self) -> Option<u64> {
        sys::queued_bytes(&self.sock)
    }

    /// The receive buffer's size, bytes (what the queue can hold before the kernel drops).
    pub fn receive_buffer_bytes(&self) -> Option<u64> {
        socket2::SockRef::from(&self.sock)
            .recv_buffer_size()
            .ok()
            .map(|b| b as u64)
    }

    /// Read one queued datagram into `buf`, or `Ok(None)` if none is queued. Never blocks.
    pub fn try_recv(&mut self, buf: &mut [u8]) -> io::Result<Option<Datagram>> {
        let r = if self.kernel_stamps || self.overflow_counter {
            sys::recv_stamped(&self.sock, buf)
        } else {
            self.sock.recv_from(buf).map(|(n, src)| sys::Raw {
                len: n,
                src,
                arrival_ns: None,
                drops: None,
            })
        };
        let raw = match r {
            Ok(raw) => raw,
            Err(e) if nothing_to_read(&e) => return Ok(None),
            Err(e) => return Err(e),
        };
        let now = sys::realtime_ns();
        Ok(Some(self.datagram(raw, now)))
    }

    /// Read up to `bufs.len()` (at most [`MAX_BATCH`]) queued datagrams in one system call
    /// (`recvmmsg(2)` on Linux), datagram `i` into `bufs[i]`, its facts into `out[i]`.
    /// Returns how many were read: 0 when none is queued, fewer than asked when the queue
    /// ran dry (so the caller need not ask again to learn that). Never blocks.
    ///
    /// One system call per batch rather than per datagram halves the cost of a drain on a
    /// host whose system calls are slow (a VM: 1.43 µs per `recvmsg` against 0.79 µs per
    /// datagram in batches of 16, 300-byte datagrams over loopback). Every datagram keeps
    /// its own kernel arrival stamp; the read time is the end of the call, for all of them.
    pub fn try_recv_batch(
        &mut self,
        bufs: &mut [Vec<u8>],
        out: &mut Vec<Datagram>,
    ) -> io::Result<usize> {
        out.clear();
        let n = bufs.len().min(MAX_BATCH);
        let mut raws: [Option<sys::Raw>; MAX_BATCH] = [None; MAX_BATCH];
        // recvmmsg reads with or without stamps asked for (no control messages then).
        let r = sys::recv_batch(&self.sock, &mut bufs[..n], &mut raws);
        match r {
            Ok(_) => {}
            Err(e) if nothing_to_read(&e) => return Ok(0),
            Err(e) => return Err(e),
        }
        // One clock read for the batch, after the call: the read time of every datagram in
        // it (none is read later than this), so no queue delay comes out short.
        let now = sys::realtime_ns();
        for raw in raws.into_iter().flatten() {
            let d = self.datagram(raw, now);
            out.push(d);
        }
        Ok(out.len())
    }

    /// A datagram's facts from what the kernel said, read at `now_ns` (CLOCK_REALTIME).
    fn datagram(&mut self, raw: sys::Raw, now_ns: i128) -> Datagram {
        if let Some(d) = raw.drops {
            self.kernel_drops = d;
        }
        let (queue_delay_s, stamp_implausible, arrival) = match raw.arrival_ns {
            Some(at) => {
                let d = (now_ns - at) as f64 * 1e-9;
                if (-MAX_STAMP_AFTER_READ_S..=MAX_QUEUE_DELAY_S).contains(&d) {
                    (d.max(0.0), false, ArrivalSource::Kernel)
                } else {
                    (0.0, true, ArrivalSource::ReadTime)
                }
            }
            None => (0.0, false, ArrivalSource::ReadTime),
        };
        Datagram {
            len: raw.len,
            src: raw.src,
            queue_delay_s,
            stamp_implausible,
            arrival,
        }
    }
}

/// The most datagrams one [`StampedSocket::try_recv_batch`] reads.
pub const MAX_BATCH: usize = 16;

/// An error that means "nothing queued", not a failure.
fn nothing_to_read(e: &io::Error) -> bool {
    // A port-unreachable ICMP for something we sent (a server not up yet) shows as a
    // refused receive on Linux: nothing to read either.
    matches!(
        e.kind(),
        io::ErrorKind::WouldBlock | io::ErrorKind::ConnectionRefused
    )
}

fn enable(sock: &UdpSocket, opt: Option<i32>) -> bool {
    opt.is_some_and(|o| sys::set_flag(sock, o))
}

/// Wait until any of `socks` has a datagram queued, or `timeout` passes. Returns whether
/// one is readable. A signal interrupting the wait counts as "nothing yet".
pub fn wait_readable(socks: &[&StampedSocket], timeout: Duration) -> io::Result<bool> {
    sys::poll_readable(socks.iter().map(|s| &s.sock), timeout)
}

#[cfg(target_os = "linux")]
mod sys {
    use std::io;
    use std::mem::{MaybeUninit, size_of};
    use std::net::{Ipv4Addr, Ipv6Addr, SocketAddr, SocketAddrV4, SocketAddrV6, UdpSocket};
    use std::os::fd::AsRawFd;
    use std::time::Duration;

    pub const TIMESTAMP_OPT: Option<i32> = Some(libc::SO_TIMESTAMPNS);
    pub const OVERFLOW_OPT: Option<i32> = Some(libc::SO_RXQ_OVFL);

    #[derive(Clone, Copy)]
    pub struct Raw {
        pub len: usize,
        pub src: SocketAddr,
        /// CLOCK_REALTIME at arrival, ns.
        pub arrival_ns: Option<i128>,
        pub drops: Option<u32>,
    }

    pub fn set_flag(sock: &UdpSocket, opt: i32) -> bool {
        let one: libc::c_int = 1;
        // SAFETY: a valid socket fd and a c_int option value of the size given.
        let r = unsafe {
            libc::setsockopt(
                sock.as_raw_fd(),
                libc::SOL_SOCKET,
                opt,
                (&one as *const libc::c_int).cast(),
                size_of::<libc::c_int>() as libc::socklen_t,
            )
        };
        r == 0
    }

    pub fn realtime_ns() -> i128 {
        let mut ts = libc::timespec {
            tv_sec: 0,
            tv_nsec: 0,
        };
        // SAFETY: clock_gettime writes one timespec we own.
        unsafe { libc::clock_gettime(libc::CLOCK_REALTIME, &mut ts) };
        i128::from(ts.tv_sec) * 1_000_000_000 + i128::from(ts.tv_nsec)
    }

    pub fn queued_bytes(sock: &UdpSocket) -> Option<u64> {
        // SK_MEMINFO_VARS is 9 on current kernels; room for more does no harm.
        let mut info = [0u32; 16];
        let mut len = size_of::<[u32; 16]>() as libc::socklen_t;
        // SAFETY: a valid fd, and a buffer of `len` bytes the kernel fills up to `len`.
        let r = unsafe {
            libc::getsockopt(
                sock.as_raw_fd(),
                libc::SOL_SOCKET,
                libc::SO_MEMINFO,
                info.as_mut_ptr().cast(),
                &mut len,
            )
        };
        (r == 0).then(|| u64::from(info[libc::SK_MEMINFO_RMEM_ALLOC as usize]))
    }

    /// Control-message room: one timespec and one u32, each with its header, aligned.
    const CONTROL_WORDS: usize = 16;

    /// One message header's room: the address and the control messages.
    struct Room {
        addr: MaybeUninit<libc::sockaddr_storage>,
        control: [u64; CONTROL_WORDS],
    }

    impl Room {
        fn new() -> Self {
            Self {
                addr: MaybeUninit::zeroed(),
                control: [0; CONTROL_WORDS],
            }
        }

        /// A header reading into `iov`, with this room for the address and control.
        fn header(&mut self, iov: &mut libc::iovec) -> libc::msghdr {
            // SAFETY: msghdr is plain data; every pointer set below outlives the call that
            // uses the header (the caller keeps `self` and `iov` alive across it).
            let mut msg: libc::msghdr = unsafe { std::mem::zeroed() };
            msg.msg_name = self.addr.as_mut_ptr().cast();
            msg.msg_namelen = size_of::<libc::sockaddr_storage>() as libc::socklen_t;
            msg.msg_iov = iov;
            msg.msg_iovlen = 1;
            msg.msg_control = self.control.as_mut_ptr().cast();
            msg.msg_controllen = size_of::<[u64; CONTROL_WORDS]>() as _;
            msg
        }
    }

    fn iovec(buf: &mut [u8]) -> libc::iovec {
        libc::iovec {
            iov_base: buf.as_mut_ptr().cast(),
            iov_len: buf.len(),
        }
    }

    pub fn recv_stamped(sock: &UdpSocket, buf: &mut [u8]) -> io::Result<Raw> {
        let mut iov = iovec(buf);
        let mut room = Room::new();
        let mut msg = room.header(&mut iov);
        // SAFETY: a valid fd and a msghdr whose buffers are ours and sized as declared.
        let n = unsafe { libc::recvmsg(sock.as_raw_fd(), &mut msg, libc::MSG_DONTWAIT) };
        if n < 0 {
            return Err(io::Error::last_os_error());
        }
        // SAFETY: the kernel filled `msg` by the call above.
        unsafe { parse(&msg, room.addr.as_ptr(), n as usize, buf.len()) }
    }

    /// `recvmmsg(2)` into `bufs` (at most `out.len()` of them); the datagrams read are
    /// `out[..n]`. An error only when nothing was read.
    pub fn recv_batch(
        sock: &UdpSocket,
        bufs: &mut [Vec<u8>],
        out: &mut [Option<Raw>; super::MAX_BATCH],
    ) -> io::Result<usize> {
        let n = bufs.len().min(super::MAX_BATCH);
        let mut iovs: [libc::iovec; super::MAX_BATCH] = std::array::from_fn(|_| libc::iovec {
            iov_base: std::ptr::null_mut(),
            iov_len: 0,
        });
        let mut rooms: [Room; super::MAX_BATCH] = std::array::from_fn(|_| Room::new());
        // SAFETY: mmsghdr is plain data (filled below before use).
        let mut hdrs: [libc::mmsghdr; super::MAX_BATCH] = unsafe { std::mem::zeroed() };
        for i in 0..n {
            iovs[i] = iovec(&mut bufs[i]);
        }
        for ((h, room), iov) in hdrs.iter_mut().zip(rooms.iter_mut()).zip(iovs.iter_mut()) {
            h.msg_hdr = room.header(iov);
            h.msg_len = 0;
        }
        // SAFETY: a valid fd and `n` headers whose buffers are ours, sized as declared, and
        // alive until the call returns; no timeout (MSG_DONTWAIT returns what is queued).
        let got = unsafe {
            libc::recvmmsg(
                sock.as_raw_fd(),
                hdrs.as_mut_ptr(),
                n as libc::c_uint,
                libc::MSG_DONTWAIT,
                std::ptr::null_mut(),
            )
        };
        if got < 0 {
            return Err(io::Error::last_os_error());
        }
        let got = (got as usize).min(n);
        for i in 0..got {
            // SAFETY: the kernel filled header `i` (it returned `got` > i).
            let r = unsafe {
                parse(
                    &hdrs[i].msg_hdr,
                    rooms[i].addr.as_ptr(),
                    hdrs[i].msg_len as usize,
                    bufs[i].len(),
                )
            };
            // Datagram `i` stays in slot `i`: one from an address of no family we know
            // (not possible on an IPv4 UDP socket) is kept as an empty datagram from
            // nowhere, which the caller counts as foreign or truncated.
            out[i] = Some(r.unwrap_or(Raw {
                len: 0,
                src: SocketAddr::V4(SocketAddrV4::new(Ipv4Addr::UNSPECIFIED, 0)),
                arrival_ns: None,
                drops: None,
            }));
        }
        Ok(got)
    }

    /// The facts of one received message: its length, source and control messages.
    ///
    /// # Safety
    /// `msg` was filled by a successful receive, and `addr` is its name buffer.
    unsafe fn parse(
        msg: &libc::msghdr,
        addr: *const libc::sockaddr_storage,
        n: usize,
        cap: usize,
    ) -> io::Result<Raw> {
        let mut arrival_ns = None;
        let mut drops = None;
        // SAFETY: walking the control messages the kernel wrote, with the libc macros that
        // bound every step by msg_controllen; payloads are read unaligned.
        unsafe {
            let mut c = libc::CMSG_FIRSTHDR(msg);
            while !c.is_null() {
                let h = &*c;
                if h.cmsg_level == libc::SOL_SOCKET {
                    if h.cmsg_type == libc::SCM_TIMESTAMPNS {
                        let ts: libc::timespec =
                            std::ptr::read_unaligned(libc::CMSG_DATA(c).cast());
                        arrival_ns =
                            Some(i128::from(ts.tv_sec) * 1_000_000_000 + i128::from(ts.tv_nsec));
                    } else if h.cmsg_type == libc::SO_RXQ_OVFL {
                        drops = Some(std::ptr::read_unaligned(libc::CMSG_DATA(c).cast::<u32>()));
                    }
                }
                c = libc::CMSG_NXTHDR(msg, c);
            }
        }
        // SAFETY: the kernel wrote msg_namelen bytes of a sockaddr of the family it names.
        let src = unsafe { sockaddr(addr, msg.msg_namelen) }
            .ok_or_else(|| io::Error::other("datagram from an address of unknown family"))?;
        Ok(Raw {
            len: n.min(cap),
            src,
            arrival_ns,
            drops,
        })
    }

    unsafe fn sockaddr(
        a: *const libc::sockaddr_storage,
        len: libc::socklen_t,
    ) -> Option<SocketAddr> {
        // SAFETY (caller): `a` points at a sockaddr_storage the kernel filled.
        let family = unsafe { (*a).ss_family } as libc::c_int;
        match family {
            libc::AF_INET if len as usize >= size_of::<libc::sockaddr_in>() => {
                // SAFETY: the family says sockaddr_in, and it is long enough.
                let s = unsafe { &*a.cast::<libc::sockaddr_in>() };
                Some(SocketAddr::V4(SocketAddrV4::new(
                    Ipv4Addr::from(u32::from_be(s.sin_addr.s_addr)),
                    u16::from_be(s.sin_port),
                )))
            }
            libc::AF_INET6 if len as usize >= size_of::<libc::sockaddr_in6>() => {
                // SAFETY: the family says sockaddr_in6, and it is long enough.
                let s = unsafe { &*a.cast::<libc::sockaddr_in6>() };
                Some(SocketAddr::V6(SocketAddrV6::new(
                    Ipv6Addr::from(s.sin6_addr.s6_addr),
                    u16::from_be(s.sin6_port),
                    s.sin6_flowinfo,
                    s.sin6_scope_id,
                )))
            }
            _ => None,
        }
    }

    pub fn poll_readable<'a>(
        socks: impl Iterator<Item = &'a UdpSocket>,
        timeout: Duration,
    ) -> io::Result<bool> {
        let mut fds: Vec<libc::pollfd> = socks
            .map(|s| libc::pollfd {
                fd: s.as_raw_fd(),
                events: libc::POLLIN,
                revents: 0,
            })
            .collect();
        // Round up: a 0.3 ms wait must not become a busy 0 ms poll.
        let ms = timeout.as_micros().div_ceil(1000).min(i32::MAX as u128) as libc::c_int;
        // SAFETY: a valid array of pollfd of the length given.
        let r = unsafe { libc::poll(fds.as_mut_ptr(), fds.len() as libc::nfds_t, ms) };
        if r < 0 {
            let e = io::Error::last_os_error();
            if e.kind() == io::ErrorKind::Interrupted {
                return Ok(false);
            }
            return Err(e);
        }
        Ok(r > 0)
    }
}

#[cfg(not(target_os = "linux"))]
mod sys {
    use std::io;
    use std::net::{SocketAddr, UdpSocket};
    use std::time::{Duration, Instant};

    pub const TIMESTAMP_OPT: Option<i32> = None;
    pub const OVERFLOW_OPT: Option<i32> = None;

    #[derive(Clone, Copy)]
    pub struct Raw {
        pub len: usize,
        pub src: SocketAddr,
        pub arrival_ns: Option<i128>,
        pub drops: Option<u32>,
    }

    pub fn set_flag(_: &UdpSocket, _: i32) -> bool {
        false
    }
    pub fn realtime_ns() -> i128 {
        0
    }
    pub fn queued_bytes(_: &UdpSocket) -> Option<u64> {
        None
    }
    pub fn recv_stamped(sock: &UdpSocket, buf: &mut [u8]) -> io::Result<Raw> {
        sock.recv_from(buf).map(|(len, src)| Raw {
            len,
            src,
            arrival_ns: None,
            drops: None,
        })
    }
    /// No `recvmmsg` here: one datagram at a time, until the queue runs dry.
    pub fn recv_batch(
        sock: &UdpSocket,
        bufs: &mut [Vec<u8>],
        out: &mut [Option<Raw>; super::MAX_BATCH],
    ) -> io::Result<usize> {
        let mut got = 0;
        for (b, slot) in bufs.iter_mut().zip(out.iter_mut()) {
            match recv_stamped(sock, b) {
                Ok(r) => {
                    *slot = Some(r);
                    got += 1;
                }
                Err(e) if got > 0 && super::nothing_to_read(&e) => break,
                Err(e) => return Err(e),
            }
        }
        Ok(got)
    }
    /// Without poll(2) here: peek each socket until one has data or the time is up.
    pub fn poll_readable<'a>(
        socks: impl Iterator<Item = &'a UdpSocket>,
        timeout: Duration,
    ) -> io::Result<bool> {
        let socks: Vec<&UdpSocket> = socks.collect();
        let until = Instant::now() + timeout;
        let mut b = [0u8; 1];
        loop {
            for s in &socks {
                match s.peek_from(&mut b) {
                    Ok(_) => return Ok(true),
                    Err(e) if e.kind() == io::ErrorKind::WouldBlock => {}
                    Err(e) => return Err(e),
                }
            }
            if Instant::now() >= until {
                return Ok(false);
            }
            std::thread::sleep(Duration::from_micros(200));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::net::Ipv4Addr;

    fn pair() -> (UdpSocket, StampedSocket) {
        let rx = UdpSocket::bind((Ipv4Addr::LOCALHOST, 0)).unwrap();
        let tx = UdpSocket::bind((Ipv4Addr::LOCALHOST, 0)).unwrap();
        tx.connect(rx.local_addr().unwrap()).unwrap();
        (tx, StampedSocket::new(rx).unwrap())
    }

    #[test]
    fn given_nothing_queued_then_a_read_returns_none_at_once() {
        let (_tx, mut rx) = pair();
        let mut buf = [0u8; 64];
        let t = std::time::Instant::now();
        assert!(rx.try_recv(&mut buf).unwrap().is_none());
        assert!(t.elapsed() < Duration::from_millis(50));
        assert!(!wait_readable(&[&rx], Duration::from_millis(5)).unwrap());
    }

    /// Linux turns arrival stamping on lazily: the first socket on the host that asks for
    /// stamps schedules the switch on a work queue, and until it has run a datagram is stamped
    /// when it is read (queue delay ≈ 0; a loaded machine once delayed the switch past 30 ms).
    /// Probe until a datagram's stamp shows the time it demonstrably sat in the queue, so
    /// that the tests judge what a stamp measures, not whether the switch has run yet.
    #[cfg(target_os = "linux")]
    fn until_arrival_stamps_are_on(tx: &UdpSocket, rx: &mut StampedSocket) {
        let deadline = std::time::Instant::now() + Duration::from_secs(5);
        let mut buf = [0u8; 64];
        loop {
            tx.send(b"probe").unwrap();
            assert!(wait_readable(&[rx], Duration::from_secs(1)).unwrap());
            // Readable: it arrived before this.
            let queued_ns = sys::realtime_ns();
            std::thread::sleep(Duration::from_millis(2));
            let read_ns = sys::realtime_ns();
            let d = rx.try_recv(&mut buf).unwrap().unwrap();
            if d.queue_delay_s >= (read_ns - queued_ns) as f64 * 1e-9 {
                return;
            }
            assert!(
                std::time::Instant::now() < deadline,
                "no datagram's stamp showed its time in the queue within 5 s (the last: \
                 queue delay {} s): arrival stamps are off or not read",
                d.queue_delay_s
            );
        }
    }

    /// Send `msgs` (all of one length) and wait until the kernel has queued every one of
    /// them: loopback usually queues a datagram before `send` returns, but a busy host can
    /// leave that to its softirq thread. The kernel counts queued bytes (`SO_MEMINFO`), each
    /// datagram of one length at the same true size, which the first, sent alone, gives.
    /// Where the kernel does not count, the first is awaited and the rest just sent.
    fn send_all_queued(tx: &UdpSocket, rx: &StampedSocket, msgs: &[Vec<u8>]) {
        assert!(msgs.iter().all(|m| m.len() == msgs[0].len()));
        assert_eq!(rx.queued_bytes().unwrap_or(0), 0, "the queue starts empty");
        tx.send(&msgs[0]).unwrap();
        assert!(wait_readable(&[rx], Duration::from_secs(1)).unwrap());
        let per = rx.queued_bytes();
        for m in &msgs[1..] {
            tx.send(m).unwrap();
        }
        let Some(per) = per else { return };
        let want = per * msgs.len() as u64;
        let deadline = std::time::Instant::now() + Duration::from_secs(5);
        while rx.queued_bytes().unwrap_or(0) < want {
            assert!(
                std::time::Instant::now() < deadline,
                "{:?} of {want} bytes ({} datagrams) queued after 5 s",
                rx.queued_bytes(),
                msgs.len()
            );
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    /// Sleep `ms` (the dwell a stamp must show) and return how long it took on the kernel
    /// stamps' clock (CLOCK_REALTIME), s.
    fn dwell(ms: u64) -> f64 {
        let from = sys::realtime_ns();
        std::thread::sleep(Duration::from_millis(ms));
        (sys::realtime_ns() - from) as f64 * 1e-9
    }

    #[cfg(target_os = "linux")]
    #[test]
    fn given_a_datagram_left_queued_then_its_queue_delay_is_how_long_it_waited() {
        let (tx, mut rx) = pair();
        assert_eq!(rx.arrival_source(), ArrivalSource::Kernel);
        until_arrival_stamps_are_on(&tx, &mut rx);
        let mut buf = [0u8; 64];
        tx.send(b"first").unwrap();
        assert!(wait_readable(&[&rx], Duration::from_secs(1)).unwrap());
        let queued = rx.queued_bytes().unwrap();
        assert!(queued >= 5, "{queued} bytes queued");
        // Queued (readable) before the dwell began: its stamp must show all of the dwell.
        let dwell_s = dwell(30);
        let d = rx.try_recv(&mut buf).unwrap().unwrap();
        assert_eq!(&buf[..d.len], b"first");
        assert_eq!(d.src, tx.local_addr().unwrap());
        assert_eq!(d.arrival, ArrivalSource::Kernel);
        // It sat in the queue for the dwell (and not much more on a quiet machine).
        assert!(
            d.queue_delay_s >= dwell_s,
            "{} < {dwell_s}",
            d.queue_delay_s
        );
        assert!(d.queue_delay_s < 5.0, "{}", d.queue_delay_s);
        assert!(!d.stamp_implausible);
        assert_eq!(rx.queued_bytes(), Some(0));
    }

    #[test]
    fn given_more_queued_than_a_batch_then_batches_read_them_all_in_order_each_in_its_slot() {
        let (tx, mut rx) = pair();
        #[cfg(target_os = "linux")]
        until_arrival_stamps_are_on(&tx, &mut rx);
        let sent = MAX_BATCH + 4;
        let msgs: Vec<Vec<u8>> = (0..sent)
            .map(|i| format!("datagram {i:02}").into_bytes())
            .collect();
        send_all_queued(&tx, &rx, &msgs);
        // Every one is queued before the dwell begins: each stamp must show all of it.
        let dwell_s = dwell(30);
        let mut bufs: Vec<Vec<u8>> = (0..MAX_BATCH + 2).map(|_| vec![0u8; 64]).collect();
        let mut got = Vec::new();
        let mut texts = Vec::new();
        let mut calls = 0;
        loop {
            let n = rx.try_recv_batch(&mut bufs, &mut got).unwrap();
            calls += 1;
            assert_eq!(n, got.len());
            assert!(n <= MAX_BATCH, "{n} in one batch");
            for (d, b) in got.iter().zip(&bufs) {
                texts.push(String::from_utf8(b[..d.len].to_vec()).unwrap());
                assert_eq!(d.src, tx.local_addr().unwrap());
                assert!(!d.stamp_implausible);
                #[cfg(target_os = "linux")]
                {
                    assert_eq!(d.arrival, ArrivalSource::Kernel);
                    // Every one sat in the queue for the dwell, by its own stamp.
                    assert!(
                        d.queue_delay_s >= dwell_s,
                        "{} < {dwell_s}",
                        d.queue_delay_s
                    );
                    assert!(d.queue_delay_s < 5.0, "{}", d.queue_delay_s);
                }
            }
            if n == 0 {
                break;
            }
        }
        let want: Vec<String> = (0..sent).map(|i| format!("datagram {i:02}")).collect();
        assert_eq!(texts, want);
        // A full batch, the rest, then one that finds the queue empty.
        assert_eq!(calls, 3);
        assert_eq!(rx.try_recv_batch(&mut bufs, &mut got).unwrap(), 0);
        assert!(got.is_empty());
    }

    #[cfg(target_os = "linux")]
    #[test]
    fn given_a_queue_that_overflows_then_the_kernel_drops_are_counted() {
        let (tx, mut rx) = pair();
        socket2::SockRef::from(rx.socket())
            .set_recv_buffer_size(4096)
            .unwrap();
        let payload = [7u8; 1000];
        for _ in 0..200 {
            tx.send(&payload).unwrap();
        }
        let mut buf = [0u8; 2048];
        let mut read = 0;
        while rx.try_recv(&mut buf).unwrap().is_some() {
            read += 1;
        }
        assert!(read > 0 && read < 200, "{read} read");
        // The kernel reports the count on the next datagram it queues after dropping.
        tx.send(b"after").unwrap();
        assert!(wait_readable(&[&rx], Duration::from_secs(1)).unwrap());
        assert!(rx.try_recv(&mut buf).unwrap().is_some());
        let drops = rx.kernel_drops().unwrap();
        assert_eq!(u64::from(drops) + read, 200, "{drops} dropped, {read} read");
    }
}
