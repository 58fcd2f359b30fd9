//! Batched evaluation: Algorithm 1 for many states and Algorithm 2 from many initial states
//! at once, for the evaluation of Delta over a test set, simulation of many episodes and
//! data-set checks.
//!
//! Two levels. Each worker (its own workspaces; the first in the calling thread, the others on
//! threads that [`Policy::batch_data`] starts once and keeps) takes a contiguous range of
//! rows and evaluates them in groups of [`ROWS`]: the group's networks run together, each
//! layer's weights read once for all of its rows ([`crate::lanes::accumulate_rows`]), which
//! is where a single step spends most of its time (streaming the weights); the fabric kinds'
//! O(n^2) and O(n^3) pieces after them (M2, the pullback, the factorisation and the solves)
//! run for the group at once, a state per SIMD lane ([`crate::group_fixed`]); the rest
//! (kinematics, the potential, M1 and the task forces, the energisation) per row on the
//! single-state code. Rollouts run a group in lock-step, one Euler step for all its rows at
//! a time. The bits are those of the single calls (the multi-row kernel and the lanes sum
//! the same products in the same order; only the sign of an exact zero may differ), for any
//! number of threads. Where a group fails, its rows are rerun one by one so that the error is the
//! one the single calls in row order give. Not for a control loop: a call with more than one
//! worker allocates its small per-call lists and wakes threads (a tick uses
//! [`Policy::acceleration`]).

use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

use crate::error::EvalError;
use crate::group_fixed::GroupFixed;
use crate::kernels::padded;
pub use crate::lanes::ROWS;
use crate::mlp::MlpRecord;
use crate::policy::{finite, Policy, PolicyData, Precision};
use crate::policy_file::{Input, Network, PolicyKind};
use crate::rollout::{advance, rollout};

/// How long the calling thread spins for the other workers after its own rows.
const SPIN: Duration = Duration::from_micros(200);

/// One worker's buffers: a workspace per row of a group, and the kernels' index lists.
struct Worker {
    rows: [PolicyData; ROWS],
    /// The fabric kinds' fixed part for the group, a state per lane (None for nn).
    fixed: Option<GroupFixed>,
    active: Vec<usize>,
    union: Vec<usize>,
}

/// Workspaces for batched evaluation, one set per worker thread.
pub struct BatchData {
    workers: Vec<Worker>,
    /// The process that started `pool`: a forked child has none of its threads (jobs sent
    /// to them would wait for ever), so it starts its own.
    pid: u32,
    /// Threads for workers 1.. (none with one worker, or where the OS refused them: then
    /// every row runs in the calling thread): started once, here, and kept.
    pool: Option<rayon::ThreadPool>,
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

/// Threads for workers 1.. of `threads`.
fn start_pool(threads: usize) -> Option<rayon::ThreadPool> {
    (threads > 1)
        .then(|| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads - 1)
                .thread_name(|i| format!("ngf-batch-{}", i + 1))
                .build()
                .ok()
        })
        .flatten()
}

