//! Pacing: when a step starts and how long the plant waits for its command. One trait, two
//! implementations, so the plant process is one loop whatever the timing:
//!
//! ```text
//! loop { pacer.start(k)?  ->  publish state  ->  pacer.answer(k, ports)?  ->  apply  ->  trace }
//! ```
//!
//! - [`Lockstep`]: step k starts at once and waits for the command of k (a watchdog ends a run
//!   whose controller fell silent): deterministic, bit-identical to `simulate`.
//! - [`Realtime`]: step k starts at its absolute CLOCK_MONOTONIC deadline; a command not back
//!   half a period after it is late ([`crate::gate`] holds the last one, then enters the safe
//!   state). A step that starts more than
//!   half a period after its deadline is an overrun, handled by the [`OverrunPolicy`] and logged
//!   with the stage of the step before that took the time.
//!
//! The latency histograms and the overrun log are allocated in [`Realtime::new`]; nothing in
//! [`Pacer::start`] or [`Pacer::answer`] allocates, locks or logs.

use std::time::{Duration, Instant};

use crate::shm::Backoff;
use hil_samples::TorqueCommand;

use crate::latency::{Hop, HopRecorder};
use crate::plan::{OverrunPolicy, RunPlan};
use crate::rt;
use crate::shm::{PlantPorts, ShmError};
use crate::summary::{Latencies, PlantTiming};

/// Why a paced loop stops before its last step.
#[derive(Debug, thiserror::Error)]
pub enum Stop {
    /// The run's duration elapsed (realtime: skipped periods count).
    #[error("end of the run's duration")]
    Duration,
    /// SIGINT/SIGTERM.
    #[error("stopped by a signal")]
    Signal,
    /// The run failed: watchdog, overrun policy.
    #[error("{0}")]
    Failed(String),
    /// Shared memory failed.
    #[error(transparent)]
    Shm(#[from] ShmError),
}

/// What the wait for a command gave.
#[derive(Debug, Clone, Copy)]
pub enum Answer {
    /// The command of this step, in time.
    OnTime(TorqueCommand),
    /// None in time (the command gate holds the last one, or enters the safe state).
    Late,
}

/// When a step starts and how long its command may take.
pub trait Pacer {
    /// Waits for the start of step `k`; returns the timestamp for its state sample (0 when the
    /// pacing reads no clock).
    fn start(&mut self, k: u64) -> Result<u64, Stop>;
    /// Waits for the command of step `k`.
    fn answer(&mut self, k: u64, ports: &mut PlantPorts) -> Result<Answer, Stop>;
    /// Answers to earlier steps seen (ignored).
    fn stale_commands(&self) -> u64;
    /// The counters so far, for a progress sample (`steps` is filled by the caller).
    fn progress(&self) -> hil_samples::Progress {
        hil_samples::Progress::default()
    }
}

/// Deterministic pacing: no clock but the watchdog's.
pub struct Lockstep {
    timeout: Duration,
    who: String,
    stale: u64,
}

impl Lockstep {
    /// With the plan's watchdog.
    pub fn new(plan: &RunPlan) -> Lockstep {
        Lockstep {
            timeout: plan.watchdog(),
            who: plan.answerer(),
            stale: 0,
        }
    }
}

impl Pacer for Lockstep {
    fn start(&mut self, _k: u64) -> Result<u64, Stop> {
        if rt::stop_requested() {
            return Err(Stop::Signal);
        }
        Ok(0)
    }

    fn answer(&mut self, k: u64, ports: &mut PlantPorts) -> Result<Answer, Stop> {
        let start = Instant::now();
        let mut backoff = Backoff::default();
        loop {
            if let Some(c) = ports.try_receive()? {
                if c.k == k {
                    return Ok(Answer::OnTime(c));
                }
                self.stale += 1;
                continue;
            }
            if start.elapsed() > self.timeout {
                return Err(Stop::Failed(format!(
                    "watchdog: {} did not answer step {k} within {} ms",
                    self.who,
                    self.timeout.as_millis()
                )));
            }
            backoff.snooze();
        }
    }

