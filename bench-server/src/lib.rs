//! The bench's orchestration library: what `bench-server`'s commands are made of, so that
//! integration tests drive the same code as the command line. The runtime every process shares
//! (plans, summaries, the fixed-step engine, pacing, shared memory, real-time calls, latency
//! files, scenarios, traces) is the `hil-runtime` crate; this crate plans, supervises, judges and
//! reports:
//!
//! - [`offline`]: a deterministic single-process simulation of a scenario, and the model driven
//!   by a measured trace;
//! - [`metrics`]: the paper's drivability metrics (kick, jerk, initial bump, response time) and
//!   validation metrics (|a|rms, |v|rel, dominant frequencies), for any trace;
//! - [`compare`], [`plot`]: controlled vs uncontrolled, robustness grid, PNG figures;
//! - [`hil`], [`report`], [`budget`]: the HIL run's supervisor, its typed report and the budget
//!   verdicts; [`can_process`]: the io-bridge process's loops;
//! - [`bench`], [`doctor`]: benchmarks and the host's real-time fitness.
//!
//! ```
//! use bench_server::offline::{run, Drive, RunSpec};
//! use controller::ControllerSpec;
//! use hil_runtime::scenario::Scenario;
//! use plant::{Mode, Params};
//!
//! let spec = RunSpec {
//!     params: Params::default(),
//!     mode: Mode::CsSeries,
//!     scenario: Scenario::default_scenario(),
//!     drive: Drive::Scenario(ControllerSpec::Uncontrolled {}),
//! };
//! let r = run(&spec).unwrap();
//! let kick = r.tip_in.unwrap().kick_mps2.unwrap();
//! assert!(kick > 1.0, "the uncontrolled tip-in shuffles: kick {kick}");
//! ```

pub mod bench;
pub mod budget;
pub mod can_process;
pub mod can_tools;
pub mod compare;
pub mod compare_transitions;
pub mod doctor;
pub mod hil;
pub mod metrics;
pub mod offline;
pub mod plot;
pub mod report;
pub mod transitions;
