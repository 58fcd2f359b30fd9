//! Batched evaluation: Algorithm 1 for many states and Algorithm 2 from many initial states
//! at once, the rows split over worker threads (scoped; each with its own workspace), for the
//! evaluation of Delta over a test set, simulation of many episodes and data-set checks.
//!
//! Every row is computed by exactly the single-state code path ([`Policy::acceleration`],
//! [`crate::rollout`]) on its worker's workspace, so a batch gives the same bits as the
//! single calls, for any number of threads. Not for a control loop: starting the workers
//! allocates (a tick uses [`Policy::acceleration`]).

use crate::error::EvalError;
use crate::policy::{Policy, PolicyData};
use crate::rollout::rollout;

/// Workspaces for batched evaluation, one per worker.
pub struct BatchData {
    workers: Vec<PolicyData>,
}

impl BatchData {
    /// The number of workers.
    pub fn threads(&self) -> usize {
        self.workers.len()
    }
}

/// Where a batch failed: the first failing row (the lowest index) and why.
#[derive(Debug, Clone, PartialEq)]
pub struct BatchError {
    /// Row of the batch.
    pub row: usize,
    /// The single-state error.
    pub error: EvalError,
}

impl std::fmt::Display for BatchError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "row {}: {}", self.row, self.error)
    }
}

impl std::error::Error for BatchError {}

/// The features of row `b`: `p` is one row of `m` for every state (`p.len() == m`) or one
/// per state (`p.len() == rows * m`).
#[inline]
fn features(p: &[f64], m: usize, b: usize) -> &[f64] {
    if p.len() == m {
        p
    } else {
        &p[b * m..(b + 1) * m]
    }
}

impl Policy {
    /// Workspaces for `threads` workers (0: one per available core).
    pub fn batch_data(&self, threads: usize) -> BatchData {
        let threads = if threads == 0 {
            std::thread::available_parallelism().map_or(1, |n| n.get())
        } else {
            threads
        };
        BatchData {
            workers: (0..threads.max(1)).map(|_| self.data()).collect(),
        }
    }

    fn check_batch(&self, rows: usize, p: &[f64], what: &'static str) -> Result<(), EvalError> {
        let m = self.n_features();
        if p.len() == m || p.len() == rows * m {
            Ok(())
        } else {
            Err(EvalError::Shape {
                what,
                expected: (rows, m),
                got: (p.len() / m.max(1), m),
            })
        }
    }

    /// Runs `f(worker workspace, first row, row count, its rows of each output)` over
    /// contiguous row ranges, one per worker (in this thread when there is one worker or one
    /// row). `outs[k]` holds `rows` rows of `row_len[k]` values. The lowest failing row wins.
    fn split_rows<const K: usize, F>(
        &self,
        d: &mut BatchData,
        rows: usize,
        outs: [&mut [f64]; K],
        row_len: [usize; K],
        f: F,
    ) -> Result<(), BatchError>
    where
        F: Fn(&mut PolicyData, usize, usize, [&mut [f64]; K]) -> Result<(), BatchError> + Sync,
    {
        let workers = d.workers.len().min(rows).max(1);
        if workers == 1 {
            return f(&mut d.workers[0], 0, rows, outs);
        }
        let per = rows.div_ceil(workers);
        // each output cut into the workers' row ranges
        let mut parts: Vec<[&mut [f64]; K]> = Vec::with_capacity(workers);
        let mut rest = outs;
        for w in 0..workers {
            let count = per.min(rows - (w * per).min(rows));
            let mut here: [&mut [f64]; K] = std::array::from_fn(|_| <&mut [f64]>::default());
            for k in 0..K {
                let (a, b) = std::mem::take(&mut rest[k]).split_at_mut(count * row_len[k]);
                here[k] = a;
                rest[k] = b;
            }
            parts.push(here);
        }
        let results: Vec<Result<(), BatchError>> = std::thread::scope(|s| {
            let handles: Vec<_> = d.workers[..workers]
                .iter_mut()
                .zip(parts)
                .enumerate()
                .map(|(w, (data, part))| {
                    let f = &f;
                    let start = (w * per).min(rows);
                    let count = per.min(rows - start);
                    s.spawn(move || f(data, start, count, part))
                })
                .collect();
            handles
                .into_iter()
                .map(|h| h.join().expect("a batch worker panicked"))
                .collect()
        });
        // workers hold increasing row ranges: the first error is the lowest row
        results.into_iter().collect()
    }

