//! How much memory a run may plan for: stages that multiply their state (a particle per map)
//! check their estimate against [`budget`] before they allocate it, and refuse a
//! configuration that cannot fit with a message instead of an allocation failure.

/// The budget when the machine's memory cannot be read (non-Unix systems): 8 GiB.
pub const FALLBACK_BUDGET: u64 = 8 << 30;

/// Bytes a run may plan to use for its maps: half the machine's physical memory, or half the
/// process's address-space limit (`RLIMIT_AS`, e.g. `ulimit -v`) when that is lower; the rest
/// is left to the other stages, the input and the system.
pub fn budget() -> u64 {
    let halves = [physical(), address_space_limit()];
    halves
        .into_iter()
        .flatten()
        .map(|b| b / 2)
        .min()
        .unwrap_or(FALLBACK_BUDGET)
}

#[cfg(unix)]
fn physical() -> Option<u64> {
    // SAFETY: sysconf only reads system configuration.
    let (pages, size) = unsafe {
        (
            libc::sysconf(libc::_SC_PHYS_PAGES),
            libc::sysconf(libc::_SC_PAGESIZE),
        )
    };
    (pages > 0 && size > 0).then(|| pages as u64 * size as u64)
}

#[cfg(unix)]
#[allow(clippy::unnecessary_cast)] // rlim_t is not u64 on every Unix
fn address_space_limit() -> Option<u64> {
    let mut r = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: getrlimit writes the struct it is given.
    let ok = unsafe { libc::getrlimit(libc::RLIMIT_AS, &mut r) } == 0;
    (ok && r.rlim_cur != libc::RLIM_INFINITY).then_some(r.rlim_cur as u64)
}

#[cfg(not(unix))]
fn physical() -> Option<u64> {
    None
}

#[cfg(not(unix))]
fn address_space_limit() -> Option<u64> {
    None
}

/// Hands the memory freed into the allocator's heap back to the system, where the allocator
/// keeps it otherwise: a map store that frees most of itself at the end of input (a particle
/// set keeping only its best particle) then makes room for the output map's raster and
/// images instead of the run's peak growing by them. glibc's `malloc_trim`; elsewhere nothing.
pub fn return_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: malloc_trim only releases free heap pages; it is safe at any time.
    unsafe {
        libc::malloc_trim(0);
    }
}

/// A byte count for messages: `12.3 GiB`, `456 MiB`.
pub fn human(bytes: u64) -> String {
    let gib = bytes as f64 / (1u64 << 30) as f64;
    if gib >= 1.0 {
        format!("{gib:.1} GiB")
    } else {
        format!("{:.0} MiB", bytes as f64 / (1u64 << 20) as f64)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_budget_is_positive_and_below_physical_memory() {
        let b = budget();
        assert!(b > 0);
        if let Some(p) = physical() {
            assert!(b <= p / 2, "{b} of {p}");
        }
        assert_eq!(human(3 << 29), "1.5 GiB");
        assert_eq!(human(300 << 20), "300 MiB");
    }
}