    fn stale_commands(&self) -> u64 {
        self.stale
    }
}

/// One logged overrun or late command.
#[derive(Debug, Clone, Copy)]
pub struct OverrunEvent {
    /// Step.
    pub k: u64,
    /// `deadline-miss` or `late-command`.
    pub kind: &'static str,
    /// How late, ns: the loop behind its deadline, or the command behind the answer time.
    pub late_ns: u64,
    /// Periods not executed (skip policy).
    pub periods_skipped: u64,
    /// The stage that took the time.
    pub stage: &'static str,
}

/// Most overruns kept in the log (the counters go on beyond).
pub const OVERRUN_LOG: usize = 100_000;

/// Real-time pacing at 1 kHz on absolute deadlines.
pub struct Realtime {
    policy: OverrunPolicy,
    period_ns: u64,
    spin_ns: u64,
    timeout: Duration,
    who: String,
    total_periods: u64,
    hops: [HopRecorder; 5],
    deadline: u64,
    started: bool,
    prev_wake: Option<u64>,
    woke: u64,
    period: u64,
    returned_at: Option<u64>,
    prev_wake_ns: u64,
    prev_answer_ns: u64,
    prev_compute_ns: u64,
    consecutive_late: u64,
    stale: u64,
    /// `stale` at the last answer on time (answers that came too late since).
    stale_at_on_time: u64,
    /// When the last answer came, on time or not, ns (0: none yet). A link that answers, each
    /// answer too late, is alive: its steps are late (counted, safe state), not silent.
    last_heard_ns: u64,
    // The previous step started late too: the same overrun event goes on.
    in_overrun: bool,
    /// Counters.
    pub timing: PlantTiming,
    log: Vec<OverrunEvent>,
}

const WAKE_UP: usize = 0;
const JITTER: usize = 1;
const ROUND_TRIP: usize = 2;
const COMPUTE: usize = 3;
const C2P: usize = 4;

impl Realtime {
    /// For the plan's run; period 0 starts 10 periods after this call.
    pub fn new(plan: &RunPlan) -> Realtime {
        let n = plan.steps;
        let hop = |h| HopRecorder::new(h, n, 1000);
        Realtime {
            policy: plan.overrun,
            period_ns: plan.period_ns(),
            spin_ns: plan.spin_us * 1000,
            timeout: plan.watchdog(),
            who: plan.answerer(),
            total_periods: n,
            hops: [
                hop(Hop::WakeUp),
                hop(Hop::PeriodJitter),
                hop(Hop::RoundTrip),
                hop(Hop::PlantCompute),
                hop(Hop::ControllerToPlant),
            ],
            deadline: rt::monotonic_ns() + 10 * plan.period_ns(),
            started: false,
            prev_wake: None,
            woke: 0,
            period: 0,
            returned_at: None,
            prev_wake_ns: 0,
            prev_answer_ns: 0,
            prev_compute_ns: 0,
            consecutive_late: 0,
            stale: 0,
            stale_at_on_time: 0,
            last_heard_ns: 0,
            in_overrun: false,
            timing: PlantTiming {
                periods: n,
                executed_periods: 0,
                deadline_misses: 0,
                overruns: 0,
                overrun_policy: plan.overrun,
                overruns_logged: 0,
                overruns_not_logged: 0,
                late_commands: 0,
                late_commands_outside_faults: 0,
            },
            log: Vec::with_capacity(OVERRUN_LOG),
        }
    }

    fn record_event(&mut self, e: OverrunEvent) {
        if self.log.len() < self.log.capacity() {
            self.log.push(e);
            self.timing.overruns_logged += 1;
        } else {
            self.timing.overruns_not_logged += 1;
        }
    }