impl Policy {
    /// Workspaces for `threads` workers (0: one per available core).
    pub fn batch_data(&self, threads: usize) -> BatchData {
        let threads = if threads == 0 {
            std::thread::available_parallelism().map_or(1, |n| n.get())
        } else {
            threads
        };
        let widest = self.nets.iter().map(|m| m.widest()).max().unwrap_or(0);
        let threads = threads.max(1);
        BatchData {
            pool: start_pool(threads),
            pid: std::process::id(),
            workers: (0..threads)
                .map(|_| Worker {
                    rows: std::array::from_fn(|_| self.data()),
                    fixed: (self.kind() != PolicyKind::Nn)
                        .then(|| GroupFixed::new(self.n, self.d1, &self.j1_chunks)),
                    active: vec![0; widest],
                    union: vec![0; widest],
                })
                .collect(),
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

    /// Runs `f(worker, first row, row count, its rows of each output)` over contiguous row
    /// ranges (whole groups of [`ROWS`] but the last), one per worker: the first in this
    /// thread, the others on the pool's threads. `outs[k]` holds `rows` rows of `row_len[k]`
    /// values. The lowest failing row wins.
    fn split_rows<const K: usize, F>(
        &self,
        d: &mut BatchData,
        rows: usize,
        outs: [&mut [f64]; K],
        row_len: [usize; K],
        f: F,
    ) -> Result<(), BatchError>
    where
        F: Fn(&mut Worker, usize, usize, [&mut [f64]; K]) -> Result<(), BatchError> + Sync,
    {
        let workers = d.workers.len().min(rows.div_ceil(ROWS)).max(1);
        if workers > 1 && d.pid != std::process::id() {
            d.pool = start_pool(d.workers.len());
            d.pid = std::process::id();
        }
        let pool = match &d.pool {
            Some(pool) if workers > 1 => pool,
            _ => return f(&mut d.workers[0], 0, rows, outs),
        };
        let per = rows.div_ceil(workers).next_multiple_of(ROWS);
        let range = |w: usize| {
            let start = (w * per).min(rows);
            (start, per.min(rows - start))
        };
        // each output cut into the workers' row ranges
        let mut parts: Vec<[&mut [f64]; K]> = Vec::with_capacity(workers);
        let mut rest = outs;
        for w in 0..workers {
            let count = range(w).1;
            let mut here: [&mut [f64]; K] = std::array::from_fn(|_| <&mut [f64]>::default());
            for k in 0..K {
                let (a, b) = std::mem::take(&mut rest[k]).split_at_mut(count * row_len[k]);
                here[k] = a;
                rest[k] = b;
            }
            parts.push(here);
        }
        let mut results: Vec<Result<(), BatchError>> = vec![Ok(()); workers];
        let mut jobs = d.workers[..workers]
            .iter_mut()
            .zip(parts)
            .zip(results.iter_mut())
            .enumerate();
        let (_, ((first, first_part), first_result)) = jobs.next().expect("two or more workers");
        // the pool's threads live as long as the workspaces, so a call pays a wake-up, not a
        // thread start; worker 0 runs in this thread (a 64-state NGF batch on two threads,
        // criterion medians on the project's 2-vCPU VM: a scoped thread per call 244 us, kept
        // threads 229 us, and with the spin below 185 us, against 364 us on one)
        let pending = AtomicUsize::new(workers - 1);
        pool.in_place_scope(|s| {
            for (w, ((worker, part), result)) in jobs {
                let (f, pending) = (&f, &pending);
                let (start, count) = range(w);
                s.spawn(move |_| {
                    *result = f(worker, start, count, part);
                    pending.fetch_sub(1, Ordering::Release);
                });
            }
            let (start, count) = range(0);
            *first_result = f(first, start, count, first_part);
            // a short spin for the other workers before the scope's blocking wait: a thread
            // put to sleep here costs a wake-up of its (virtual) CPU when they finish
            let t0 = std::time::Instant::now();
            while pending.load(Ordering::Acquire) > 0 && t0.elapsed() < SPIN {
                std::hint::spin_loop();
            }
        });
        // workers hold increasing row ranges: the first error is the lowest row
        results.into_iter().collect()
    }

    /// `qdd` for `rows = q.len() / n` states: `q`, `qd` row-major (rows x n), `p` one feature
    /// row for all (m) or one per state (rows x m); `out` receives the rows of qdd
    /// (rows x n). Equal to [`Policy::acceleration`] row by row (see the module's note).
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
        self.split_rows(d, rows, [out], [n], |wk, start, count, [out]| {
            let state = |b: usize| {
                let r = b * n..(b + 1) * n;
                (&q[r.clone()], &qd[r], features(p, m, b))
            };
            let mut b = start;
            for group in out[..count * n].chunks_mut(ROWS * n) {
                if group.len() == ROWS * n {
                    let s: [_; ROWS] = std::array::from_fn(|r| state(b + r));
                    self.group_accelerations(wk, s.map(|x| x.0), s.map(|x| x.1), s.map(|x| x.2))
                        .or_else(|_| self.one_by_one(wk, b, ROWS, |r| state(b + r)))?;
                    for (r, dst) in group.chunks_exact_mut(n).enumerate() {
                        dst.copy_from_slice(&wk.rows[r].qdd);
                    }
                } else {
                    for (i, dst) in group.chunks_exact_mut(n).enumerate() {
                        let (qb, qdb, pb) = state(b + i);
                        self.acceleration(&mut wk.rows[0], qb, qdb, pb)
                            .map_err(|error| BatchError { row: b + i, error })?;
                        dst.copy_from_slice(&wk.rows[0].qdd);
                    }
                }
                b += ROWS;
            }
            Ok(())
        })
    }

    /// Algorithm 2 from `rows = q0.len() / n` initial states (`q0`, `qd0` rows x n; `p` as in
    /// [`Policy::acceleration_batch`]): `q_out` and `qd_out` receive rows x (steps + 1) x n,
    /// row b's trajectory at `[b (steps + 1) n, (b + 1) (steps + 1) n)`. Equal to
    /// [`crate::rollout`] row by row (see the module's note).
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
        self.split_rows(d, rows, outs, [len, len], |wk, start, count, [qo, qdo]| {
            let mut b = start;
            let groups = qo[..count * len]
                .chunks_mut(ROWS * len)
                .zip(qdo[..count * len].chunks_mut(ROWS * len));
            for (gq, gqd) in groups {
                let here = gq.len() / len;
                let single = |wk: &mut Worker, i: usize, qo: &mut [f64], qdo: &mut [f64]| {
                    let r = (b + i) * n..(b + i + 1) * n;
                    let pb = features(p, m, b + i);
                    rollout(
                        self,
                        &mut wk.rows[0],
                        &q0[r.clone()],
                        &qd0[r],
                        pb,
                        steps,
                        dt,
                        qo,
                        qdo,
                    )
                    .map_err(|error| BatchError { row: b + i, error })
                };
                let lockstep = here == ROWS
                    && self
                        .group_rollout(wk, b, gq, gqd, q0, qd0, p, steps, dt)
                        .is_ok();
                if !lockstep {
                    // a partial group, or a failed one: the single rollouts, in row order
                    for (i, (qo, qdo)) in gq.chunks_mut(len).zip(gqd.chunks_mut(len)).enumerate() {
                        single(wk, i, qo, qdo)?;
                    }
                }
                b += ROWS;
            }
            Ok(())
        })
    }

