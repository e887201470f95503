//! Background constraint search (Cartographer's `ConstraintBuilder2D` thread pool), kept
//! deterministic.
//!
//! A step's candidate pairs are sampled on the caller's thread into a [`Batch`] that owns
//! everything a match reads (the submap's precomputation stack and grid, the node's cloud, the
//! initial pose as known at that step). The batches of several steps are handed to a shared
//! background pool together ([`release`]), their pairs ordered by submap for the caches' sake.
//! Local SLAM goes on while the pool matches. Nothing reads a loop closure before the next
//! pose graph is built, so the store joins its batches there ([`Batch::wait`]), in the order they
//! were sampled, and places their constraints where the synchronous search would have put
//! them: the outcome is bit-identical to matching in place, whatever the threads or timing.
//!
//! The joining thread matches the pairs no worker has claimed yet itself, so a join never waits
//! on queued work, only on matches already running elsewhere: no deadlock on a one-thread pool.

use std::panic::{AssertUnwindSafe, catch_unwind, resume_unwind};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex, OnceLock};

use slam_core::Pose2;
use slam_core::grid::TiledGrid;
use slam_core::loop_closure::{LoopClosure, PreparedMaps};
use slam_core::stages::{CloudPoint, MatchContext};

/// One candidate pair, with owned (shared) inputs.
pub(crate) struct PairTask {
    pub node: usize,
    pub submap: usize,
    /// What the loop closure's steps precomputed over the finished submap.
    pub prepared: Arc<PreparedMaps>,
    /// The finished submap's grid.
    pub grid: Arc<TiledGrid>,
    pub points: Arc<Vec<CloudPoint>>,
    /// The submap frame in the local frame (the grid's frame).
    pub submap_local: Pose2,
    /// Initial node pose in the grid's frame, from the global poses at sampling time.
    pub initial: Pose2,
    /// Pure localization's global search: the submap's whole-extent stack and its score
    /// gate; the loop closure then matches from the pose it found.
    pub global: Option<(Arc<crate::FullSubmapSearch>, f64)>,
}

/// The outcome of matching a pair: the node pose in the submap frame when the search passed
/// the loop closure's gate, and how many poses the search scored either way.
#[derive(Clone, Copy, Debug)]
pub(crate) struct PairMatch {
    pub node: usize,
    pub submap: usize,
    pub relative: Option<Pose2>,
    pub evaluations: u64,
}

/// A match's outcome, or the message of a panic or error inside it.
type Outcome = Result<PairMatch, String>;

/// How a pair is matched: [`match_pair`], or a stand-in in tests.
pub(crate) type MatchFn = fn(&PairTask, &LoopClosure) -> Result<PairMatch, String>;

/// The pairs of one step, matched by whichever thread claims them first.
pub(crate) struct Batch {
    tasks: Vec<PairTask>,
    loop_closure: Arc<LoopClosure>,
    run: MatchFn,
    claimed: Vec<AtomicBool>,
    results: Vec<OnceLock<Outcome>>,
    /// Matches not finished yet, and the signal when none are left.
    unfinished: Mutex<usize>,
    all_done: Condvar,
}

impl Batch {
    /// A batch no worker sees until [`release`]d; [`Batch::wait`] matches whatever is left.
    pub fn new(tasks: Vec<PairTask>, loop_closure: Arc<LoopClosure>) -> Arc<Batch> {
        Self::with_match(tasks, loop_closure, match_pair)
    }

    /// [`Batch::new`] with another match function, for tests.
    pub(crate) fn with_match(
        tasks: Vec<PairTask>,
        loop_closure: Arc<LoopClosure>,
        run: MatchFn,
    ) -> Arc<Batch> {
        let n = tasks.len();
        Arc::new(Batch {
            tasks,
            loop_closure,
            run,
            claimed: (0..n).map(|_| AtomicBool::new(false)).collect(),
            results: (0..n).map(|_| OnceLock::new()).collect(),
            unfinished: Mutex::new(n),
            all_done: Condvar::new(),
        })
    }

    /// Matches pair `i` unless another thread has claimed it; whether it ran here.
    fn run_one(&self, i: usize) -> bool {
        if self.claimed[i].swap(true, Ordering::Relaxed) {
            return false;
        }
        let task = &self.tasks[i];
        // A panic is kept and raised again on the joining thread, where the engine reports it
        // as the plugin's error; a panic on a pool thread would abort the process.
        // An error is raised the same way: the join has no other path to the engine.
        let outcome = catch_unwind(AssertUnwindSafe(|| (self.run)(task, &self.loop_closure)))
            .map_err(|p| slam_core::error::panic_message(&*p))
            .and_then(|r| r);
        if self.results[i].set(outcome).is_err() {
            unreachable!("pair {i} claimed twice");
        }
        let mut left = self.unfinished.lock().unwrap_or_else(|e| e.into_inner());
        *left -= 1;
        if *left == 0 {
            self.all_done.notify_all();
        }
        true
    }

    /// Matches the unclaimed pairs here, waits for the rest, and returns every pair's outcome
    /// in pair order. A panic inside a match is raised again here.
    pub fn wait(&self) -> Vec<PairMatch> {
        for i in 0..self.tasks.len() {
            self.run_one(i);
        }
        let mut left = self.unfinished.lock().unwrap_or_else(|e| e.into_inner());
        while *left > 0 {
            left = self.all_done.wait(left).unwrap_or_else(|e| e.into_inner());
        }
        drop(left);
        let mut out = Vec::new();
        for r in &self.results {
            match r.get().expect("every pair finished") {
                Ok(m) => out.push(*m),
                Err(msg) => resume_unwind(Box::new(msg.clone())),
            }
        }
        out
    }
}