    /// The stage of the previous step that took the most time: where an overrun came from.
    fn guilty_stage(&self) -> &'static str {
        let s = [
            (self.prev_wake_ns, "wake-up"),
            (self.prev_answer_ns, "controller"),
            (self.prev_compute_ns, "plant-compute"),
        ];
        s.iter().max_by_key(|x| x.0).map_or("wake-up", |x| x.1)
    }

    /// The overrun and late-command log.
    pub fn log(&self) -> &[OverrunEvent] {
        &self.log
    }

    /// The hops' recorders.
    pub fn hops(&self) -> &[HopRecorder] {
        &self.hops
    }

    /// Whole-run percentiles per hop.
    pub fn latencies(&self) -> Latencies {
        self.hops
            .iter()
            .map(|h| (h.hop(), h.percentiles()))
            .collect()
    }

    /// Writes `overruns.csv`.
    pub fn write_overruns(&self, path: &std::path::Path) -> std::io::Result<()> {
        use std::fmt::Write;
        let mut s = String::from("k,t_s,kind,late_ns,periods_skipped,stage\n");
        for e in &self.log {
            let _ = writeln!(
                s,
                "{},{:.3},{},{},{},{}",
                e.k,
                e.k as f64 * crate::DT_S,
                e.kind,
                e.late_ns,
                e.periods_skipped,
                e.stage
            );
        }
        crate::files::write_atomic(path, s.as_bytes())
    }
}

impl Pacer for Realtime {
    fn start(&mut self, k: u64) -> Result<u64, Stop> {
        if rt::stop_requested() {
            return Err(Stop::Signal);
        }
        let now = rt::monotonic_ns();
        if let Some(r) = self.returned_at {
            self.prev_compute_ns = now.saturating_sub(r);
            self.hops[COMPUTE].record(self.period, self.prev_compute_ns);
        }
        if self.started {
            self.deadline += self.period_ns;
        }
        self.started = true;
        let half = self.period_ns / 2;
        let late = now > self.deadline + half;
        if late {
            // Less than half a period left for this step's answer: a deadline miss. One stall is
            // one overrun event, however many late periods it makes (catch-up works through them
            // one by one): only the first late step of an episode counts, logs and can halt.
            let new_event = !self.in_overrun;
            self.in_overrun = true;
            let late_ns = now - self.deadline;
            let stage = self.guilty_stage();
            let skipped = match self.policy {
                OverrunPolicy::Skip => {
                    // Skip to the first period that still has its answer window ahead (none past
                    // the run's end: a stall over the end misses only the periods left).
                    let missed = ((late_ns - half) / self.period_ns + 1)
                        .min(self.total_periods.saturating_sub(self.period));
                    self.deadline += missed * self.period_ns;
                    self.period += missed;
                    self.timing.deadline_misses += missed;
                    missed
                }
                OverrunPolicy::CatchUp | OverrunPolicy::Halt { .. } => {
                    self.timing.deadline_misses += 1;
                    0
                }
            };
            if new_event {
                self.timing.overruns += 1;
                self.record_event(OverrunEvent {
                    k,
                    kind: "deadline-miss",
                    late_ns,
                    periods_skipped: skipped,
                    stage,
                });
                if let OverrunPolicy::Halt { after } = self.policy
                    && self.timing.overruns >= after
                {
                    return Err(Stop::Failed(format!(
                        "overrun policy halt:{after}: overrun {} at step {k} ({} µs late, stage {stage})",
                        self.timing.overruns,
                        late_ns / 1000
                    )));
                }
            }
        } else {
            self.in_overrun = false;
        }
        if self.period >= self.total_periods {
            return Err(Stop::Duration);
        }
        if self.spin_ns > 0 {
            rt::sleep_until_ns(self.deadline.saturating_sub(self.spin_ns));
            while rt::monotonic_ns() < self.deadline {
                std::hint::spin_loop();
            }
        } else {
            rt::sleep_until_ns(self.deadline);
        }
        let woke = rt::monotonic_ns();
        self.prev_wake_ns = woke.saturating_sub(self.deadline);
        self.hops[WAKE_UP].record(self.period, self.prev_wake_ns);
        if let Some(p) = self.prev_wake {
            let jitter = ((woke - p) as i64 - self.period_ns as i64).unsigned_abs();
            self.hops[JITTER].record(self.period, jitter);
        }
        self.prev_wake = Some(woke);
        self.woke = woke;
        self.period += 1;
        self.timing.executed_periods += 1;
        Ok(rt::monotonic_ns())
    }

