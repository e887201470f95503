//! How `slam` fails: one line on stderr, and an exit status that says what kind of failure it
//! was, so that scripts and sweeps can tell a bad command line from a bad log or a broken
//! plugin.

use std::sync::Mutex;

/// The exit statuses, as `slam --help` documents them.
pub const EXIT_RUNTIME: u8 = 1;
pub const EXIT_USAGE: u8 = 2;
pub const EXIT_PLUGIN: u8 = 3;
pub const EXIT_INTERNAL: u8 = 4;

/// The `--help` text that documents them.
pub const EXIT_STATUS_HELP: &str = "\
Exit status:
  0  success
  1  the work failed: an input, pipeline or output file is wrong or missing, a run failed,
     a plugin does not conform (`slam conformance`)
  2  usage: the command line is wrong
  3  a plugin failed inside its own code during a run (an error or panic; the message names
     the plugin and the scan)
  4  an internal error of slam itself (a bug: the message names what it was doing)";

/// A failed command.
#[derive(Debug)]
pub enum Failure {
    /// Work that could not be done (status 1).
    Runtime(String),
    /// A wrong command line that clap cannot see, e.g. a malformed value parsed later
    /// (status 2).
    Usage(String),
    /// A plugin failed during a run (status 3).
    Plugin(String),
}

impl Failure {
    pub fn status(&self) -> u8 {
        match self {
            Failure::Runtime(_) => EXIT_RUNTIME,
            Failure::Usage(_) => EXIT_USAGE,
            Failure::Plugin(_) => EXIT_PLUGIN,
        }
    }

    pub fn message(&self) -> &str {
        match self {
            Failure::Runtime(m) | Failure::Usage(m) | Failure::Plugin(m) => m,
        }
    }
}

impl From<String> for Failure {
    fn from(m: String) -> Self {
        Failure::Runtime(m)
    }
}

/// The last panic's message and place, kept by the hook for the one-line report.
static LAST_PANIC: Mutex<Option<String>> = Mutex::new(None);

/// Keeps each panic's message and location instead of printing them (plugin panics are
/// caught and reported as errors that name the plugin); `verbose` also prints them.
pub fn install_panic_hook(verbose: bool) {
    let default = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let msg = slam_core::error::panic_message(info.payload());
        let at = info
            .location()
            .map(|l| format!(" at {}:{}", l.file(), l.line()))
            .unwrap_or_default();
        if let Ok(mut last) = LAST_PANIC.lock() {
            *last = Some(format!("{msg}{at}"));
        }
        if verbose {
            default(info);
        }
    }));
}

/// The message of the panic that unwound to `main`, for its one line.
pub fn last_panic() -> String {
    LAST_PANIC
        .lock()
        .ok()
        .and_then(|l| l.clone())
        .unwrap_or_else(|| "a panic without a message".to_owned())
}

/// Runs a command to its exit status and the one line that reports a failure: its error, or
/// for a panic that unwound this far (a bug of slam, not of a plugin: those are caught where
/// they are called) the panic's message and place, and what the command was doing.
pub fn conclude(
    activity: &str,
    version: &str,
    command: impl FnOnce() -> Result<(), Failure>,
) -> (u8, Option<String>) {
    match std::panic::catch_unwind(std::panic::AssertUnwindSafe(command)) {
        Ok(Ok(())) => (0, None),
        Ok(Err(f)) => (f.status(), Some(format!("error: {}", f.message()))),
        Err(_) => (
            EXIT_INTERNAL,
            Some(format!(
                "error: internal error while {activity}: {} (slam {version}; please report it)",
                last_panic()
            )),
        ),
    }
}

/// What the command is doing, for the line printed when the process dies of a signal.
static ACTIVITY: std::sync::atomic::AtomicPtr<String> =
    std::sync::atomic::AtomicPtr::new(std::ptr::null_mut());

