//! Batch commands' worker pool: `count` independent fast-mode runs, `jobs` at a time, each
//! worker taking the next index as it finishes one, results in index order.

use std::sync::atomic::{AtomicUsize, Ordering};

/// Runs at once: `requested`, or the machine's cores; at least 1.
pub fn jobs(requested: Option<usize>) -> usize {
    requested.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get())).max(1)
}

/// A progress line on stderr: `"\r{label}: {done}/{count} {unit}   "` after each run.
pub struct Progress<'a> {
    pub label: &'a str,
    pub unit: &'a str,
}

/// `work(i)` for every `i < count`, `jobs` threads at once; the first error ends the batch
/// with it, a panicking run with `panicked`.
pub fn run_indexed<T: Send>(
    count: usize,
    jobs: usize,
    progress: Option<Progress>,
    panicked: &str,
    work: impl Fn(usize) -> Result<T, String> + Sync,
) -> Result<Vec<T>, String> {
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let mut results: Vec<Option<T>> = (0..count).map(|_| None).collect();
    std::thread::scope(|scope| {
        let workers: Vec<_> = (0..jobs.max(1).min(count))
            .map(|_| {
                scope.spawn(|| {
                    let mut mine = Vec::new();
                    loop {
                        let i = next.fetch_add(1, Ordering::Relaxed);
                        if i >= count {
                            break Ok::<_, String>(mine);
                        }
                        // A batch's figures are its output: what its runs' cores log (a
                        // halt, a reset) would bury the progress line, hundreds of times.
                        let r =
                            tracing::subscriber::with_default(tracing::subscriber::NoSubscriber::default(), || work(i));
                        mine.push((i, r?));
                        let d = done.fetch_add(1, Ordering::Relaxed) + 1;
                        if let Some(p) = &progress {
                            eprint!("\r{}: {d}/{count} {}   ", p.label, p.unit);
                        }
                    }
                })
            })
            .collect();
        for w in workers {
            for (i, r) in w.join().map_err(|_| panicked.to_string())?? {
                results[i] = Some(r);
            }
        }
        Ok::<(), String>(())
    })?;
    if progress.is_some() {
        eprintln!();
    }
    Ok(results.into_iter().flatten().collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn results_come_in_index_order_and_an_error_ends_the_batch() {
        let squares = run_indexed(20, 3, None, "panicked", |i| Ok(i * i)).unwrap();
        assert_eq!(squares, (0..20).map(|i| i * i).collect::<Vec<_>>());
        let err = run_indexed(20, 3, None, "panicked", |i| if i == 7 { Err(format!("run {i}")) } else { Ok(i) });
        assert_eq!(err.unwrap_err(), "run 7");
        assert!(run_indexed::<usize>(0, 2, None, "panicked", Ok).unwrap().is_empty());
    }
}
