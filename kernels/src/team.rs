//! The threads of one network pass, waiting for its next layer in a spin loop instead of
//! sleeping.
//!
//! Why: rayon parks an idle worker after about 33 `yield_now` calls (some 11 us here), and a
//! network's layers end unevenly (one thread finishes its last unit while the other is still in
//! its own) or have a short serial stretch between them, so the helper slept before many layers
//! and the next one began alone while the kernel woke it: ResNet-152 at two threads made about
//! 150 voluntary context switches a frame, the small uni-modal network four. Inside
//! [`with_team`] the pool's other threads spin for the next layer's units (parking only after a
//! longer idle stretch) and claim them in runs of consecutive units, as rayon's halving does,
//! so that each keeps the weights or input rows of its neighbours in cache (one unit at a time,
//! alternating between the threads, was 15 % slower).

use std::cell::Cell;
use std::sync::atomic::{AtomicBool, AtomicPtr, AtomicUsize, Ordering::SeqCst};
use std::sync::{Condvar, Mutex};

/// One parallel loop: `units` calls of `run`, claimed in runs of consecutive units.
struct Job<'a> {
    run: &'a (dyn Fn(usize) + Sync),
    units: usize,
    next: AtomicUsize,
    finished: AtomicUsize,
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
    fn work(&self, threads: usize) {
        loop {
            // Runs of consecutive units, shrinking as the job ends (as rayon's halving keeps
            // each thread on neighbouring units, whose weights or input rows it has in cache).
            let left = self.units.saturating_sub(self.next.load(SeqCst));
            let size = (left / (2 * threads)).max(1);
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

/// What the pass's thread shares with its helpers: the current job (null between layers), a
/// count of the jobs published, the helpers inside a job, and the end of the pass.
struct Team {
    job: AtomicPtr<Job<'static>>,
    published: AtomicUsize,
    inside: AtomicUsize,
    done: AtomicBool,
    /// Threads of the team, the pass's own included.
    threads: usize,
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
}

/// Idle rounds (one `spin_loop` hint each, about 50 ns here) a helper spins before it parks:
/// the gaps between a pass's layers are a few microseconds, a serial stretch (a network's
/// head, the node between frames) is longer.
const SPIN_ROUNDS: u32 = 2000;

thread_local! {
    /// The team of the pass this thread runs, if any.
    static TEAM: Cell<*const Team> = const { Cell::new(std::ptr::null()) };
}

/// Runs `pass` on this thread with the rest of rayon's pool spinning, ready for the units of
/// [`run_units`]. With one thread, or inside another team's pass, it simply runs `pass`.
pub fn with_team<R>(pass: impl FnOnce() -> R + Send) -> R
where
    R: Send,
{
    let helpers = rayon::current_num_threads().saturating_sub(1);
    if helpers == 0 || !TEAM.get().is_null() {
        return pass();
    }
    let team = Team {
        job: AtomicPtr::new(std::ptr::null_mut()),
        published: AtomicUsize::new(0),
        inside: AtomicUsize::new(0),
        done: AtomicBool::new(false),
        threads: helpers + 1,
        parked: AtomicUsize::new(0),
        lock: Mutex::new(()),
        wake: Condvar::new(),
    };
    rayon::scope(|s| {
        for _ in 0..helpers {
            s.spawn(|_| help(&team));
        }
        /// Clears this thread's team and ends the helpers' loops, also if `pass` panics.
        struct Leave<'a>(&'a Team);
        impl Drop for Leave<'_> {
            fn drop(&mut self) {
                TEAM.set(std::ptr::null());
                self.0.done.store(true, SeqCst);
                self.0.wake_parked();
            }
        }
        TEAM.set(&team);
        let _leave = Leave(&team);
        pass()
    })
}