/// When the process dies of a signal (a plugin that calls `abort()`, a hang ended by
/// `SIGTERM` or Ctrl-C), prints one line naming the plugin call in progress, then dies of the
/// signal as it would have: the exit status stays the signal's.
pub fn report_deaths_by_signal(activity: String) {
    ACTIVITY.store(
        Box::leak(Box::new(activity)),
        std::sync::atomic::Ordering::SeqCst,
    );
    for sig in [
        libc::SIGABRT,
        libc::SIGILL,
        libc::SIGFPE,
        libc::SIGTERM,
        libc::SIGINT,
    ] {
        // SAFETY: a plain sigaction with a handler that only calls async-signal-safe
        // functions (write, raise); SA_RESETHAND puts the default action back first.
        unsafe {
            let mut action: libc::sigaction = std::mem::zeroed();
            action.sa_sigaction = on_fatal_signal as *const () as libc::sighandler_t;
            action.sa_flags = libc::SA_RESETHAND;
            libc::sigemptyset(&mut action.sa_mask);
            libc::sigaction(sig, &action, std::ptr::null_mut());
        }
    }
}

extern "C" fn on_fatal_signal(sig: libc::c_int) {
    let what: &[u8] = match sig {
        libc::SIGABRT => b"aborted (SIGABRT)",
        libc::SIGILL => b"died of an illegal instruction (SIGILL)",
        libc::SIGFPE => b"died of an arithmetic fault (SIGFPE)",
        libc::SIGTERM => b"was terminated (SIGTERM)",
        libc::SIGINT => b"was interrupted (SIGINT)",
        _ => b"died of a signal",
    };
    // No allocation here: the line is assembled in a fixed buffer.
    let mut line = [0u8; 1024];
    let mut n = 0;
    let mut push = |bytes: &[u8]| {
        let k = bytes.len().min(line.len() - 1 - n);
        line[n..n + k].copy_from_slice(&bytes[..k]);
        n += k;
    };
    push(b"\nerror: slam ");
    push(what);
    match slam_engine::crash::current_plugin() {
        Some(p) => {
            push(b" inside ");
            push(p.as_bytes());
        }
        None => push(b" outside any plugin call"),
    }
    let activity = ACTIVITY.load(std::sync::atomic::Ordering::SeqCst);
    if !activity.is_null() {
        push(b", ");
        // SAFETY: ACTIVITY only holds null or a leaked String.
        push(unsafe { (*activity).as_bytes() });
    }
    push(b"\n");
    // SAFETY: write(2) and raise(3) are async-signal-safe; the default action is back
    // (SA_RESETHAND), so the raised signal ends the process once the handler returns.
    unsafe {
        libc::write(2, line.as_ptr().cast(), n);
        libc::raise(sig);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_way_a_command_ends_is_one_line_and_its_status() {
        install_panic_hook(false);
        assert_eq!(conclude("testing", "0.0", || Ok(())), (0, None));
        let (s, l) = conclude("testing", "0.0", || Err(Failure::Usage("bad flag".into())));
        assert_eq!((s, l.as_deref()), (EXIT_USAGE, Some("error: bad flag")));
        let (s, _) = conclude("testing", "0.0", || Err(Failure::Plugin("x".into())));
        assert_eq!(s, EXIT_PLUGIN);
        let (s, _) = conclude("testing", "0.0", || Err("no file".to_owned().into()));
        assert_eq!(s, EXIT_RUNTIME);
        // A panic of slam's own code: one line with what it was doing and where it broke.
        let (s, l) = conclude("reading LOG", "0.0", || {
            let v: Vec<u8> = Vec::new();
            let i = v.len() + 3;
            let _ = v[i];
            Ok(())
        });
        let l = l.unwrap();
        assert_eq!(s, EXIT_INTERNAL);
        assert!(
            l.starts_with("error: internal error while reading LOG: index out of bounds")
                && l.contains("failure.rs:")
                && l.lines().count() == 1,
            "{l}"
        );
    }
}