    /// One group's rollouts in lock-step (rows `b .. b + ROWS`); `Err` on the first failure
    /// (the caller reruns the rows one by one for the exact error).
    #[allow(clippy::too_many_arguments)]
    fn group_rollout(
        &self,
        wk: &mut Worker,
        b: usize,
        gq: &mut [f64],
        gqd: &mut [f64],
        q0: &[f64],
        qd0: &[f64],
        p: &[f64],
        steps: usize,
        dt: f64,
    ) -> Result<(), ()> {
        let (n, m) = (self.dof(), self.n_features());
        let len = (steps + 1) * n;
        let ps: [&[f64]; ROWS] = std::array::from_fn(|r| features(p, m, b + r));
        let mut tq: [&mut [f64]; ROWS] = Default::default();
        let mut tqd: [&mut [f64]; ROWS] = Default::default();
        for (r, (a, c)) in gq
            .chunks_exact_mut(len)
            .zip(gqd.chunks_exact_mut(len))
            .enumerate()
        {
            a[..n].copy_from_slice(&q0[(b + r) * n..(b + r + 1) * n]);
            c[..n].copy_from_slice(&qd0[(b + r) * n..(b + r + 1) * n]);
            tq[r] = a;
            tqd[r] = c;
        }
        for s in 0..steps {
            {
                let q: [&[f64]; ROWS] = std::array::from_fn(|r| &tq[r][s * n..(s + 1) * n]);
                let qd: [&[f64]; ROWS] = std::array::from_fn(|r| &tqd[r][s * n..(s + 1) * n]);
                self.group_accelerations(wk, q, qd, ps).map_err(|_| ())?;
            }
            for r in 0..ROWS {
                let (done_q, next_q) = tq[r].split_at_mut((s + 1) * n);
                let (done_qd, next_qd) = tqd[r].split_at_mut((s + 1) * n);
                advance(
                    self.file.integrator,
                    &done_q[s * n..],
                    &done_qd[s * n..],
                    &wk.rows[r].qdd,
                    dt,
                    &mut next_q[..n],
                    &mut next_qd[..n],
                );
            }
        }
        Ok(())
    }

    /// The single calls for `count` rows from `b`, in order: the first error, as the single
    /// path gives it (what a failed group reports).
    fn one_by_one<'a>(
        &self,
        wk: &mut Worker,
        b: usize,
        count: usize,
        state: impl Fn(usize) -> (&'a [f64], &'a [f64], &'a [f64]),
    ) -> Result<(), BatchError> {
        for r in 0..count {
            let (q, qd, p) = state(r);
            self.acceleration(&mut wk.rows[r], q, qd, p)
                .map_err(|error| BatchError { row: b + r, error })?;
        }
        Ok(())
    }

