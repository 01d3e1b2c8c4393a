//! `io-bridge`: the bench's CAN side as a process.
//!
//! - `decode` / `encode`: check a DBC and a frame by hand;
//! - `bridge` (started by `bench-server run --ecu BUS` and/or `--pedal BUS`): sends the plant's
//!   state as frames every step and turns an external ECU's torque-request frames into the run's
//!   torque commands (matched by the echoed step counter; late or missing ones leave the plant to
//!   hold and then go to its safe state); turns pedal frames into the plant's driver input;
//! - `virtual-ecu`: the drivability controller as an external ECU on a bus (reads state frames,
//!   sends torque requests), so ECU-in-the-loop runs end to end without hardware;
//! - `virtual-pedal`: pedal frames from a scenario at the message's cycle time;
//! - `record`: any bus to a candump log;
//! - `send`, `replay`, `dump`, `busload`: cansend, canplayer, candump (with the DBC's signals)
//!   and canbusload on any of these buses.
//!
//! Buses: `socketcan:IFACE`, `slcan:PATH[@BITRATE]`, `slcan-pty:LINK`, `udp://HOST:PORT[?bind=..]`,
//! `log:FILE` (see `io_bridge::backend`).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;
use clap::{Parser, Subcommand};

use bench_server::can_process::{
    BridgeArgs, DbcFiles, bridge, decode, encode, record, virtual_ecu, virtual_pedal,
};
use bench_server::can_tools;

