//! A real-time loop runner: fixed period with absolute deadlines (`clock_nanosleep`,
//! `TIMER_ABSTIME`), `SCHED_FIFO` and `mlockall` where the system permits them, and per-tick
//! compute time and period error in HDR histograms.

use hdrhistogram::Histogram;

use crate::controller::Controller;
use crate::plant::Plant;

/// What the loop measured.
pub struct LoopStats {
    /// Ticks run.
    pub ticks: u64,
    /// Controller compute time per tick, ns.
    pub compute_ns: Histogram<u64>,
    /// |wake-up time - deadline| per tick, ns.
    pub period_error_ns: Histogram<u64>,
    /// Ticks whose work (controller + plant) ended after the next deadline.
    pub missed_deadlines: u64,
    /// Ticks with a fault flag set.
    pub fault_ticks: u64,
    /// What the real-time setup achieved, one line each (e.g. "SCHED_FIFO: refused (EPERM)").
    pub setup: Vec<String>,
}

impl LoopStats {
    /// A Markdown table of p50 / p99 / p99.9 / max in microseconds, and the counts.
    pub fn report(&self) -> String {
        let row = |name: &str, h: &Histogram<u64>| {
            let us = |v: u64| v as f64 / 1000.0;
            format!(
                "| {name} | {:.2} | {:.2} | {:.2} | {:.2} |\n",
                us(h.value_at_quantile(0.5)),
                us(h.value_at_quantile(0.99)),
                us(h.value_at_quantile(0.999)),
                us(h.max())
            )
        };
        let mut s = String::new();
        for line in &self.setup {
            s += &format!("{line}\n");
        }
        s += &format!(
            "{} ticks, {} missed deadlines, {} ticks with a fault\n\n",
            self.ticks, self.missed_deadlines, self.fault_ticks
        );
        s += "| us | p50 | p99 | p99.9 | max |\n|---|---:|---:|---:|---:|\n";
        s += &row("controller compute", &self.compute_ns);
        s += &row("period error (wake-up - deadline)", &self.period_error_ns);
        s
    }
}

fn now() -> libc::timespec {
    let mut t = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: valid pointer to a timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut t) };
    t
}

fn ns(t: &libc::timespec) -> i128 {
    t.tv_sec as i128 * 1_000_000_000 + t.tv_nsec as i128
}

fn from_ns(v: i128) -> libc::timespec {
    libc::timespec {
        tv_sec: (v / 1_000_000_000) as libc::time_t,
        tv_nsec: (v % 1_000_000_000) as libc::c_long,
    }
}

fn errno_text() -> String {
    std::io::Error::last_os_error().to_string()
}

/// Tries SCHED_FIFO (priority 80) and mlockall; returns one line per attempt.
pub fn realtime_setup() -> Vec<String> {
    let mut out = Vec::new();
    let param = libc::sched_param { sched_priority: 80 };
    // SAFETY: plain syscalls with valid arguments.
    let fifo = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
    out.push(if fifo == 0 {
        "SCHED_FIFO priority 80: on".to_string()
    } else {
        format!(
            "SCHED_FIFO: refused ({}); running at normal priority",
            errno_text()
        )
    });
    let lock = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
    out.push(if lock == 0 {
        "mlockall: on".to_string()
    } else {
        format!("mlockall: refused ({}); pages may fault", errno_text())
    });
    out
}

/// Runs `controller` against `plant` for `ticks` periods. With `realtime`, sleeps to absolute
/// deadlines (and tries SCHED_FIFO and mlockall first); without, runs as fast as it can (the
/// period error is then not meaningful and reported as 0).
pub fn run_loop(
    controller: &mut Controller,
    plant: &mut dyn Plant,
    p: &[f64],
    ticks: u64,
    realtime: bool,
) -> LoopStats {
    let n = controller.dof();
    let period_ns = (controller.config().period * 1e9).round() as i128;
    let mut q = vec![0.0; n];
    let mut qd = vec![0.0; n];
    let mut tau = vec![0.0; n];
    let mut stats = LoopStats {
        ticks: 0,
        compute_ns: Histogram::new_with_bounds(1, 60_000_000_000, 3).expect("bounds"),
        period_error_ns: Histogram::new_with_bounds(1, 60_000_000_000, 3).expect("bounds"),
        missed_deadlines: 0,
        fault_ticks: 0,
        setup: if realtime {
            realtime_setup()
        } else {
            vec!["unthrottled (no sleeping)".into()]
        },
    };
    plant.measure(&mut q, &mut qd);
    let _ = controller.reset(&q, &qd, p);
    let mut deadline = ns(&now()) + period_ns;
    for _ in 0..ticks {
        if realtime {
            let d = from_ns(deadline);
            // SAFETY: valid timespec; a null remainder is allowed with TIMER_ABSTIME.
            unsafe {
                libc::clock_nanosleep(
                    libc::CLOCK_MONOTONIC,
                    libc::TIMER_ABSTIME,
                    &d,
                    std::ptr::null_mut(),
                )
            };
            let woke = ns(&now());
            stats
                .period_error_ns
                .saturating_record((woke - deadline).unsigned_abs().max(1) as u64);
        } else {
            stats.period_error_ns.saturating_record(1);
        }
        plant.measure(&mut q, &mut qd);
        let t0 = ns(&now());
        let cmd = controller.step(&q, &qd, None);
        let t1 = ns(&now());
        tau.copy_from_slice(&cmd.tau);
        if cmd.fault != 0 {
            stats.fault_ticks += 1;
        }
        stats.compute_ns.saturating_record((t1 - t0).max(1) as u64);
        plant.apply(&tau);
        stats.ticks += 1;
        deadline += period_ns;
        if realtime && ns(&now()) > deadline {
            stats.missed_deadlines += 1;
            // Skip the deadlines already past instead of bursting to catch up.
            let late = ns(&now()) - deadline;
            deadline += (late / period_ns + 1) * period_ns;
        }
    }
    stats
}
