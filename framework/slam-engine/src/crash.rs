//! Which plugin call is in progress, for the one line `slam` prints when the process dies of a
//! signal (a plugin that calls `abort()`, a hang ended by `SIGTERM`): a caught panic or error
//! names its plugin by itself, a death by signal cannot.
//!
//! Labels are interned (a few per pipeline, kept for the process's life) so that the current
//! one is a single atomic pointer, which a signal handler can read.

use std::cell::Cell;
use std::sync::Mutex;
use std::sync::atomic::{AtomicPtr, Ordering};

static CURRENT: AtomicPtr<String> = AtomicPtr::new(std::ptr::null_mut());
static INTERNED: Mutex<Vec<&'static String>> = Mutex::new(Vec::new());

/// Labels a thread remembers by address: a run's stage calls cycle through one label per
/// stage kind (the labels of a run do not move), so each finds its label here without the
/// lock.
const CACHED: usize = 8;

type CacheEntry = (*const u8, usize, *const String);

thread_local! {
    static CACHE: Cell<([CacheEntry; CACHED], usize)> =
        const { Cell::new(([(std::ptr::null(), 0, std::ptr::null()); CACHED], 0)) };
}

fn intern(label: &str) -> &'static String {
    let (entries, next) = CACHE.with(Cell::get);
    for &(ptr, len, hit) in &entries {
        if ptr == label.as_ptr() && len == label.len() && !hit.is_null() {
            // SAFETY: `hit` came from a leaked, never-freed String.
            let s = unsafe { &*hit };
            // The address may have been reused by another label since.
            if s == label {
                return s;
            }
        }
    }
    let mut all = INTERNED.lock().unwrap_or_else(|e| e.into_inner());
    let s = match all.iter().find(|s| s.as_str() == label) {
        Some(s) => *s,
        None => {
            let s: &'static String = Box::leak(Box::new(label.to_owned()));
            all.push(s);
            s
        }
    };
    let mut entries = entries;
    entries[next] = (label.as_ptr(), label.len(), s as *const String);
    CACHE.with(|c| c.set((entries, (next + 1) % CACHED)));
    s
}

/// Marks a plugin call as in progress until dropped (nested calls restore the outer one).
pub struct InPlugin {
    outer: *mut String,
}

impl InPlugin {
    pub fn enter(label: &str) -> InPlugin {
        let s = intern(label) as *const String as *mut String;
        InPlugin {
            outer: CURRENT.swap(s, Ordering::SeqCst),
        }
    }
}

impl Drop for InPlugin {
    fn drop(&mut self) {
        CURRENT.store(self.outer, Ordering::SeqCst);
    }
}

/// The plugin call in progress ("scan matcher plugin `x`"), if any. One atomic load of a
/// never-freed string: safe to call from a signal handler.
pub fn current_plugin() -> Option<&'static str> {
    let p = CURRENT.load(Ordering::SeqCst);
    // SAFETY: CURRENT only ever holds null or a leaked String.
    (!p.is_null()).then(|| unsafe { (*p).as_str() })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_current_plugin_is_the_innermost_call_in_progress() {
        assert_eq!(current_plugin(), None);
        let outer = String::from("map store plugin `single`");
        {
            let _a = InPlugin::enter(&outer);
            assert_eq!(current_plugin(), Some("map store plugin `single`"));
            {
                let _b = InPlugin::enter("scan matcher plugin `monte_carlo`");
                assert_eq!(current_plugin(), Some("scan matcher plugin `monte_carlo`"));
            }
            assert_eq!(current_plugin(), Some("map store plugin `single`"));
        }
        assert_eq!(current_plugin(), None);
        // The same text interns once.
        assert!(std::ptr::eq(
            intern(&outer),
            intern("map store plugin `single`")
        ));
    }
}