/// A helper's loop: every job published, until the pass ends.
fn help(team: &Team) {
    let (mut seen, mut idle) = (0, 0);
    while !team.done.load(SeqCst) {
        let published = team.published.load(SeqCst);
        if published == seen {
            idle += 1;
            if idle < SPIN_ROUNDS {
                std::hint::spin_loop();
                continue;
            }
            // Park until the next job or the end. Counted as parked before looking again, so
            // that a publisher either sees the count (and wakes it) or is seen here.
            let guard = team.lock.lock().unwrap_or_else(|e| e.into_inner());
            team.parked.fetch_add(1, SeqCst);
            let _guard = team
                .wake
                .wait_while(guard, |_| {
                    team.published.load(SeqCst) == seen && !team.done.load(SeqCst)
                })
                .unwrap_or_else(|e| e.into_inner());
            team.parked.fetch_sub(1, SeqCst);
            idle = 0;
            continue;
        }
        seen = published;
        idle = 0;
        team.inside.fetch_add(1, SeqCst);
        // Counted out again on the way out, also if a unit panics (the publisher waits for it).
        let _inside = LeaveOnDrop(&team.inside);
        let job = team.job.load(SeqCst);
        if !job.is_null() {
            // SAFETY: the publisher keeps the job alive until it has taken it back and no
            // helper is inside (`run_units`); this helper counted itself inside before
            // loading the pointer.
            unsafe { (*job).work(team.threads) };
        }
    }
}

/// Takes one from a count when dropped, also while unwinding from a panic.
struct LeaveOnDrop<'a>(&'a AtomicUsize);

impl Drop for LeaveOnDrop<'_> {
    fn drop(&mut self) {
        self.0.fetch_sub(1, SeqCst);
    }
}

/// Runs `run` on `0..units` with this thread's team, if it has one: returns false (nothing
/// run) where it has none.
pub(crate) fn run_units(units: usize, run: &(dyn Fn(usize) + Sync)) -> bool {
    let team = TEAM.get();
    if team.is_null() {
        return false;
    }
    // SAFETY: `with_team` set the pointer to its team, which outlives the pass on this thread.
    let team = unsafe { &*team };
    let job = Job {
        run,
        units,
        next: AtomicUsize::new(0),
        finished: AtomicUsize::new(0),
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
                // that this does not wait for helpers that may never come.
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
    let _take_back = TakeBack(team, &job);
    job.work(team.threads);
    true
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::AtomicU64;

    #[test]
    fn every_unit_runs_once_per_loop_on_the_team() {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(3)
            .build()
            .unwrap();
        let sums: Vec<AtomicU64> = (0..64).map(|_| AtomicU64::new(0)).collect();
        let threads = std::sync::Mutex::new(std::collections::HashSet::new());
        pool.install(|| {
            with_team(|| {
                for round in 0..500u64 {
                    let ran = run_units(sums.len(), &|u| {
                        let t = std::time::Instant::now();
                        while t.elapsed().as_micros() < 2 {
                            std::hint::spin_loop();
                        }
                        sums[u].fetch_add(round, SeqCst);
                        threads.lock().unwrap().insert(std::thread::current().id());
                    });
                    assert!(ran, "the pass has a team");
                }
                // Nested: a pass inside a pass runs on the outer team.
                assert!(with_team(|| run_units(4, &|_| ())));
            })
        });
        // A unit that panics, on the pass's thread or a helper: the panic comes out of the
        // pass (no thread waits forever), and the pool serves the next pass.
        for bad in [0, 40] {
            let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                pool.install(|| {
                    with_team(|| {
                        run_units(64, &|u| {
                            std::thread::sleep(std::time::Duration::from_micros(20));
                            assert!(u != bad, "unit {u} fails");
                        });
                    })
                })
            }));
            assert!(outcome.is_err(), "the panic reaches the caller");
        }
        let again = AtomicUsize::new(0);
        pool.install(|| {
            with_team(|| {
                run_units(10, &|_| {
                    again.fetch_add(1, SeqCst);
                })
            })
        });
        assert_eq!(again.load(SeqCst), 10);
        let want: u64 = (0..500).sum();
        assert!(sums.iter().all(|s| s.load(SeqCst) == want));
        assert!(!run_units(1, &|_| ()), "no team outside a pass");
        assert!(threads.lock().unwrap().len() >= 2, "the helpers took units");
    }
}
