//! The bench's CAN side: frames from a real or virtual pedal or ECU in, vehicle state frames out.
//!
//! - [`CanFrame`]: the one frame type of every backend, with its compact text form `ID#DATA`;
//! - [`dbc`]: DBC files (via `can-dbc`) and the signal codec (both byte orders, signed, factor
//!   and offset, ranges, value tables, multiplexing, `GenMsgCycleTime`);
//! - [`mapping`]: which message and signal is the pedal, the brake, the mode request, the plant's
//!   outputs and an external ECU's torque requests (TOML, embedded default for [`dbc::BENCH_DBC`]);
//! - [`slcan`], [`cannelloni`], [`candump`]: the Lawicel ASCII protocol, cannelloni's UDP format
//!   and can-utils log files, as pure parsers and writers;
//! - [`backend`]: buses chosen by a URL-like string (`socketcan:can0`, `slcan:/dev/ttyACM0@500000`,
//!   `slcan-pty:/tmp/ecu.tty`, `udp://127.0.0.1:20000?bind=127.0.0.1:20001`, `log:run.log`).
//!
//! ```
//! use io_bridge::{CanFrame, dbc::Database};
//! let db = Database::bench_default();
//! let f = CanFrame::parse_compact("100#E803").unwrap(); // raw 1000 x 0.1 %
//! let d = db.message_of(&f).unwrap().decode(&f);
//! assert!(d.is_err(), "4-byte message, 2-byte frame: rejected");
//! let f = CanFrame::parse_compact("100#F4010000").unwrap();
//! let d = db.message_of(&f).unwrap().decode(&f).unwrap();
//! assert_eq!(d.value("PedalPosition"), Some(50.0));
//! ```

pub mod asc;
pub mod backend;
pub mod blf;
pub mod busload;
pub mod candump;
pub mod cannelloni;
pub mod dbc;
pub mod frame;
pub mod fuzzing;
pub mod mapping;
pub mod slcan;

pub use frame::{CanFrame, FrameError};
