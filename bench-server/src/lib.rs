//! The bench's orchestration library: scenarios, offline runs, traces and their metrics.
//!
//! `bench-server` is the only crate of the workspace that knows about files, processes and
//! clocks. This library holds what its commands are made of, so that integration tests drive the
//! same code as the command line:
//!
//! - [`scenario`]: what the driver does (pedal, wheel torque, brake, grade), from TOML or CSV;
//! - [`offline`]: a deterministic single-process simulation of a scenario;
//! - [`trace`]: CSV tables, bit-exact round trips and the trace SHA-256;
//! - [`metrics`]: the paper's drivability metrics (kick, jerk, initial bump, response time) and
//!   validation metrics (|a|rms, |v|rel, dominant frequencies), for any trace;
//! - [`compare`], [`plot`]: controlled vs uncontrolled, robustness grid, PNG figures;
//! - [`hil`], [`shm`], [`rt`]: the HIL run's processes (`plant`, `controller`, `recorder`,
//!   `io-bridge`), their iceoryx2 services and the POSIX real-time calls;
//! - [`latency`], [`bench`](mod@bench), [`budget`], [`doctor`]: per-hop HdrHistogram files, benchmarks,
//!   budget verdicts and the host's real-time fitness.
//!
//! ```
//! use bench_server::offline::{run, ControllerKind, Drive, RunSpec};
//! use bench_server::scenario::Scenario;
//! use plant::{Mode, Params};
//!
//! let spec = RunSpec {
//!     params: Params::default(),
//!     mode: Mode::CsSeries,
//!     scenario: Scenario::default_scenario(),
//!     drive: Drive::Scenario(ControllerKind::Off),
//! };
//! let r = run(&spec).unwrap();
//! let kick = r.tip_in.unwrap().kick_mps2.unwrap();
//! assert!(kick > 1.0, "the uncontrolled tip-in shuffles: kick {kick}");
//! ```

pub mod bench;
pub mod budget;
pub mod compare;
pub mod doctor;
pub mod files;
pub mod hil;
pub mod latency;
pub mod metrics;
pub mod offline;
pub mod plot;
pub mod rt;
pub mod scenario;
pub mod shm;
pub mod trace;