    /// `qdd` for `rows = q.len() / n` states: `q`, `qd` row-major (rows x n), `p` one feature
    /// row for all (m) or one per state (rows x m); `out` receives the rows of qdd
    /// (rows x n). Equal, bit for bit, to [`Policy::acceleration`] row by row.
    pub fn acceleration_batch(
        &self,
        d: &mut BatchData,
        q: &[f64],
        qd: &[f64],
        p: &[f64],
        out: &mut [f64],
    ) -> Result<(), BatchError> {
        let n = self.dof();
        let m = self.n_features();
        let rows = q.len() / n.max(1);
        let shape = |e: EvalError| BatchError { row: 0, error: e };
        crate::kinematics::check_len("q", q, rows * n).map_err(shape)?;
        crate::kinematics::check_len("qd", qd, rows * n).map_err(shape)?;
        crate::kinematics::check_len("out", out, rows * n).map_err(shape)?;
        self.check_batch(rows, p, "p").map_err(shape)?;
        self.split_rows(d, rows, [out], [n], |data, start, count, [out]| {
            for (i, dst) in out.chunks_exact_mut(n).take(count).enumerate() {
                let b = start + i;
                let r = b * n..(b + 1) * n;
                self.acceleration(data, &q[r.clone()], &qd[r], features(p, m, b))
                    .map_err(|error| BatchError { row: b, error })?;
                dst.copy_from_slice(&data.qdd);
            }
            Ok(())
        })
    }

    /// Algorithm 2 from `rows = q0.len() / n` initial states (`q0`, `qd0` rows x n; `p` as in
    /// [`Policy::acceleration_batch`]): `q_out` and `qd_out` receive rows x (steps + 1) x n,
    /// row b's trajectory at `[b (steps + 1) n, (b + 1) (steps + 1) n)`. Equal, bit for bit,
    /// to [`crate::rollout`] row by row.
    #[allow(clippy::too_many_arguments)]
    pub fn rollout_batch(
        &self,
        d: &mut BatchData,
        q0: &[f64],
        qd0: &[f64],
        p: &[f64],
        steps: usize,
        dt: f64,
        q_out: &mut [f64],
        qd_out: &mut [f64],
    ) -> Result<(), BatchError> {
        let n = self.dof();
        let m = self.n_features();
        let rows = q0.len() / n.max(1);
        let len = (steps + 1) * n;
        let shape = |e: EvalError| BatchError { row: 0, error: e };
        crate::kinematics::check_len("q0", q0, rows * n).map_err(shape)?;
        crate::kinematics::check_len("qd0", qd0, rows * n).map_err(shape)?;
        crate::kinematics::check_len("q_out", q_out, rows * len).map_err(shape)?;
        crate::kinematics::check_len("qd_out", qd_out, rows * len).map_err(shape)?;
        self.check_batch(rows, p, "p").map_err(shape)?;
        let outs = [q_out, qd_out];
        self.split_rows(
            d,
            rows,
            outs,
            [len, len],
            |data, start, count, [qo, qdo]| {
                for (i, (qo, qdo)) in qo
                    .chunks_exact_mut(len)
                    .zip(qdo.chunks_exact_mut(len))
                    .take(count)
                    .enumerate()
                {
                    let b = start + i;
                    let r = b * n..(b + 1) * n;
                    rollout(
                        self,
                        data,
                        &q0[r.clone()],
                        &qd0[r],
                        features(p, m, b),
                        steps,
                        dt,
                        qo,
                        qdo,
                    )
                    .map_err(|error| BatchError { row: b, error })?;
                }
                Ok(())
            },
        )
    }
}
