//! Pseudo-terminals made in-process (no external tool): [`openpty`] for one pair, and
//! [`PtyLink`], two ptys whose masters are joined by two copying threads, so what one slave
//! writes the other slave reads, as `socat pty,raw,echo=0 pty,raw,echo=0` would do. The
//! daemons open the two slave paths as serial devices.

use std::fs::File;
use std::io::{Read, Write};
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};

/// Opens a pty pair: (master, slave).
pub fn openpty() -> (OwnedFd, OwnedFd) {
    let (mut master, mut slave) = (-1, -1);
    // SAFETY: openpty writes two new descriptors into the two ints; name, termios and
    // winsize may be null.
    let r = unsafe {
        libc::openpty(
            &mut master,
            &mut slave,
            std::ptr::null_mut(),
            std::ptr::null(),
            std::ptr::null(),
        )
    };
    assert_eq!(r, 0, "openpty: {}", std::io::Error::last_os_error());
    // SAFETY: both are fresh descriptors owned by nobody else.
    unsafe { (OwnedFd::from_raw_fd(master), OwnedFd::from_raw_fd(slave)) }
}

/// The path (`/dev/pts/N`) of a pty slave.
pub fn slave_path(slave: &OwnedFd) -> String {
    let mut buf = [0 as libc::c_char; 128];
    // SAFETY: the buffer is valid for its length; ttyname_r NUL-terminates on success.
    let r = unsafe { libc::ttyname_r(slave.as_raw_fd(), buf.as_mut_ptr(), buf.len()) };
    assert_eq!(r, 0, "ttyname_r: {}", std::io::Error::from_raw_os_error(r));
    // SAFETY: NUL-terminated by ttyname_r.
    unsafe { std::ffi::CStr::from_ptr(buf.as_ptr()) }
        .to_string_lossy()
        .into_owned()
}

/// Raw mode (no echo, no line discipline), as socat's `raw,echo=0`.
pub fn make_raw(fd: &OwnedFd) {
    // SAFETY: termios is plain data filled by tcgetattr before use.
    unsafe {
        let mut t: libc::termios = std::mem::zeroed();
        assert_eq!(libc::tcgetattr(fd.as_raw_fd(), &mut t), 0, "tcgetattr");
        libc::cfmakeraw(&mut t);
        assert_eq!(
            libc::tcsetattr(fd.as_raw_fd(), libc::TCSANOW, &t),
            0,
            "tcsetattr"
        );
    }
}

/// Two raw ptys joined master to master. The slaves stay open here for the link's life, so a
/// daemon closing and reopening its path does not hang the master up; dropping the link
/// closes them, and each copying thread ends with the read error that follows once no slave
/// of its pty is open.
pub struct PtyLink {
    pub paths: [String; 2],
    _slaves: [OwnedFd; 2],
}

impl PtyLink {
    pub fn new() -> PtyLink {
        let (ma, sa) = openpty();
        let (mb, sb) = openpty();
        make_raw(&sa);
        make_raw(&sb);
        let paths = [slave_path(&sa), slave_path(&sb)];
        let copy = |from: &OwnedFd, to: &OwnedFd| {
            let mut from = File::from(from.try_clone().expect("dup master"));
            let mut to = File::from(to.try_clone().expect("dup master"));
            std::thread::spawn(move || {
                let mut buf = [0u8; 4096];
                while let Ok(n) = from.read(&mut buf) {
                    if n == 0 || to.write_all(&buf[..n]).is_err() {
                        break;
                    }
                }
            });
        };
        copy(&ma, &mb);
        copy(&mb, &ma);
        PtyLink {
            paths,
            _slaves: [sa, sb],
        }
    }
}