#[derive(Parser)]
#[command(name = "io-bridge", about = "CAN side of the HEV HIL bench")]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Decode one frame `ID#DATA` with a DBC.
    Decode {
        #[command(flatten)]
        files: DbcFiles,
        /// The frame, e.g. 1C4#0000000000FE0000.
        #[arg(long)]
        frame: String,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Encode a message from signal values: prints `ID#DATA`.
    Encode {
        #[command(flatten)]
        files: DbcFiles,
        /// Message name.
        #[arg(long)]
        message: String,
        /// Signal values, NAME=VALUE (unset signals are 0 raw).
        signals: Vec<String>,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Bridge a run's shared memory and CAN (started by bench-server run).
    Bridge(BridgeArgs),
    /// The drivability controller as an external ECU on a bus.
    VirtualEcu {
        /// The bus (e.g. slcan:/tmp/run/ecu.tty, the bridge's virtual adapter).
        #[arg(long)]
        bus: String,
        /// Operating mode.
        #[arg(long, default_value = "cs-series")]
        mode: String,
        /// Parameter TOML the controller is designed on.
        #[arg(long)]
        params: Option<PathBuf>,
        /// Controller TOML.
        #[arg(long)]
        controller_config: Option<PathBuf>,
        #[command(flatten)]
        files: DbcFiles,
        /// Keep trying to open the bus this long (the bridge may not have created it yet), ms.
        #[arg(long, default_value_t = 10_000)]
        wait_ms: u64,
        /// Stop after this long without a state frame, ms.
        #[arg(long, default_value_t = 5_000)]
        timeout_ms: u64,
        /// Pin to this core (default: the last core, away from the plant's core 0: the plant
        /// spins at SCHED_FIFO while it waits for an answer, and an ECU on its core could only
        /// answer after the wait gave up).
        #[arg(long)]
        core: Option<usize>,
        /// SCHED_FIFO priority (0: SCHED_OTHER; default 70, SCHED_OTHER over SLCAN, whose tty
        /// path runs in the kernel's SCHED_OTHER workers).
        #[arg(long)]
        fifo: Option<u8>,
        /// Answer each state this long after it came, µs: an ECU slower than its cycle (a
        /// realtime run then counts its answers late, holds and enters its safe state, and
        /// does not take it for a dead one).
        #[arg(long, default_value_t = 0)]
        answer_delay_us: u64,
    },
    /// Pedal frames from a scenario at the pedal message's cycle time.
    VirtualPedal {
        /// The bus.
        #[arg(long)]
        to: String,
        /// Scenario TOML with the pedal profile (default: the embedded tip-in/tip-out).
        #[arg(long)]
        profile: Option<PathBuf>,
        #[command(flatten)]
        files: DbcFiles,
        /// Wait this long before the first frame, ms (for a peer to connect).
        #[arg(long, default_value_t = 0)]
        delay_ms: u64,
    },
    /// Send frames (cansend): `io-bridge send BUS 123#DEADBEEF [18FEF100#01]...`.
    Send {
        /// The bus.
        bus: String,
        /// Frames, `ID#DATA` (3 hex digits: standard, 8: extended) or `ID#R` (remote).
        #[arg(required = true)]
        frames: Vec<String>,
        /// Rounds of the frames.
        #[arg(long, default_value_t = 1)]
        count: u64,
        /// One round every this many ms (0: as fast as the bus takes them).
        #[arg(long, default_value_t = 0.0)]
        every_ms: f64,
        /// Put the round number in the first 4 data bytes (little-endian).
        #[arg(long)]
        counter: bool,
    },
    /// Play a candump log onto a bus at its recorded timing (canplayer).
    Replay {
        /// The candump log.
        log: PathBuf,
        /// The bus.
        #[arg(long)]
        to: String,
        /// Faster (2) or slower (0.5) than recorded.
        #[arg(long, default_value_t = 1.0)]
        speed: f64,
        /// Play it again and again until stopped.
        #[arg(long = "loop")]
        looping: bool,
        /// Play it this many times (with --loop: 0, until stopped).
        #[arg(long)]
        loops: Option<u64>,
    },
    /// Print a bus's frames as they come, with the DBC's signals (candump).
    Dump {
        /// The bus.
        bus: String,
        #[command(flatten)]
        files: DbcFiles,
        /// Only frames with `ID[:MASK]` (hex; several: any of them).
        #[arg(long)]
        filter: Vec<String>,
        /// Stop after this many frames shown.
        #[arg(long)]
        count: Option<u64>,
        /// Stop after this long, s.
        #[arg(long)]
        duration_s: Option<f64>,
        /// One JSON object per frame.
        #[arg(long)]
        json: bool,
    },
    /// A bus's load (canbusload -e): bits on the wire with exact stuffing, per interval.
    Busload {
        /// The bus.
        bus: String,
        /// The bus's bitrate, bit/s.
        #[arg(long)]
        bitrate: u32,
        /// Report every this many ms.
        #[arg(long, default_value_t = 1000)]
        interval_ms: u64,
        /// Stop after this long, s.
        #[arg(long)]
        duration_s: Option<f64>,
    },
    /// Record a bus to a candump log.
    Record {
        /// The bus.
        #[arg(long)]
        from: String,
        /// The log file.
        #[arg(long)]
        to: PathBuf,
        /// Stop after this long, s (default: at SIGINT/SIGTERM, or the end of a replayed log).
        #[arg(long)]
        duration_s: Option<f64>,
        /// Interface name written in the log.
        #[arg(long, default_value = "can0")]
        iface: String,
    },
}

fn main() -> ExitCode {
    hil_runtime::rt::quiet_on_closed_stdout();
    match dispatch(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("io-bridge: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn dispatch(cli: Cli) -> Result<()> {
    match cli.cmd {
        Cmd::Decode { files, frame, json } => decode(&files, &frame, json),
        Cmd::Encode {
            files,
            message,
            signals,
            json,
        } => encode(&files, &message, &signals, json),
        Cmd::Bridge(a) => bridge(a),
        Cmd::VirtualEcu {
            bus,
            mode,
            params,
            controller_config,
            files,
            wait_ms,
            timeout_ms,
            core,
            fifo,
            answer_delay_us,
        } => virtual_ecu(
            core,
            fifo,
            answer_delay_us,
            &bus,
            &mode,
            params.as_deref(),
            controller_config.as_deref(),
            &files,
            wait_ms,
            timeout_ms,
        ),
        Cmd::VirtualPedal {
            to,
            profile,
            files,
            delay_ms,
        } => virtual_pedal(&to, profile.as_deref(), &files, delay_ms),
        Cmd::Record {
            from,
            to,
            duration_s,
            iface,
        } => record(&from, &to, duration_s, &iface),
        Cmd::Send {
            bus,
            frames,
            count,
            every_ms,
            counter,
        } => can_tools::send(&bus, &frames, count, every_ms, counter),
        Cmd::Replay {
            log,
            to,
            speed,
            looping,
            loops,
        } => can_tools::replay(
            &log,
            &to,
            speed,
            loops.unwrap_or(if looping { 0 } else { 1 }),
        ),
        Cmd::Dump {
            bus,
            files,
            filter,
            count,
            duration_s,
            json,
        } => can_tools::dump(&bus, &files, &filter, count, duration_s, json),
        Cmd::Busload {
            bus,
            bitrate,
            interval_ms,
            duration_s,
        } => can_tools::busload(&bus, bitrate, interval_ms, duration_s),
    }
}
