//! The HIL bench's runtime: what every process of a run is made of, so that each process binary
//! is a short loop and `bench-server` only plans, supervises and reports.
//!
//! - [`plan`]: the [`plan::RunPlan`] a run is (written once by `bench-server`, read by every
//!   process), its timing and overrun policy;
//! - [`summary`]: the typed summary each process writes at its end;
//! - [`stepper`]: the fixed-step engine as a pull API (`view` → command → `apply` → trace row);
//! - [`pacing`]: when a step starts and how long its command may take ([`pacing::Lockstep`],
//!   [`pacing::Realtime`]);
//! - [`shm`]: the iceoryx2 services and ports, with sequence numbers and loss counts;
//! - [`rt`]: the POSIX real-time calls, the stop flag, the counting allocator;
//! - [`latency`]: [`latency::Hop`], the one name of every timing figure, and its HdrHistogram files;
//! - [`faults`]: injected faults as functions of the step; [`gate`]: what the plant applies
//!   when a command is late, missing or dropped (hold, safe state, the ramp back);
//! - [`scenario`], [`trace`], [`files`]: the driver's inputs, the trace's CSV, the input files.
//!
//! The plant process, in outline (lockstep; the real one is `bench-server/src/bin/plant.rs`):
//!
//! ```no_run
//! use hil_runtime::pacing::{Answer, Lockstep, Pacer};
//! use hil_runtime::plan::RunPlan;
//! use hil_runtime::{files, shm::Link, stepper::{Command, Stepper}};
//!
//! let plan = RunPlan::read("out/plan.json".as_ref())?;
//! let scenario = files::scenario(plan.scenario.as_deref())?;
//! let params = files::params(plan.params.as_deref())?;
//! let mut stepper = Stepper::with_signals(&params, plan.mode, &scenario, &plan.signals)?;
//! let link = Link::open(&plan.run_id)?;
//! let mut ports = link.plant_ports()?;
//! let mut pacer = Lockstep::new(&plan);
//! let mut last = Command::zero();
//! while !stepper.done() {
//!     let k = stepper.k();
//!     let t_ns = pacer.start(k)?;
//!     let view = stepper.view(None);
//!     ports.send(hil_runtime::shm::state_sample(&view, t_ns))?;
//!     if let Answer::OnTime(c) = pacer.answer(k, &mut ports)? {
//!         last = hil_runtime::shm::command_of(&c);
//!     }
//!     let _row = stepper.apply(&last);
//! }
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

pub mod faults;
pub mod files;
pub mod gate;
pub mod latency;
pub mod pacing;
pub mod plan;
pub mod rt;
pub mod scenario;
pub mod shm;
pub mod stepper;
pub mod summary;
pub mod trace;

/// The bench's fixed step: 1 kHz.
pub const DT_S: f64 = 0.001;
