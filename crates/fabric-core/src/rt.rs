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

/// The measures a latency-critical thread takes before its loop, each where the system
/// permits it: pinned to one CPU (`sched_setaffinity`: no migration, warm caches), SCHED_FIFO
/// (not preempted by normal threads), `mlockall` (no page faults on touched memory) and a
/// pre-faulted stack (its first touch is not in a tick). [`RealtimeSetup::apply`] applies
/// them to the calling thread (and mlockall to the process); [`RealtimeGuard`] undoes the
/// process-wide part.
#[derive(Debug, Clone, PartialEq)]
pub struct RealtimeSetup {
    /// The CPU to pin the calling thread to; None leaves its affinity alone.
    pub cpu: Option<usize>,
    /// The SCHED_FIFO priority (1 to 99); None keeps the normal scheduler.
    pub fifo_priority: Option<i32>,
    /// `mlockall(MCL_CURRENT | MCL_FUTURE)`.
    pub lock_memory: bool,
    /// Bytes of stack written once up front.
    pub prefault_stack: usize,
}

/// Stack pre-faulted by [`RealtimeSetup::full`]: far more than a tick uses.
pub const PREFAULT_STACK: usize = 256 * 1024;

impl RealtimeSetup {
    /// Every measure: pinned to the CPU the thread is on now, SCHED_FIFO priority 80,
    /// memory locked, [`PREFAULT_STACK`] bytes of stack pre-faulted.
    pub fn full() -> Self {
        // SAFETY: no arguments; -1 on failure.
        let cpu = unsafe { libc::sched_getcpu() };
        RealtimeSetup {
            cpu: usize::try_from(cpu).ok(),
            fifo_priority: Some(80),
            lock_memory: true,
            prefault_stack: PREFAULT_STACK,
        }
    }

    /// No measure (the baseline the full setup is compared with).
    pub fn none() -> Self {
        RealtimeSetup {
            cpu: None,
            fifo_priority: None,
            lock_memory: false,
            prefault_stack: 0,
        }
    }

    /// Applies the measures to the calling thread; one line per measure saying whether it is
    /// on or why it was refused (the loop runs either way). Not for inside a tick.
    pub fn apply(&self) -> (Vec<String>, RealtimeGuard) {
        let mut out = Vec::new();
        if let Some(cpu) = self.cpu {
            out.push(match pin_to_cpu(cpu) {
                Ok(()) => format!("pinned to CPU {cpu}: on"),
                Err(e) => format!("pinning to CPU {cpu}: refused ({e})"),
            });
        }
        if let Some(priority) = self.fifo_priority {
            let param = libc::sched_param {
                sched_priority: priority,
            };
            // SAFETY: a plain syscall with a valid argument; 0 is the calling thread.
            let fifo = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
            out.push(if fifo == 0 {
                format!("SCHED_FIFO priority {priority}: on")
            } else {
                format!(
                    "SCHED_FIFO: refused ({}); running at normal priority",
                    errno_text()
                )
            });
        }
        let mut locked = false;
        if self.lock_memory {
            // SAFETY: a plain syscall with valid flags.
            let lock = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
            locked = lock == 0;
            out.push(if locked {
                "mlockall: on".to_string()
            } else {
                format!("mlockall: refused ({}); pages may fault", errno_text())
            });
        }
        if self.prefault_stack > 0 {
            prefault_stack(self.prefault_stack);
            out.push(format!(
                "stack pre-faulted: {} KiB",
                self.prefault_stack / 1024
            ));
        }
        (out, RealtimeGuard { locked })
    }
}

/// Undoes the process-wide part of a [`RealtimeSetup`] when dropped (`munlockall` where it
/// locked). The thread's own settings (affinity, scheduler) end with the thread: run a loop
/// that applies them on a thread of its own, as [`run_loop`] does.
pub struct RealtimeGuard {
    locked: bool,
}

impl Drop for RealtimeGuard {
    fn drop(&mut self) {
        if self.locked {
            // SAFETY: a plain syscall.
            unsafe { libc::munlockall() };
        }
    }
}

/// Pins the calling thread to `cpu`.
pub fn pin_to_cpu(cpu: usize) -> Result<(), String> {
    if cpu >= libc::CPU_SETSIZE as usize {
        return Err(format!("CPU {cpu} is beyond CPU_SETSIZE"));
    }
    // SAFETY: cpu_set_t is plain data; CPU_SET is in bounds (checked above); 0 is the
    // calling thread.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(cpu, &mut set);
        if libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) == 0 {
            Ok(())
        } else {
            Err(errno_text())
        }
    }
}

/// Writes `bytes` of stack in chunks (each call's frame is one chunk), so that later ticks
/// find those pages mapped.
fn prefault_stack(bytes: usize) {
    const CHUNK: usize = 16 * 1024;
    #[inline(never)]
    fn touch(left: usize) {
        let mut page = [0u8; CHUNK];
        std::hint::black_box(&mut page);
        if left > CHUNK {
            touch(left - CHUNK);
        }
        std::hint::black_box(&page);
    }
    touch(bytes);
}

/// How a loop keeps time.
#[derive(Debug, Clone, PartialEq)]
pub enum Pacing {
    /// As fast as it can on the calling thread (the period error is not meaningful and
    /// reported as 0).
    Unthrottled,
    /// Asleep to absolute deadlines on a thread of its own with these measures applied (so
    /// the affinity and SCHED_FIFO end with the loop, and memory is unlocked after it).
    Deadlines(RealtimeSetup),
}

/// Runs `controller` against `plant` for `ticks` periods: with `realtime`, to deadlines under
/// [`RealtimeSetup::full`]; without, unthrottled. See [`run_loop_paced`].
pub fn run_loop(
    controller: &mut Controller,
    plant: &mut (dyn Plant + Send),
    p: &[f64],
    ticks: u64,
    realtime: bool,
) -> LoopStats {
    let pacing = if realtime {
        Pacing::Deadlines(RealtimeSetup::full())
    } else {
        Pacing::Unthrottled
    };
    run_loop_paced(controller, plant, p, ticks, pacing)
}

/// Runs `controller` against `plant` for `ticks` periods, paced as given.
pub fn run_loop_paced(
    controller: &mut Controller,
    plant: &mut (dyn Plant + Send),
    p: &[f64],
    ticks: u64,
    pacing: Pacing,
) -> LoopStats {
    match pacing {
        Pacing::Unthrottled => run_ticks(controller, plant, p, ticks, None),
        Pacing::Deadlines(setup) => std::thread::scope(|s| {
            std::thread::Builder::new()
                .name("ngf-rt loop".into())
                .spawn_scoped(s, || run_ticks(controller, plant, p, ticks, Some(setup)))
                .expect("the loop thread starts")
                .join()
                .expect("the loop thread does not panic")
        }),
    }
}

/// The loop itself, on the calling thread: `setup` applied first when given (and deadlines
/// slept to), unthrottled otherwise.
fn run_ticks(
    controller: &mut Controller,
    plant: &mut dyn Plant,
    p: &[f64],
    ticks: u64,
    setup: Option<RealtimeSetup>,
) -> LoopStats {
    let realtime = setup.is_some();
    let (lines, _guard) = setup.unwrap_or_else(RealtimeSetup::none).apply();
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
        setup: if !realtime {
            vec!["unthrottled (no sleeping)".into()]
        } else if lines.is_empty() {
            vec!["deadlines without real-time measures".into()]
        } else {
            lines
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
