//! Independent simulations side by side: one per worker thread, each worker on a private
//! one-thread rayon pool, so a run inside takes the solver's single-thread path (its team is
//! sized by the pool it runs in). Two runs on two cores then use both cores fully; two runs
//! with a two-thread team each would put four threads on two cores, the helpers spinning
//! for rows their partners' descheduled threads hold.
//!
//! Workers take the next index as they come free (runs of a calibration differ in cost by 4×,
//! so fixed chunks leave cores idle). Results are handed over on the calling thread, in index
//! order (`run_ordered`: what is recorded from them does not depend on the thread count or on
//! timing) or as they are done (`run_as_done`: for large results whose use is
//! order-independent, such as an ensemble member's grids added to integer counts).

use std::cell::Cell;
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::mpsc;

thread_local! {
    /// This thread is a batch worker: a batch started inside it runs on it, one item at a time.
    static IN_BATCH: Cell<bool> = const { Cell::new(false) };
}

/// Runs `work(i)` for every i in `0..n` on as many worker threads as the current rayon pool
/// has (at most `n`), and gives each result to `done(i, result)` on the calling thread in
/// index order, as soon as every earlier one has been given (results that come early wait, so
/// keep them small). When `done` returns an error the workers take no new index; the error is
/// returned once the running items have finished. With one thread, or inside a worker of
/// another batch, the items run here in order.
pub fn run_ordered<R, E>(
    n: usize,
    work: impl Fn(usize) -> R + Sync,
    done: impl FnMut(usize, R) -> Result<(), E>,
) -> Result<(), E>
where
    R: Send,
{
    run(n, work, done, true)
}

/// `run_ordered`, but each result is given as soon as it is done, whatever its index: for
/// results too large to hold back (a member's grids) whose use does not depend on the order
/// (integer counts). Besides the one `done` is taking, at most one result per worker waits.
pub fn run_as_done<R, E>(
    n: usize,
    work: impl Fn(usize) -> R + Sync,
    done: impl FnMut(usize, R) -> Result<(), E>,
) -> Result<(), E>
where
    R: Send,
{
    run(n, work, done, false)
}

fn run<R, E>(
    n: usize,
    work: impl Fn(usize) -> R + Sync,
    mut done: impl FnMut(usize, R) -> Result<(), E>,
    ordered: bool,
) -> Result<(), E>
where
    R: Send,
{
    let threads = rayon::current_num_threads().min(n);
    if threads <= 1 || IN_BATCH.with(Cell::get) {
        for i in 0..n {
            done(i, work(i))?;
        }
        return Ok(());
    }
    let next = AtomicUsize::new(0);
    let stop = AtomicBool::new(false);
    // Given as done, a worker waits for the calling thread to take its result before it
    // starts another (`sync_channel(0)`): at most one result per worker waits.
    let (tx, rx) = mpsc::sync_channel::<(usize, R)>(if ordered { n } else { 0 });
    std::thread::scope(|sc| {
        for _ in 0..threads {
            let tx = tx.clone();
            let (next, stop, work) = (&next, &stop, &work);
            sc.spawn(move || {
                IN_BATCH.with(|b| b.set(true));
                let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().ok();
                loop {
                    if stop.load(Ordering::SeqCst) {
                        break;
                    }
                    let i = next.fetch_add(1, Ordering::SeqCst);
                    if i >= n {
                        break;
                    }
                    let r = match &pool {
                        Some(p) => p.install(|| work(i)),
                        None => work(i),
                    };
                    if tx.send((i, r)).is_err() {
                        break;
                    }
                }
            });
        }
        drop(tx);
        let mut waiting = BTreeMap::new();
        let mut expect = 0;
        let mut first_err = None;
        // Every worker's sender is dropped when it ends, so this ends when all have.
        for (i, r) in rx {
            if first_err.is_some() {
                continue;
            }
            if !ordered {
                if let Err(e) = done(i, r) {
                    stop.store(true, Ordering::SeqCst);
                    first_err = Some(e);
                }
                continue;
            }
            waiting.insert(i, r);
            while let Some(r) = waiting.remove(&expect) {
                if let Err(e) = done(expect, r) {
                    stop.store(true, Ordering::SeqCst);
                    first_err = Some(e);
                    break;
                }
                expect += 1;
            }
        }
        first_err.map_or(Ok(()), Err)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pool(threads: usize) -> rayon::ThreadPool {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
    }

    #[test]
    fn results_come_in_index_order_on_any_thread_count() {
        for threads in [1, 2, 3] {
            let mut seen = Vec::new();
            pool(threads)
                .install(|| {
                    run_ordered(
                        17,
                        // Later items finish first: the order must come from the indices.
                        |i| {
                            std::thread::sleep(std::time::Duration::from_millis(
                                (17 - i as u64) % 5,
                            ));
                            (i * i, rayon::current_num_threads())
                        },
                        |i, r| {
                            seen.push((i, r));
                            Ok::<(), ()>(())
                        },
                    )
                })
                .unwrap();
            let idx: Vec<usize> = seen.iter().map(|s| s.0).collect();
            assert_eq!(idx, (0..17).collect::<Vec<_>>(), "{threads} threads");
            assert!(seen.iter().all(|(i, (sq, _))| *sq == i * i));
            // Each item sees a one-thread pool when the batch is parallel.
            if threads > 1 {
                assert!(seen.iter().all(|(_, (_, t))| *t == 1), "{threads} threads");
            }
        }
    }

    #[test]
    fn as_done_gives_every_item_once_and_holds_few_results() {
        let alive = AtomicUsize::new(0);
        let most = AtomicUsize::new(0);
        let mut seen = Vec::new();
        pool(2)
            .install(|| {
                run_as_done(
                    40,
                    |i| {
                        let now = alive.fetch_add(1, Ordering::SeqCst) + 1;
                        most.fetch_max(now, Ordering::SeqCst);
                        std::thread::sleep(std::time::Duration::from_millis((i as u64 * 7) % 3));
                        i
                    },
                    |i, r| {
                        // The result is consumed here: it is no longer alive.
                        alive.fetch_sub(1, Ordering::SeqCst);
                        seen.push((i, r));
                        Ok::<(), ()>(())
                    },
                )
            })
            .unwrap();
        seen.sort();
        assert_eq!(seen, (0..40).map(|i| (i, i)).collect::<Vec<_>>());
        // Two workers, each with one item in hand (working on it or handing it over), and the
        // one `done` is taking: never more, however many items there are.
        assert!(
            most.load(Ordering::SeqCst) <= 3,
            "{}",
            most.load(Ordering::SeqCst)
        );
    }

    #[test]
    fn an_error_stops_new_items_and_is_returned() {
        let started = AtomicUsize::new(0);
        let mut given = 0;
        let r = pool(2).install(|| {
            run_ordered(
                200,
                |i| {
                    started.fetch_add(1, Ordering::SeqCst);
                    // Items take a while, so the workers cannot be through all of them before
                    // the error at item 3 is seen.
                    std::thread::sleep(std::time::Duration::from_millis(2));
                    i
                },
                |i, _| {
                    given += 1;
                    if i == 3 { Err(i) } else { Ok(()) }
                },
            )
        });
        assert_eq!(r, Err(3));
        assert_eq!(given, 4);
        assert!(started.load(Ordering::SeqCst) < 200);
    }
}