impl std::fmt::Debug for Batch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Batch of {} pairs", self.tasks.len())
    }
}

/// Hands the pairs of `batches` to the pool, ordered by submap and then node, so that a
/// worker's consecutive matches read the same precomputation stack around nearby poses,
/// which its caches still hold. Only the order of the matches changes, never a result: each
/// pair's outcome lands in its batch's slot, and a batch is joined in pair order.
pub(crate) fn release(batches: &[Arc<Batch>]) {
    let mut order: Vec<(usize, usize)> = batches
        .iter()
        .enumerate()
        .flat_map(|(b, batch)| (0..batch.tasks.len()).map(move |i| (b, i)))
        .collect();
    if order.is_empty() {
        return;
    }
    order.sort_by_key(|&(b, i)| (batches[b].tasks[i].submap, batches[b].tasks[i].node));
    let queue = Arc::new(Queue {
        batches: batches.to_vec(),
        order,
        next: AtomicUsize::new(0),
    });
    let pool = pool();
    // One small job per pair: a worker is never tied to a queue for long.
    for _ in 0..queue.order.len() {
        let q = Arc::clone(&queue);
        pool.spawn(move || q.run_next());
    }
}

/// Released pairs in the order workers take them.
struct Queue {
    batches: Vec<Arc<Batch>>,
    order: Vec<(usize, usize)>,
    next: AtomicUsize,
}

impl Queue {
    /// Matches the next pair no thread has claimed (a joining thread may have taken some).
    fn run_next(&self) {
        loop {
            let k = self.next.fetch_add(1, Ordering::Relaxed);
            let Some(&(b, i)) = self.order.get(k) else {
                return;
            };
            if self.batches[b].run_one(i) {
                return;
            }
        }
    }
}

/// The loop closure's search, gate and refinement (`ConstraintBuilder2D::ComputeConstraint`),
/// the pair named by its node and submap for matchers that draw.
///
/// A global pair (pure localization, start not known) is first searched over the whole
/// submap at every heading (`FastCorrelativeScanMatcher2D::MatchFullSubmap`), gated by its
/// own score; the loop closure then searches, gates and refines from the pose found, as from
/// any guess, so a global constraint passes the same gates as a local one.
pub(crate) fn match_pair(t: &PairTask, lc: &LoopClosure) -> Result<PairMatch, String> {
    let ctx = MatchContext {
        step: t.node as u64,
        hypothesis: t.submap as u32,
    };
    let mut initial = t.initial;
    let mut evaluations = 0;
    if let Some((full, min_score)) = &t.global {
        let points: Vec<(f64, f64)> = t.points.iter().map(|p| (p.x, p.y)).collect();
        let options = slam_scanmatch::branch_and_bound::BnbOptions {
            linear_search_window: full.half_width,
            angular_search_window: std::f64::consts::PI,
            min_score: *min_score,
        };
        let (found, n) = slam_scanmatch::branch_and_bound::search_bnb(
            &full.stack,
            &points,
            &full.center,
            &options,
        );
        evaluations += n;
        match found {
            Some(m) if !points.is_empty() && m.score > *min_score => initial = m.pose,
            _ => {
                return Ok(PairMatch {
                    node: t.node,
                    submap: t.submap,
                    relative: None,
                    evaluations,
                });
            }
        }
    }
    let m = lc
        .match_cloud(&t.points, &t.grid.view(), &t.prepared, &initial, &ctx)
        .map_err(|e| e.0)?;
    Ok(PairMatch {
        node: t.node,
        submap: t.submap,
        relative: m.pose.map(|p| t.submap_local.between(&p)),
        evaluations: evaluations + m.evaluations,
    })
}

/// The pool shared by every submap graph of the process, as many threads as the rayon pool
/// of the first caller (so a run limited to N threads keeps N background threads). Its threads
/// run at a lower priority: where local SLAM is the longer path (ACES) the engine's thread
/// keeps its core, and where the search is (FR079, Intel) it gets every cycle left over.
fn pool() -> &'static rayon::ThreadPool {
    static POOL: OnceLock<rayon::ThreadPool> = OnceLock::new();
    POOL.get_or_init(|| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(rayon::current_num_threads())
            .thread_name(|i| format!("submap-constraints-{i}"))
            .start_handler(|_| lower_priority())
            .build()
            .expect("the constraint-search thread pool could not start")
    })
}

/// Lowers the calling thread's scheduling priority (nice +5). Linux schedules threads
/// individually, so this touches no other thread; elsewhere it does nothing. Only timing
/// depends on it, never a result.
fn lower_priority() {
    #[cfg(target_os = "linux")]
    // SAFETY: plain system calls on the calling thread's own id; a failure only leaves the
    // priority as it was.
    unsafe {
        let tid = libc::syscall(libc::SYS_gettid) as libc::id_t;
        let now = libc::getpriority(libc::PRIO_PROCESS, tid);
        libc::setpriority(libc::PRIO_PROCESS, tid, (now + 5).min(19));
    }
}
