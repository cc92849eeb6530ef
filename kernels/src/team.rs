//! The threads of one network pass: the pass runs on its caller's thread, and a few helper
//! threads of our own wait for each next layer's units in a spin loop instead of sleeping.
//!
//! Why: waking a sleeping thread takes 25-350 us on this 2-vCPU virtual machine (measured with
//! `rayon::join` from outside the pool: its second closure started after 131 us at the median
//! when called back to back, 348 us after a 30 ms pause), against 1.3 ms for the whole small
//! uni-modal network. Rayon parks an idle worker after about 11 us, and a pass handed to the
//! pool from outside waits on a lock for its end: two or three such wake-ups a pass, and one
//! before many layers (a layer's threads end unevenly). Here the caller never sleeps, and the
//! helpers spin between layers and for a while after a pass (parking only after a longer idle
//! stretch), claiming units in runs of consecutive units, as rayon's halving does, so that
//! each keeps the weights or input rows of its neighbours in cache (one unit at a time,
//! alternating between the threads, was 15 % slower).

use std::any::Any;
use std::cell::Cell;
use std::sync::atomic::{AtomicBool, AtomicPtr, AtomicUsize, Ordering::SeqCst};
use std::sync::{Condvar, Mutex, OnceLock};

/// One parallel loop: `units` calls of `run`, claimed in runs of consecutive units by the
/// leader and the first `threads - 1` helpers.
struct Job<'a> {
    run: &'a (dyn Fn(usize) + Sync),
    units: usize,
    threads: usize,
    next: AtomicUsize,
    finished: AtomicUsize,
    /// The first panic of a helper's unit, raised again on the leader's thread.
    panic: Mutex<Option<Box<dyn Any + Send>>>,
}

/// Adds `.1` to a count when dropped, also while unwinding from a panic.
struct CountOnDrop<'a>(&'a AtomicUsize, usize);

impl Drop for CountOnDrop<'_> {
    fn drop(&mut self) {
        self.0.fetch_add(self.1, SeqCst);
    }
}

impl Job<'_> {
    /// Claims and runs units until none is left, counting them finished a run at a time (one
    /// shared counter update per unit cost more than the input split's tiny units themselves).
    /// A run whose unit panics still counts as finished, so that nobody waits for it forever
    /// (the panic goes on up).
    fn work(&self) {
        loop {
            // Runs of consecutive units, shrinking as the job ends (as rayon's halving keeps
            // each thread on neighbouring units, whose weights or input rows it has in cache).
            let left = self.units.saturating_sub(self.next.load(SeqCst));
            let size = (left / (2 * self.threads)).max(1);
            let first = self.next.fetch_add(size, SeqCst);
            if first >= self.units {
                return;
            }
            let end = (first + size).min(self.units);
            let _finished = CountOnDrop(&self.finished, end - first);
            (first..end).for_each(self.run);
        }
    }
}

/// What a pass's leader shares with the helpers: the current job (null between layers), a
/// count of the jobs published, the helpers inside a job, and where idle helpers park.
struct Team {
    /// Set while a pass leads the team (one pass at a time; the others run without it).
    leader: AtomicBool,
    job: AtomicPtr<Job<'static>>,
    published: AtomicUsize,
    inside: AtomicUsize,
    /// Helper threads started so far (they live as long as the process).
    helpers: Mutex<usize>,
    /// Helpers that stopped spinning and wait on `wake` (after [`SPIN_ROUNDS`] idle rounds).
    parked: AtomicUsize,
    lock: Mutex<()>,
    wake: Condvar,
}

impl Team {
    /// Wakes the parked helpers, if any (the common case costs one load).
    fn wake_parked(&self) {
        if self.parked.load(SeqCst) > 0 {
            let _guard = self.lock.lock().unwrap_or_else(|e| e.into_inner());
            self.wake.notify_all();
        }
    }

    /// Starts helpers until there are `count`.
    fn start_helpers(&'static self, count: usize) {
        let mut started = self.helpers.lock().unwrap_or_else(|e| e.into_inner());
        while *started < count {
            let index = *started;
            let spawned = std::thread::Builder::new()
                .name(format!("grasp-team-{}", index + 1))
                .spawn(move || help(self, index));
            if spawned.is_err() {
                break; // fewer helpers: the passes run on those there are
            }
            *started += 1;
        }
    }
}