    /// Algorithm 1 for one group of [`ROWS`] states: row r's acceleration in
    /// `wk.rows[r].qdd`. `Err` carries the first row that failed in the group's order of
    /// work (not necessarily the lowest).
    fn group_accelerations(
        &self,
        wk: &mut Worker,
        q: [&[f64]; ROWS],
        qd: [&[f64]; ROWS],
        p: [&[f64]; ROWS],
    ) -> Result<(), EvalError> {
        let fabric = self.file.kind != PolicyKind::Nn;
        for (r, d) in wk.rows.iter_mut().enumerate() {
            self.begin(&mut d.work, &mut d.tape, &d.qdd, q[r], qd[r], p[r])?;
            if fabric {
                self.task_space(&mut d.work, &mut d.tape, q[r], qd[r])?;
            }
        }
        for &which in self.networks() {
            let mut input = which.input();
            for (r, d) in wk.rows.iter_mut().enumerate() {
                input = self.fill_input(which, &mut d.work, &d.tape, q[r], qd[r], p[r]);
            }
            self.group_network(which.slot(), input, wk);
        }
        if let Some(g) = wk.fixed.as_mut() {
            self.group_fixed_part(&mut wk.rows, g, qd)?;
        }
        for d in wk.rows.iter_mut() {
            if !fabric {
                d.qdd.copy_from_slice(d.tape.net(Network::Accel).output());
            }
            finite(&d.qdd)?;
            d.damping = d.tape.damping;
        }
        Ok(())
    }

    /// A fabric group's parts after its networks ([`Policy::after_networks`] for each row):
    /// the potential and the task forces per row, M2, the pullback, the factorisation and
    /// the solves for the group at once ([`GroupFixed`]), the energisation per row.
    fn group_fixed_part(
        &self,
        rows: &mut [PolicyData; ROWS],
        g: &mut GroupFixed,
        qd: [&[f64]; ROWS],
    ) -> Result<(), EvalError> {
        let config = Network::MetricConfig.slot();
        let s1 = padded(self.d1);
        for (r, d) in rows.iter_mut().enumerate() {
            let (w, t) = (&mut d.work, &mut d.tape);
            self.potential(w, t);
            self.task_forces(w, t, qd[r]);
            g.fill_lane(
                r,
                t.nets[config].output(),
                &t.j1,
                &t.m1,
                s1,
                &w.a2,
                &t.w,
                &t.wf,
            );
        }
        let (scale, weighted) = self.pullback_terms();
        g.run(scale, weighted)
            .map_err(EvalError::NotPositiveDefinite)?;
        for (r, d) in rows.iter_mut().enumerate() {
            g.solutions(r, &mut d.tape.rhs);
            self.energise(&mut d.tape, &mut d.qdd, qd[r]);
        }
        Ok(())
    }

    /// Network `slot` for the group's rows (their inputs in buffer `input`), into each row's
    /// tape as the single path's `run_net` leaves it.
    fn group_network(&self, slot: usize, input: Input, wk: &mut Worker) {
        let net = &self.nets[slot];
        let Worker {
            rows,
            active,
            union,
            ..
        } = wk;
        let mut us: [&[f64]; ROWS] = [&[]; ROWS];
        match self.precision {
            Precision::F64 => {
                let mut recs: [Option<&mut MlpRecord>; ROWS] = Default::default();
                let mut caches: [Option<(&mut [f64], bool)>; ROWS] = Default::default();
                for (r, d) in rows.iter_mut().enumerate() {
                    let (u, nn) = d.work.input_and_nets(input);
                    let ok = std::mem::replace(&mut nn.cache_ok[slot], true);
                    us[r] = u;
                    recs[r] = Some(&mut d.tape.nets[slot]);
                    caches[r] = Some((&mut nn.cache[slot], ok));
                }
                net.forward_rows_t::<f64>(
                    us,
                    recs.map(Option::unwrap),
                    caches.map(Option::unwrap),
                    active,
                    union,
                );
            }
            Precision::F32 => {
                {
                    let mut recs: [Option<&mut MlpRecord<f32>>; ROWS] = Default::default();
                    let mut caches: [Option<(&mut [f32], bool)>; ROWS] = Default::default();
                    for (r, d) in rows.iter_mut().enumerate() {
                        let (u, nn) = d.work.input_and_nets(input);
                        let ok = std::mem::replace(&mut nn.cache_ok[slot], true);
                        us[r] = u;
                        recs[r] = Some(&mut nn.nets32[slot]);
                        caches[r] = Some((&mut nn.cache32[slot], ok));
                    }
                    net.forward_rows_t::<f32>(
                        us,
                        recs.map(Option::unwrap),
                        caches.map(Option::unwrap),
                        active,
                        union,
                    );
                }
                for d in rows.iter_mut() {
                    let out = d.tape.nets[slot].acts.last_mut().expect("a layer");
                    for (o, &v) in out.iter_mut().zip(d.work.nn.nets32[slot].output()) {
                        *o = f64::from(v);
                    }
                }
            }
        }
    }
}
