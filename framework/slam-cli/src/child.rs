//! Child processes that may not come back: a plugin that hangs is ended after a time limit,
//! first with `SIGTERM` (so that the child prints which plugin call it was in), then `SIGKILL`.

use std::process::{Child, ExitStatus};
use std::time::Duration;

use wait_timeout::ChildExt;

/// How long a child has after `SIGTERM` before it is killed.
const GRACE: Duration = Duration::from_secs(5);

/// How a child ended.
pub struct Ended {
    pub status: ExitStatus,
    /// It ran past its time limit and was stopped.
    pub timed_out: bool,
}

/// Waits for `child`, stopping it after `limit` (none: waits as long as it takes).
pub fn wait(child: &mut Child, limit: Option<Duration>) -> std::io::Result<Ended> {
    let Some(limit) = limit else {
        return Ok(Ended {
            status: child.wait()?,
            timed_out: false,
        });
    };
    if let Some(status) = child.wait_timeout(limit)? {
        return Ok(Ended {
            status,
            timed_out: false,
        });
    }
    // SAFETY: kill(2) on our own child's pid, which has not been reaped (wait_timeout
    // returned None), so the pid still names it.
    unsafe {
        libc::kill(child.id() as libc::pid_t, libc::SIGTERM);
    }
    let status = match child.wait_timeout(GRACE)? {
        Some(s) => s,
        None => {
            child.kill()?;
            child.wait()?
        }
    };
    Ok(Ended {
        status,
        timed_out: true,
    })
}

/// `status` in words: "exit status 1", "killed by SIGABRT (signal 6)".
pub fn describe(status: ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (status.code(), status.signal()) {
        (Some(c), _) => format!("exit status {c}"),
        (None, Some(s)) => {
            let name = match s {
                libc::SIGABRT => "SIGABRT",
                libc::SIGSEGV => "SIGSEGV",
                libc::SIGBUS => "SIGBUS",
                libc::SIGILL => "SIGILL",
                libc::SIGFPE => "SIGFPE",
                libc::SIGKILL => "SIGKILL",
                libc::SIGTERM => "SIGTERM",
                libc::SIGINT => "SIGINT",
                _ => "a signal",
            };
            format!("killed by {name} (signal {s})")
        }
        _ => status.to_string(),
    }
}

/// The last `error: …` line a `slam` child printed: its one-line report of what failed
/// (including the line its signal handler writes before it dies).
pub fn last_error(output: &str) -> Option<&str> {
    output
        .lines()
        .rev()
        .find_map(|l| l.strip_prefix("error: "))
        .map(str::trim)
}