/// Idle rounds (one `spin_loop` hint each, about 50 ns here) a helper spins before it parks:
/// the gaps between a pass's layers are a few microseconds, between two passes run back to
/// back some tens; a longer pause (a node between frames) ends in the kernel.
const SPIN_ROUNDS: u32 = 4000;

fn team() -> &'static Team {
    static TEAM: OnceLock<Team> = OnceLock::new();
    TEAM.get_or_init(|| Team {
        leader: AtomicBool::new(false),
        job: AtomicPtr::new(std::ptr::null_mut()),
        published: AtomicUsize::new(0),
        inside: AtomicUsize::new(0),
        helpers: Mutex::new(0),
        parked: AtomicUsize::new(0),
        lock: Mutex::new(()),
        wake: Condvar::new(),
    })
}

thread_local! {
    /// The threads of the pass this thread leads (0: it leads none).
    static LEADING: Cell<usize> = const { Cell::new(0) };
}

/// Runs `pass` on this thread with as many helpers as rayon's pool has threads besides one,
/// spinning and ready for the units of [`run_units`]. With one thread, on one of rayon's
/// threads (whose pool may be busy with other work), inside another pass, or while another
/// thread leads the team, it simply runs `pass` (its loops then run on rayon).
pub fn with_team<R>(pass: impl FnOnce() -> R) -> R {
    with_team_of(rayon::current_num_threads(), pass)
}

/// [`with_team`] with `threads` threads in all.
fn with_team_of<R>(threads: usize, pass: impl FnOnce() -> R) -> R {
    let team = team();
    if threads < 2
        || rayon::current_thread_index().is_some()
        || LEADING.get() > 0
        || team.leader.swap(true, SeqCst)
    {
        return pass();
    }
    /// Gives the team up, also if `pass` panics.
    struct Leave(&'static Team);
    impl Drop for Leave {
        fn drop(&mut self) {
            LEADING.set(0);
            self.0.leader.store(false, SeqCst);
        }
    }
    let _leave = Leave(team);
    team.start_helpers(threads - 1);
    let helpers = *team.helpers.lock().unwrap_or_else(|e| e.into_inner());
    LEADING.set(1 + helpers.min(threads - 1));
    // Helpers parked since the last pass start now; the pass's first units do not wait.
    team.wake_parked();
    pass()
}

/// A helper's loop: every job published, for the life of the process.
fn help(team: &Team, index: usize) {
    let (mut seen, mut idle) = (0, 0);
    loop {
        let published = team.published.load(SeqCst);
        if published == seen {
            idle += 1;
            if idle < SPIN_ROUNDS {
                std::hint::spin_loop();
                continue;
            }
            // Park until the next job. Counted as parked before looking again, so that a
            // publisher either sees the count (and wakes it) or is seen here.
            let guard = team.lock.lock().unwrap_or_else(|e| e.into_inner());
            team.parked.fetch_add(1, SeqCst);
            let _guard = team
                .wake
                .wait_while(guard, |_| team.published.load(SeqCst) == seen)
                .unwrap_or_else(|e| e.into_inner());
            team.parked.fetch_sub(1, SeqCst);
            idle = 0;
            continue;
        }
        seen = published;
        idle = 0;
        team.inside.fetch_add(1, SeqCst);
        let job = team.job.load(SeqCst);
        if !job.is_null() {
            // SAFETY: the leader keeps the job alive until it has taken it back and no helper
            // is inside (`run_units`); this helper counted itself inside before loading it.
            let job = unsafe { &*job };
            if index + 1 < job.threads {
                let ran = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| job.work()));
                if let Err(payload) = ran {
                    let mut first = job.panic.lock().unwrap_or_else(|e| e.into_inner());
                    first.get_or_insert(payload);
                }
            }
        }
        team.inside.fetch_sub(1, SeqCst);
    }
}

