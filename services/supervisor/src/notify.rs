//! The supervisor's side of systemd's service notification protocol (`sd_notify(3)`): a
//! datagram of `KEY=VALUE` lines to the socket named by `NOTIFY_SOCKET`.
//!
//! * `READY=1` once every stage first reported ready (a `Type=notify` unit is then started);
//! * `WATCHDOG=1` at half the unit's `WatchdogSec` (`WATCHDOG_USEC`) while the supervisor's
//!   loop runs: a wedged supervisor stops petting and systemd restarts the service;
//! * `STOPPING=1` when the supervisor begins to stop its stages;
//! * `STATUS=...` with each of them, shown by `systemctl status`.
//!
//! Without `NOTIFY_SOCKET` (not started by systemd) every call does nothing. A failed send is
//! logged once and never stops the run: the notification is a side task.

use std::os::unix::net::UnixDatagram;
use std::time::{Duration, Instant};

/// Environment variable naming systemd's notification socket (a path, or `@name` for an
/// abstract socket).
pub const NOTIFY_SOCKET_ENV: &str = "NOTIFY_SOCKET";
/// Environment variable with the watchdog interval in microseconds.
pub const WATCHDOG_USEC_ENV: &str = "WATCHDOG_USEC";
/// Environment variable naming the process the watchdog is meant for.
pub const WATCHDOG_PID_ENV: &str = "WATCHDOG_PID";

/// Where notifications go, and the watchdog's schedule.
#[derive(Debug)]
pub struct SystemdNotify {
    target: Option<(UnixDatagram, String)>,
    /// Half the watchdog interval, when systemd asked for one for this process.
    pet_every: Option<Duration>,
    last_pet: Option<Instant>,
    ready_sent: bool,
    failed: bool,
}

impl SystemdNotify {
    /// From this process's environment (`NOTIFY_SOCKET`, `WATCHDOG_USEC`, `WATCHDOG_PID`).
    pub fn from_env() -> Self {
        let var = |k| std::env::var(k).ok();
        Self::new(
            var(NOTIFY_SOCKET_ENV).as_deref(),
            var(WATCHDOG_USEC_ENV).as_deref(),
            var(WATCHDOG_PID_ENV).as_deref(),
        )
    }

    /// From the values of the three variables (`None`: unset).
    pub fn new(
        socket: Option<&str>,
        watchdog_usec: Option<&str>,
        watchdog_pid: Option<&str>,
    ) -> Self {
        let target =
            socket
                .filter(|s| !s.is_empty())
                .and_then(|path| match UnixDatagram::unbound() {
                    Ok(sock) => Some((sock, path.to_owned())),
                    Err(e) => {
                        tracing::warn!("systemd notification socket unavailable: {e}");
                        None
                    }
                });
        let for_us = watchdog_pid
            .and_then(|p| p.parse::<u32>().ok())
            .is_none_or(|pid| pid == std::process::id());
        let pet_every = watchdog_usec
            .and_then(|u| u.parse::<u64>().ok())
            .filter(|&u| u > 0 && for_us)
            .map(|u| Duration::from_micros(u / 2));
        Self {
            target,
            pet_every,
            last_pet: None,
            ready_sent: false,
            failed: false,
        }
    }

    /// Whether a notification socket was given.
    pub fn enabled(&self) -> bool {
        self.target.is_some()
    }

    /// Called on every turn of the supervisor's loop: `READY=1` the first time `all_ready`,
    /// and `WATCHDOG=1` whenever half the watchdog interval has passed.
    pub fn on_turn(&mut self, all_ready: bool, now: Instant) {
        if self.target.is_none() {
            return;
        }
        if all_ready && !self.ready_sent {
            self.ready_sent = true;
            self.send("READY=1\nSTATUS=every stage ready\n");
        }
        if let Some(every) = self.pet_every
            && self
                .last_pet
                .is_none_or(|t| now.saturating_duration_since(t) >= every)
        {
            self.last_pet = Some(now);
            self.send("WATCHDOG=1\n");
        }
    }

    /// `STOPPING=1`: the supervisor stops its stages.
    pub fn stopping(&mut self) {
        if self.target.is_some() {
            self.send("STOPPING=1\nSTATUS=stopping the stages\n");
        }
    }

    fn send(&mut self, message: &str) {
        let Some((sock, path)) = &self.target else {
            return;
        };
        let sent = match path.strip_prefix('@') {
            Some(name) => send_abstract(sock, name, message),
            None => sock.send_to(message.as_bytes(), path).map(drop),
        };
        if let Err(e) = sent
            && !std::mem::replace(&mut self.failed, true)
        {
            tracing::warn!(socket = %path, "cannot notify systemd (the run goes on): {e}");
        }
    }
}

/// Sends to an abstract socket (`NOTIFY_SOCKET=@name`).
fn send_abstract(sock: &UnixDatagram, name: &str, message: &str) -> std::io::Result<()> {
    use std::os::linux::net::SocketAddrExt;
    let addr = std::os::unix::net::SocketAddr::from_abstract_name(name.as_bytes())?;
    sock.send_to_addr(message.as_bytes(), &addr).map(drop)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn listener(tag: &str) -> (UnixDatagram, String, std::path::PathBuf) {
        let dir = std::env::temp_dir().join(format!("flowssc-notify-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("notify.sock");
        let sock = UnixDatagram::bind(&path).unwrap();
        sock.set_nonblocking(true).unwrap();
        (sock, path.display().to_string(), dir)
    }

    fn received(sock: &UnixDatagram) -> Vec<String> {
        let mut buf = [0u8; 512];
        let mut got = Vec::new();
        while let Ok(n) = sock.recv(&mut buf) {
            got.push(String::from_utf8_lossy(&buf[..n]).into_owned());
        }
        got
    }

    #[test]
    fn ready_once_then_the_watchdog_at_half_its_interval() {
        let (sock, path, dir) = listener("ready");
        let mut n = SystemdNotify::new(Some(&path), Some("2000000"), None);
        let t0 = Instant::now();
        n.on_turn(false, t0);
        assert_eq!(received(&sock), ["WATCHDOG=1\n"]);
        n.on_turn(true, t0 + Duration::from_millis(500));
        assert_eq!(received(&sock), ["READY=1\nSTATUS=every stage ready\n"]);
        n.on_turn(true, t0 + Duration::from_millis(1000));
        assert_eq!(received(&sock), ["WATCHDOG=1\n"]);
        n.on_turn(true, t0 + Duration::from_millis(1500));
        assert!(received(&sock).is_empty());
        n.stopping();
        assert_eq!(
            received(&sock),
            ["STOPPING=1\nSTATUS=stopping the stages\n"]
        );
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn no_socket_no_watchdog_for_another_pid_and_a_dead_socket_is_not_fatal() {
        let mut quiet = SystemdNotify::new(None, Some("1000"), None);
        assert!(!quiet.enabled());
        quiet.on_turn(true, Instant::now());
        let (sock, path, dir) = listener("pid");
        let mut other = SystemdNotify::new(Some(&path), Some("1000"), Some("1"));
        other.on_turn(false, Instant::now());
        assert!(received(&sock).is_empty(), "the watchdog was for pid 1");
        drop(sock);
        std::fs::remove_dir_all(&dir).unwrap();
        let mut gone = SystemdNotify::new(Some(&path), None, None);
        gone.on_turn(true, Instant::now());
        gone.stopping();
        assert!(gone.failed);
    }
}