    fn answer(&mut self, k: u64, ports: &mut PlantPorts) -> Result<Answer, Stop> {
        let period = self.period - 1;
        // Catching up, the answer time runs from the late wake-up, not the passed deadline.
        let answer_by = match self.policy {
            OverrunPolicy::CatchUp => self.woke.max(self.deadline),
            _ => self.deadline,
        } + self.period_ns / 2;
        let mut spins = 0u32;
        loop {
            if let Some(c) = ports.try_receive()? {
                if c.k == k {
                    let t = rt::monotonic_ns();
                    self.prev_answer_ns = t.saturating_sub(self.woke);
                    self.hops[ROUND_TRIP].record(period, self.prev_answer_ns);
                    if c.t_ns > 0 {
                        self.hops[C2P].record(period, t.saturating_sub(c.t_ns));
                    }
                    self.returned_at = Some(t);
                    self.consecutive_late = 0;
                    self.stale_at_on_time = self.stale;
                    self.last_heard_ns = t;
                    return Ok(Answer::OnTime(c));
                }
                self.stale += 1;
                self.last_heard_ns = rt::monotonic_ns();
                continue;
            }
            let t = rt::monotonic_ns();
            if t > answer_by {
                self.prev_answer_ns = t.saturating_sub(self.woke);
                self.timing.late_commands += 1;
                self.consecutive_late += 1;
                self.record_event(OverrunEvent {
                    k,
                    kind: "late-command",
                    late_ns: t - answer_by,
                    periods_skipped: 0,
                    stage: "controller",
                });
                // Silence is no answer at all for the watchdog's time: answers that come, each
                // after its step's time, are a slow peer (late commands, the safe state, a
                // failed verdict), not a dead one. An ECU 1.5 ms slower than its cycle ended
                // every run at step 100 as "dead" before (`virtual-ecu --answer-delay-us`).
                let silent = Duration::from_nanos(t.saturating_sub(self.last_heard_ns));
                if Duration::from_nanos(self.consecutive_late * self.period_ns) > self.timeout
                    && silent > self.timeout
                {
                    let came_late = match self.stale - self.stale_at_on_time {
                        0 => String::new(),
                        n => format!(
                            "; {n} answers came since, each after its step's answer time, the last {} ms ago",
                            silent.as_millis()
                        ),
                    };
                    return Err(Stop::Failed(format!(
                        "watchdog: {} did not answer step {k} within {} ms (no answer in time since step {}{came_late})",
                        self.who,
                        self.timeout.as_millis(),
                        k + 1 - self.consecutive_late
                    )));
                }
                self.returned_at = Some(t);
                return Ok(Answer::Late);
            }
            // Spin: the answer is microseconds away and this core is the plant's (at SCHED_FIFO a
            // yield would only run a peer of the same priority; after a while, let one run).
            spins += 1;
            if spins < Backoff::SPINS {
                std::hint::spin_loop();
            } else {
                std::thread::yield_now();
            }
        }
    }

    fn stale_commands(&self) -> u64 {
        self.stale
    }

    fn progress(&self) -> hil_samples::Progress {
        hil_samples::Progress {
            periods: self.period,
            deadline_misses: self.timing.deadline_misses,
            late_commands: self.timing.late_commands,
            ..Default::default()
        }
    }
}