/// Runs `run` on `0..units` with the team of the pass this thread leads, if any: returns false
/// (nothing run) where it leads none. A helper's panic is raised again here.
pub(crate) fn run_units(units: usize, run: &(dyn Fn(usize) + Sync)) -> bool {
    let threads = LEADING.get();
    if threads == 0 {
        return false;
    }
    let team = team();
    let job = Job {
        run,
        units,
        threads,
        next: AtomicUsize::new(0),
        finished: AtomicUsize::new(0),
        panic: Mutex::new(None),
    };
    // The helpers see the job only between this store and the one below, and this thread
    // waits for any inside to leave before the job goes out of scope.
    let shared = &job as *const Job<'_> as *mut Job<'static>;
    team.job.store(shared, SeqCst);
    team.published.fetch_add(1, SeqCst);
    team.wake_parked();
    /// Takes the job back once every unit has finished and no helper is inside: on return,
    /// and while unwinding from a panic of this thread's unit.
    struct TakeBack<'a>(&'a Team, &'a Job<'a>);
    impl Drop for TakeBack<'_> {
        fn drop(&mut self) {
            let (team, job) = (self.0, self.1);
            if std::thread::panicking() {
                // The units nobody has claimed yet are given up (counted as finished), so
                // that this does not wait for them.
                let claimed = job.next.swap(usize::MAX / 2, SeqCst);
                if claimed < job.units {
                    job.finished.fetch_add(job.units - claimed, SeqCst);
                }
            }
            while job.finished.load(SeqCst) < job.units {
                std::hint::spin_loop();
            }
            team.job.store(std::ptr::null_mut(), SeqCst);
            while team.inside.load(SeqCst) > 0 {
                std::hint::spin_loop();
            }
        }
    }
    {
        let _take_back = TakeBack(team, &job);
        job.work();
    }
    let helper_panic = job.panic.lock().unwrap_or_else(|e| e.into_inner()).take();
    if let Some(payload) = helper_panic {
        std::panic::resume_unwind(payload);
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::AtomicU64;

    #[test]
    fn every_unit_runs_once_per_loop_on_the_team() {
        let sums: Vec<AtomicU64> = (0..64).map(|_| AtomicU64::new(0)).collect();
        let threads = Mutex::new(std::collections::HashSet::new());
        let spin = |micros: u128| {
            let t = std::time::Instant::now();
            while t.elapsed().as_micros() < micros {
                std::hint::spin_loop();
            }
        };
        with_team_of(3, || {
            for round in 0..500u64 {
                // Now and then a pause long enough for the helpers to park.
                if round % 100 == 99 {
                    std::thread::sleep(std::time::Duration::from_millis(2));
                }
                let ran = run_units(sums.len(), &|u| {
                    spin(2);
                    sums[u].fetch_add(round, SeqCst);
                    threads.lock().unwrap().insert(std::thread::current().id());
                });
                assert!(ran, "the pass leads the team");
            }
            // Nested: a pass inside a pass runs on the outer team.
            assert!(with_team_of(3, || run_units(4, &|_| ())));
            // Another thread's pass meanwhile runs without it.
            std::thread::scope(|s| {
                s.spawn(|| assert!(!with_team_of(3, || run_units(4, &|_| ()))));
            });
        });
        let want: u64 = (0..500).sum();
        assert!(sums.iter().all(|s| s.load(SeqCst) == want));
        assert!(!run_units(1, &|_| ()), "no team outside a pass");
        assert!(threads.lock().unwrap().len() >= 2, "the helpers took units");
        // A unit that panics, on the leader or on a helper: the panic comes out of the pass
        // (no thread waits forever), and the team serves the next pass.
        let leader = std::thread::current().id();
        for on_leader in [true, false] {
            let fired = AtomicBool::new(false);
            let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                with_team_of(2, || {
                    run_units(64, &|u| {
                        spin(200);
                        let here = (std::thread::current().id() == leader) == on_leader;
                        assert!(!here || fired.swap(true, SeqCst), "unit {u} fails");
                    });
                })
            }));
            assert!(
                outcome.is_err(),
                "the panic (leader: {on_leader}) reaches the caller"
            );
        }
        let again = AtomicUsize::new(0);
        with_team_of(2, || {
            run_units(10, &|_| {
                again.fetch_add(1, SeqCst);
            })
        });
        assert_eq!(again.load(SeqCst), 10);
    }
}
