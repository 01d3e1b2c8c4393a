//! The io-bridge process's work (the `io-bridge` binary is its command line): decoding and
//! encoding by hand, the bridge between a run's shared memory and CAN, the virtual ECU, the
//! virtual pedal and the recorder of a bus. The codec, the mapping and the buses are the pure
//! `io_bridge` library's; this module owns the loops, the clocks and the files.
//!
//! Buses: `socketcan:IFACE`, `slcan:PATH[@BITRATE]`, `slcan-pty:LINK`, `udp://HOST:PORT[?bind=..]`,
//! `log:FILE` (see `io_bridge::backend`).

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant, SystemTime};

use anyhow::{Context, Result, bail};
use serde_json::json;

use hil_runtime::latency::{Hop, HopRecorder};
use hil_runtime::plan::RunPlan;
use hil_runtime::rt;
use hil_runtime::scenario::Signal;
use hil_runtime::shm::Link;
use hil_runtime::stepper::Command;
use hil_runtime::summary::{BridgeCounters, BridgeSummary, write_summary_reserved};
use hil_samples::{DriverInput, FLAG_END, TorqueCommand};
use io_bridge::backend::{self, Bus, LogWriter};
use io_bridge::dbc::Database;
use io_bridge::mapping::{Mapping, PedalInput, PlantValues, TorqueRequest};
use io_bridge::{CanFrame, dbc::Mux};

/// The DBC and mapping files of a bus.
#[derive(clap::Args, Clone)]
pub struct DbcFiles {
    /// DBC file (default: the bench's embedded DBC).
    #[arg(long)]
    pub dbc: Option<PathBuf>,
    /// Signal mapping TOML (default: the embedded mapping of the embedded DBC).
    #[arg(long)]
    pub mapping: Option<PathBuf>,
}

/// The DBC of `files` (the embedded one without a path); warnings go to stderr.
pub fn load_db(files: &DbcFiles) -> Result<Database> {
    let Some(p) = &files.dbc else {
        return Ok(Database::bench_default());
    };
    let bytes = std::fs::read(p).with_context(|| format!("reading DBC {}", p.display()))?;
    let (text, encoding) = io_bridge::dbc::dbc_text(&bytes);
    let (db, warnings) =
        Database::parse(&text).map_err(|e| anyhow::anyhow!("DBC {}: {e}", p.display()))?;
    for w in encoding.into_iter().chain(warnings) {
        eprintln!("io-bridge: warning: {}: {w}", p.display());
    }
    Ok(db)
}

/// The signal mapping of `files` (embedded without paths).
pub fn load_mapping(files: &DbcFiles) -> Result<Mapping> {
    let db = load_db(files)?;
    match &files.mapping {
        Some(p) => {
            let text = std::fs::read_to_string(p)
                .with_context(|| format!("reading mapping {}", p.display()))?;
            Mapping::from_toml(&text, db).map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))
        }
        None if files.dbc.is_none() => Ok(Mapping::bench_default()),
        None => {
            bail!("--dbc without --mapping: say which signals carry what (see `io-bridge` docs)")
        }
    }
}

/// Opens a bus; an SLCAN device that does not exist yet is retried for `wait`.
pub fn open_bus(spec: &str, wait: Duration) -> Result<Box<dyn Bus>> {
    let start = Instant::now();
    loop {
        match backend::open(spec) {
            Ok(b) => return Ok(b),
            Err(e) if start.elapsed() < wait && spec.starts_with("slcan:") => {
                let _ = e;
                std::thread::sleep(Duration::from_millis(20));
            }
            Err(e) => return Err(e.into()),
        }
    }
}

/// Waits until frames sent on `bus` reach a peer (a virtual adapter: its host opened the
/// channel), at most 10 s.
pub fn wait_ready(bus: &mut dyn Bus) -> Result<()> {
    let ready_by = Instant::now() + Duration::from_secs(10);
    while !bus.ready()? {
        if rt::stop_requested() {
            bail!("{}: stopped while waiting for a peer", bus.describe());
        }
        if Instant::now() > ready_by {
            bail!("{}: no peer opened the bus within 10 s", bus.describe());
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    Ok(())
}

/// Decodes one `ID#DATA` frame and prints its signals.
pub fn decode(files: &DbcFiles, frame: &str, json: bool) -> Result<()> {
    let db = load_db(files)?;
    let f = CanFrame::parse_compact(frame)?;
    let m = db
        .message_of(&f)
        .with_context(|| format!("no message with id {:#x} in the DBC", f.id))?;
    let d = m.decode(&f)?;
    if json {
        let signals: Vec<_> = d
            .signals
            .iter()
            .map(|(s, v)| {
                let raw = s.raw_int(s.raw(&f.data));
                // Integers exactly (a 64-bit counter is not an f64).
                let value = match s.decode_int(&f.data) {
                    Some(i) => int_json(i),
                    None => json!(v),
                };
                json!({
                    "name": s.name,
                    "value": value,
                    "raw": int_json(raw),
                    "unit": s.unit,
                    "label": s.value_name(raw),
                })
            })
            .collect();
        println!(
            "{}",
            json!({
                "message": m.name,
                "id": f.id,
                "extended": f.extended,
                "signals": signals,
                "out_of_range": d.out_of_range,
            })
        );
    } else {
        println!("{} ({:#x}, {} bytes)", m.name, m.id, m.size);
        for (s, v) in &d.signals {
            let raw = s.raw_int(s.raw(&f.data));
            let label = s
                .value_name(raw)
                .map(|l| format!(" \"{l}\""))
                .unwrap_or_default();
            let flag = if d.out_of_range.contains(&s.name.as_str()) {
                "  OUT OF RANGE"
            } else {
                ""
            };
            println!("  {:<28} {v} {}{label}{flag}", s.name, s.unit);
        }
    }
    Ok(())
}

/// An integer as JSON: exact within 64 bits.
fn int_json(i: i128) -> serde_json::Value {
    u64::try_from(i)
        .map(|u| json!(u))
        .or_else(|_| i64::try_from(i).map(|x| json!(x)))
        .unwrap_or_else(|_| json!(i as f64))
}

/// Encodes a message from `NAME=VALUE` pairs and prints the frame.
pub fn encode(files: &DbcFiles, message: &str, signals: &[String], json: bool) -> Result<()> {
    let db = load_db(files)?;
    let m = db
        .message_by_name(message)
        .with_context(|| format!("no message {message:?} in the DBC"))?;
    let mut f = m.empty_frame();
    let mut clamped = Vec::new();
    // The multiplexor first, so that a page's signals land on a frame of that page.
    let mut pairs = Vec::new();
    for kv in signals {
        let (k, v) = kv
            .split_once('=')
            .with_context(|| format!("{kv:?}: signal values are NAME=VALUE"))?;
        // An integer stays exact (all 64 bits); anything else is a number.
        let x = match v.parse::<i128>() {
            Ok(i) => Err(i),
            Err(_) => Ok(v
                .parse::<f64>()
                .with_context(|| format!("{kv:?}: {v:?} is not a number"))?),
        };
        let is_mux = m.signal(k).is_some_and(|s| s.mux == Mux::Multiplexor);
        pairs.push((!is_mux, k.to_string(), x));
    }
    pairs.sort_by_key(|p| p.0);
    for (_, k, x) in pairs {
        let c = match x {
            Ok(x) => m.encode(&mut f, &k, x)?,
            Err(i) => m.encode_int(&mut f, &k, i)?,
        };
        if c {
            clamped.push(k);
        }
    }
    if json {
        println!("{}", json!({ "frame": f.to_string(), "clamped": clamped }));
    } else {
        println!("{f}");
        for c in clamped {
            eprintln!("io-bridge: warning: {c} clamped to its range");
        }
    }
    Ok(())
}

/// The `bridge` subcommand's flags.
#[derive(clap::Args)]
pub struct BridgeArgs {
    /// The run plan (started by bench-server run): run id, buses, files, core, output.
    #[arg(long, conflicts_with_all = ["run_id", "ecu", "pedal", "core", "out", "record"])]
    plan: Option<PathBuf>,
    /// Run id (without a plan).
    #[arg(long, required_unless_present = "plan")]
    run_id: Option<String>,
    /// Bus of an external ECU: state frames out, torque requests in.
    #[arg(long)]
    ecu: Option<String>,
    /// Bus of a pedal: pedal frames in, driver input out.
    #[arg(long)]
    pedal: Option<String>,
    #[command(flatten)]
    files: DbcFiles,
    /// Pin to this core.
    #[arg(long)]
    core: Option<usize>,
    /// Output directory (latency files of the CAN round trip, summary).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Steps of the run (sizes the histogram intervals).
    #[arg(long, default_value_t = 10_000)]
    steps: u64,
    /// Record every frame in and out to this candump log.
    #[arg(long)]
    record: Option<PathBuf>,
    /// SCHED_FIFO priority (0: SCHED_OTHER); a realtime plan's is below the controller's.
    #[arg(long, default_value_t = 0)]
    fifo: u8,
    /// What the ECU must state it was designed for (from the plan).
    #[arg(skip)]
    expected_identity: Option<io_bridge::mapping::EcuIdentity>,
    /// The scenario's CAN faults (from the plan).
    #[arg(skip)]
    faults: Vec<hil_runtime::faults::Fault>,
    /// A lockstep run (from the plan): an answer a fault makes impossible is said at once.
    #[arg(skip)]
    lockstep: bool,
    /// Hold the kernel's tty workers at this SCHED_FIFO priority (from the plan).
    #[arg(skip)]
    tty_workers_fifo: Option<u8>,
    /// Give up when no plant state arrives for this long, ms.
    #[arg(long, default_value_t = 10_000)]
    timeout_ms: u64,
}

/// The bridge's settings from its plan, where it has one.
fn from_plan(mut a: BridgeArgs) -> Result<BridgeArgs> {
    let Some(path) = a.plan.take() else {
        return Ok(a);
    };
    let plan = RunPlan::read(&path)?;
    rt::die_with_parent(plan.supervisor_pid).map_err(anyhow::Error::msg)?;
    let can = plan.can.clone().context("the plan has no CAN side")?;
    a.run_id = Some(plan.run_id.clone());
    a.ecu = can.ecu;
    a.pedal = can.pedal;
    a.files = DbcFiles {
        dbc: can.dbc,
        mapping: can.mapping,
    };
    a.core = plan.cores.bridge;
    a.out = Some(plan.out.clone());
    a.steps = plan.steps;
    a.record = Some(can.record);
    if plan.realtime() {
        let buses = [a.ecu.as_deref(), a.pedal.as_deref()];
        a.fifo = fifo_for(
            &buses,
            hil_runtime::plan::BRIDGE_PRIORITY,
            plan.tty_workers_fifo.is_some(),
        );
    }
    a.faults = hil_runtime::files::scenario(plan.scenario.as_deref())?.faults;
    a.lockstep = !plan.realtime();
    a.tty_workers_fifo = plan.tty_workers_fifo;
    if a.ecu.is_some() && load_mapping(&a.files)?.has_identity() {
        let params = hil_runtime::files::params(plan.params.as_deref())?;
        a.expected_identity = Some(ecu_identity_of(plan.mode, &params));
    }
    Ok(a)
}

/// What an ECU designed for `mode` on `params` states: the mode's index and the first 32 bits
/// of the SHA-256 of the parameters (as JSON).
pub fn ecu_identity_of(
    mode: plant::Mode,
    params: &plant::Params,
) -> io_bridge::mapping::EcuIdentity {
    let json = serde_json::to_vec(params).unwrap_or_default();
    let h = hil_runtime::trace::sha256_hex(&json);
    io_bridge::mapping::EcuIdentity {
        mode: plant::Mode::ALL
            .iter()
            .position(|m| *m == mode)
            .unwrap_or(0) as u64,
        config_hash: u64::from_str_radix(&h[..8], 16).unwrap_or(0),
    }
}

/// The SCHED_FIFO priority for a process on the CAN path of `buses`: `priority`, except over a
/// tty (SLCAN on a serial port or a pty) whose kernel workers are not real-time
/// (`tty_workers_realtime`, see [`rt::TtyWorkers`]): the kernel moves tty bytes in workqueue
/// threads, which a real-time bridge or ECU on the same cores starves (measured: 20 % late
/// commands instead of 0.3 % over `slcan-pty:`), so it stays SCHED_OTHER then.
pub fn fifo_for(buses: &[Option<&str>], priority: u8, tty_workers_realtime: bool) -> u8 {
    let tty = buses
        .iter()
        .flatten()
        .any(|b| hil_runtime::plan::is_tty_bus(b));
    if tty && !tty_workers_realtime {
        0
    } else {
        priority
    }
}

/// What a CAN fault did to a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CanEffect {
    /// Untouched.
    None,
    /// Not delivered.
    Dropped,
    /// Delivered with one payload bit flipped.
    Corrupted,
}

struct CanFaultEntry {
    k0: u64,
    k1: u64,
    id: u32,
    extended: bool,
    corrupt: bool,
    rate: f64,
    seed: u64,
    /// Frames of the message seen so far (the draw's frame number).
    seen: u64,
}

/// A run's `can_drop` and `can_corrupt` faults, resolved against the DBC: which frames the
/// bridge drops or corrupts, between the bench and the bus, in both directions. Frame `n` of a
/// message (every frame of it counted from the start of the run, in or out of the fault's
/// window) is hit when it passes during the fault's steps and its draw
/// ([`hil_runtime::faults::can_draw`]) is below the rate: the same frames in every run of a
/// lockstep scenario.
pub struct CanFaults {
    list: Vec<CanFaultEntry>,
    /// Frames dropped.
    pub dropped: u64,
    /// Frames corrupted.
    pub corrupted: u64,
}

impl CanFaults {
    /// The CAN faults of `faults` on the messages of `db` (other kinds are ignored).
    pub fn new(faults: &[hil_runtime::faults::Fault], db: &Database) -> Result<CanFaults> {
        let mut list = Vec::new();
        for (i, f) in faults.iter().enumerate() {
            let Some((message, rate, seed)) = f.kind.can() else {
                continue;
            };
            let m = db.message_by_name(message).with_context(|| {
                format!("fault[{i}].message: no message {message:?} in the DBC")
            })?;
            let (k0, k1) = f.steps();
            list.push(CanFaultEntry {
                k0,
                k1,
                id: m.id,
                extended: m.extended,
                corrupt: matches!(f.kind, hil_runtime::faults::FaultKind::CanCorrupt { .. }),
                rate,
                seed,
                seen: 0,
            });
        }
        Ok(CanFaults {
            list,
            dropped: 0,
            corrupted: 0,
        })
    }

    /// Whether there are any.
    pub fn is_empty(&self) -> bool {
        self.list.is_empty()
    }

    /// Applies the faults to a frame passing at step `k`.
    pub fn apply(&mut self, k: u64, f: &mut CanFrame) -> CanEffect {
        if f.error || self.list.is_empty() {
            return CanEffect::None;
        }
        let (mut drop, mut corrupt) = (false, false);
        for e in self
            .list
            .iter_mut()
            .filter(|e| e.id == f.id && e.extended == f.extended)
        {
            let n = e.seen;
            e.seen += 1;
            if k < e.k0 || k >= e.k1 {
                continue;
            }
            let (u, bits) = hil_runtime::faults::can_draw(e.seed, e.id, n);
            if u >= e.rate {
                continue;
            }
            if !e.corrupt {
                drop = true;
            } else if f.dlc > 0 && !f.rtr {
                let bit = (bits % (u64::from(f.dlc) * 8)) as usize;
                f.data[bit / 8] ^= 1 << (bit % 8);
                corrupt = true;
            }
        }
        if drop {
            self.dropped += 1;
            CanEffect::Dropped
        } else if corrupt {
            self.corrupted += 1;
            CanEffect::Corrupted
        } else {
            CanEffect::None
        }
    }
}

/// Lockstep: tells the plant that step `k` has no command and will get none (a CAN fault took
/// the ECU's answer or the frame it answers), so it does not wait for its watchdog.
fn publish_none(ports: &mut Option<hil_runtime::shm::ControllerPorts>, k: u64) -> Result<()> {
    if let Some(p) = ports.as_mut() {
        p.send(TorqueCommand {
            k,
            wheel_torque_req_nm: f64::NAN,
            flags: hil_samples::COMMAND_NONE,
            ..Default::default()
        })?;
    }
    Ok(())
}

/// How long the bridge blocks in its bus's poll when idle (an ECU frame or a plant state ends
/// it at once... a state only at the next wake-up: this bounds the state's delay).
const IDLE_WAIT_US: u64 = 20;

/// Bridges a run's shared memory and its CAN buses until the plant's end of run.
pub fn bridge(a: BridgeArgs) -> Result<()> {
    rt::install_stop_handler().map_err(anyhow::Error::msg)?;
    let a = from_plan(a)?;
    let run_id = a.run_id.clone().context("--run-id or --plan")?;
    if a.ecu.is_none() && a.pedal.is_none() {
        bail!("bridge: give --ecu BUS and/or --pedal BUS");
    }
    let mapping = load_mapping(&a.files)?;
    let pinned = a.core.map(rt::pin_to_core);
    // Room for the summary, whatever fills the disk meanwhile.
    let reserve = a
        .out
        .as_deref()
        .map(|d| hil_runtime::files::Reserve::take(d, "io-bridge", 64 << 10));
    // The kernel's threads that move a tty's bytes, real-time for the run (from a thread of its
    // own, started before this one turns SCHED_FIFO).
    let tty_hold = a.tty_workers_fifo.map(rt::TtyWorkersHold::start);
    // On the CAN path of a realtime run: SCHED_FIFO below the plant and the controller, memory
    // locked (held until the process ends).
    let setup = match a.fifo {
        0 => rt::RealtimeSetup::default(),
        p => rt::RealtimeSetup::enter(p),
    };
    // Idle waits are 20 µs polls: they must not be stretched to the default 50 µs slack.
    let _ = rt::set_timer_slack_ns(1000);
    let mut ecu_bus = a
        .ecu
        .as_deref()
        .map(|s| open_bus(s, Duration::ZERO))
        .transpose()?;
    let mut pedal_bus = match (&a.pedal, &a.ecu) {
        (Some(p), Some(e)) if p == e => None, // one bus for both: read pedal frames on it
        (Some(p), _) => Some(open_bus(p, Duration::ZERO)?),
        _ => None,
    };
    let mut log = a
        .record
        .as_ref()
        .map(|p| LogWriter::create(&p.to_string_lossy(), "can0"))
        .transpose()?;
    // A virtual adapter has no peer until its host opens the channel: wait for it before the
    // plant can start, so no step's state frames go nowhere.
    for bus in [ecu_bus.as_mut(), pedal_bus.as_mut()].into_iter().flatten() {
        wait_ready(&mut **bus)?;
    }
    let link = Link::open(&run_id)?;
    let mut ports = if ecu_bus.is_some() {
        Some(link.controller_ports()?)
    } else {
        None
    };
    let mut driver_out = if a.pedal.is_some() {
        Some(link.driver_outbox()?)
    } else {
        None
    };
    if ports.is_some() {
        link.wait_for_peer(false, Duration::from_secs(10))?;
    }
    let modulus = mapping.counter_modulus();
    let start_wall = SystemTime::now();
    let mut can_rtt = HopRecorder::new(Hop::CanRoundTrip, a.steps + 1, 1000);
    let mut stats = BridgeCounters::default();
    let mut frames: Vec<CanFrame> = Vec::with_capacity(8);
    let mut pending: Option<(u64, u64)> = None;
    let mut last_state = Instant::now();
    let timeout = Duration::from_millis(a.timeout_ms);
    let loop_start = Instant::now();
    let mut ended = false;
    let mut wait = Duration::ZERO;
    let mut can_faults = CanFaults::new(&a.faults, mapping.database())?;
    let lockstep = a.lockstep;
    // The step frames pass at: the state's being answered, else the last state's (a bridge
    // without plant states: ms since its loop started).
    let mut last_k: Option<u64> = None;
    // A CAN fault hit the frames of the pending step.
    let mut pending_hit = false;
    let mut scratch = PlantValues::default();
    // What the ECU states it was designed for (its identity frames), checked at the end.
    let ecu_identity = std::cell::Cell::new(None::<io_bridge::mapping::EcuIdentity>);
    let identity_mismatch = std::cell::Cell::new(None::<io_bridge::mapping::EcuIdentity>);
    let frame_in = |f: &CanFrame,
                    stats: &mut BridgeCounters,
                    pending: &mut Option<(u64, u64)>,
                    ports: &mut Option<hil_runtime::shm::ControllerPorts>,
                    driver_out: &mut Option<hil_runtime::shm::Outbox<DriverInput>>,
                    can_rtt: &mut HopRecorder,
                    log: &mut Option<LogWriter>,
                    faults: (&mut CanFaults, u64, bool),
                    from_ecu: bool|
     -> Result<()> {
        // The log holds what the bus carried; a fault acts between the bus and the bridge.
        if let Some(l) = log.as_mut() {
            l.write(f)?;
        }
        if f.error {
            return Ok(()); // counted by the bus
        }
        let (cf, k_now, pending_hit) = faults;
        let mut f = *f;
        let effect = cf.apply(k_now, &mut f);
        let f = &f;
        // Lockstep: the ECU answers a step once; when a fault took or spoilt that answer, no
        // other comes, and the plant is told so.
        let no_answer = |stats: &mut BridgeCounters,
                         pending: &mut Option<(u64, u64)>,
                         ports: &mut Option<hil_runtime::shm::ControllerPorts>|
         -> Result<()> {
            if let Some((k, _)) = *pending
                && lockstep
                && (effect != CanEffect::None || pending_hit)
            {
                publish_none(ports, k)?;
                stats.no_answer_steps += 1;
                *pending = None;
            }
            Ok(())
        };
        if effect == CanEffect::Dropped {
            stats.fault_dropped_frames += 1;
            if from_ecu && mapping.decode_torque(f).is_some() {
                no_answer(stats, pending, ports)?;
            }
            return Ok(());
        }
        stats.fault_corrupted_frames += (effect == CanEffect::Corrupted) as u64;
        if from_ecu && let Some(r) = mapping.decode_torque(f) {
            stats.torque_requests += 1;
            match r {
                Ok(t) => match *pending {
                    Some((k, sent)) if t.counter == k % modulus => {
                        let now = rt::monotonic_ns();
                        if let Some(p) = ports.as_mut() {
                            p.send(TorqueCommand {
                                k,
                                t_ns: now,
                                torque_nm: t.torque_nm,
                                wheel_torque_req_nm: f64::NAN,
                                ..Default::default()
                            })?;
                        }
                        can_rtt.record(stats.commands_published, now.saturating_sub(sent));
                        stats.commands_published += 1;
                        *pending = None;
                    }
                    // An answer to an older step (late), or with a wrong counter.
                    _ => {
                        stats.stale_torque_requests += 1;
                        // Realtime: passed on under the step it answers, which the plant has
                        // left (it counts it stale and holds): it hears a slow ECU, late, where
                        // dropping it here would make it a silent, dead one.
                        if !lockstep && let (Some(p), Some((kp, _))) = (ports.as_mut(), *pending) {
                            let behind = kp.wrapping_sub(t.counter) % modulus;
                            p.send(TorqueCommand {
                                k: kp.saturating_sub(behind.max(1)),
                                t_ns: rt::monotonic_ns(),
                                torque_nm: t.torque_nm,
                                wheel_torque_req_nm: f64::NAN,
                                ..Default::default()
                            })?;
                        }
                        no_answer(stats, pending, ports)?;
                    }
                },
                Err(_) => {
                    stats.rejected_frames += 1;
                    no_answer(stats, pending, ports)?;
                }
            }
            return Ok(());
        }
        if let Some(r) = mapping.decode_pedal(f) {
            stats.pedal_frames += 1;
            match r {
                Ok((p, flagged)) => {
                    stats.flagged_values += flagged as u64;
                    if let Some(d) = driver_out.as_mut() {
                        d.send(DriverInput {
                            t_ns: rt::monotonic_ns(),
                            pedal_pct: p.pedal_pct,
                            brake_torque_nm: p.brake_torque_nm,
                            ..Default::default()
                        })?;
                    }
                }
                Err(_) => stats.rejected_frames += 1,
            }
            return Ok(());
        }
        if mapping.decode_mode(f).is_some() {
            stats.mode_requests += 1;
            return Ok(());
        }
        if from_ecu && let Some(id) = mapping.decode_identity(f) {
            stats.identity_frames += 1;
            if a.expected_identity.is_some_and(|e| e != id) && identity_mismatch.get().is_none() {
                identity_mismatch.set(Some(id));
            }
            ecu_identity.set(Some(id));
            return Ok(());
        }
        stats.unknown_ids += 1;
        Ok(())
    };
    loop {
        let mut busy = false;
        if let Some(p) = ports.as_mut()
            && let Some(s) = p.try_receive()?
        {
            busy = true;
            last_state = Instant::now();
            let end = s.flags & FLAG_END != 0;
            let v = PlantValues {
                step: s.k,
                speed_mps: s.speed_mps,
                accel_mps2: s.accel_mps2,
                pedal_pct: s.pedal_pct,
                machine_speed_rad_s: s.machine_speed_rad_s,
                wheel_speed_rad_s: s.wheel_speed_rad_s,
                status: if end { 2.0 } else { 0.0 },
            };
            frames.clear();
            stats.clamped_state_values += mapping.encode_state(&v, &mut frames) as u64;
            // CAN faults on the way out (never on the end of run: the ECU must learn it).
            let mut dropped = 0u64; // bit i: frame i not sent
            let mut hit = false;
            if !end && !can_faults.is_empty() {
                for (i, f) in frames.iter_mut().enumerate().take(64) {
                    match can_faults.apply(s.k, f) {
                        CanEffect::None => {}
                        CanEffect::Dropped => {
                            dropped |= 1 << i;
                            hit = true;
                            stats.fault_dropped_frames += 1;
                        }
                        CanEffect::Corrupted => {
                            hit = true;
                            stats.fault_corrupted_frames += 1;
                        }
                    }
                }
            }
            let sent = rt::monotonic_ns();
            if let Some(bus) = ecu_bus.as_mut() {
                for (i, f) in frames.iter().enumerate() {
                    if i < 64 && dropped & (1 << i) != 0 {
                        continue;
                    }
                    bus.send(f)?;
                    if let Some(l) = log.as_mut() {
                        l.write(f)?;
                    }
                }
            }
            stats.state_frames_out += frames.len() as u64 - u64::from(dropped.count_ones());
            if end {
                ended = true;
                break;
            }
            stats.states += 1;
            last_k = Some(s.k);
            pending = Some((s.k, sent));
            pending_hit = hit;
            // Lockstep: the ECU computes on a step's last state frame; when the fault took it
            // (or spoilt it past recognition), the step gets no answer.
            if hit && lockstep {
                let triggered = frames.iter().enumerate().any(|(i, f)| {
                    (i >= 64 || dropped & (1 << i) == 0)
                        && matches!(mapping.decode_state(f, &mut scratch), Some(Ok(true)))
                });
                if !triggered {
                    publish_none(&mut ports, s.k)?;
                    stats.no_answer_steps += 1;
                    pending = None;
                }
            }
        }
        if let Some(bus) = ecu_bus.as_mut() {
            // Idle: block in the bus's poll for a little (an ECU answer wakes it at once), so a
            // core shared with the ECU is free for it.
            let mut w = wait;
            while let Some(f) = bus.recv(w)? {
                w = Duration::ZERO;
                busy = true;
                let k_now = pending
                    .map(|p| p.0)
                    .or(last_k)
                    .unwrap_or_else(|| loop_start.elapsed().as_millis() as u64);
                frame_in(
                    &f,
                    &mut stats,
                    &mut pending,
                    &mut ports,
                    &mut driver_out,
                    &mut can_rtt,
                    &mut log,
                    (&mut can_faults, k_now, pending_hit),
                    true,
                )?;
            }
        }
        if let Some(bus) = pedal_bus.as_mut() {
            while let Some(f) = bus.recv(Duration::ZERO)? {
                busy = true;
                let k_now = pending
                    .map(|p| p.0)
                    .or(last_k)
                    .unwrap_or_else(|| loop_start.elapsed().as_millis() as u64);
                frame_in(
                    &f,
                    &mut stats,
                    &mut pending,
                    &mut ports,
                    &mut driver_out,
                    &mut can_rtt,
                    &mut log,
                    (&mut can_faults, k_now, pending_hit),
                    false,
                )?;
            }
        }
        // A pedal-only bridge fed by a replayed log ends with the log (a throughput run).
        if ports.is_none() && pedal_bus.as_ref().is_some_and(|b| b.finished()) {
            break;
        }
        if ports.is_some() && last_state.elapsed() > timeout {
            bail!(
                "no plant state for {} ms: the plant stopped",
                timeout.as_millis()
            );
        }
        if rt::stop_requested()
            && (ports.is_none() || last_state.elapsed() > Duration::from_secs(1))
        {
            break;
        }
        wait = if busy {
            Duration::ZERO
        } else {
            if ecu_bus.is_none() {
                rt::sleep_until_ns(rt::monotonic_ns() + 20_000);
            }
            Duration::from_micros(IDLE_WAIT_US)
        };
    }
    let loop_s = loop_start.elapsed().as_secs_f64();
    if let Some(l) = log.as_mut() {
        l.flush()?;
    }
    if let Some(dir) = &a.out {
        can_rtt
            .write_files(&dir.join("latency"), start_wall, Duration::from_millis(1))
            .with_context(|| format!("writing {}", dir.display()))?;
    }
    let tty_workers = tty_hold.map(rt::TtyWorkersHold::finish);
    let bus_stats = |b: &Option<Box<dyn Bus>>| b.as_ref().map(|b| b.stats());
    let frames_total = stats.state_frames_out + stats.torque_requests + stats.pedal_frames;
    let summary = BridgeSummary {
        ended_by_plant: ended,
        pinned,
        loop_s,
        frames_per_s: frames_total as f64 / loop_s.max(1e-9),
        counters: stats,
        states_lost: ports.as_ref().map_or(0, |p| p.lost()),
        ecu_bus: bus_stats(&ecu_bus),
        pedal_bus: bus_stats(&pedal_bus),
        latency: [(Hop::CanRoundTrip, can_rtt.percentiles())]
            .into_iter()
            .collect(),
        fifo_priority: (a.fifo > 0).then_some(a.fifo),
        ecu_identity: identity_mismatch.get().or(ecu_identity.get()),
        expected_identity: a.expected_identity,
        degraded_reasons: setup
            .degraded
            .iter()
            .cloned()
            .chain(tty_workers.as_ref().and_then(|t| t.error.clone()))
            .collect(),
        tty_workers,
    };
    match (&a.out, reserve) {
        (Some(dir), Some(reserve)) => write_summary_reserved(reserve, dir, "io-bridge", &summary)
            .context("writing the bridge's summary")?,
        _ => println!("{}", serde_json::to_string(&summary)?),
    }
    Ok(())
}

/// The configured controller as an external ECU on `bus` until the bench says the run is over.
#[allow(clippy::too_many_arguments)] // one per flag
pub fn virtual_ecu(
    core: Option<usize>,
    fifo: Option<u8>,
    answer_delay_us: u64,
    bus: &str,
    mode: &str,
    params: Option<&Path>,
    controller_config: Option<&Path>,
    files: &DbcFiles,
    wait_ms: u64,
    timeout_ms: u64,
) -> Result<()> {
    rt::install_stop_handler().map_err(anyhow::Error::msg)?;
    let mode: plant::Mode = mode.parse()?;
    let params = hil_runtime::files::params(params)?;
    let spec = hil_runtime::files::controller_spec(controller_config)?;
    let mut ctl = spec.build(&params, mode, hil_runtime::DT_S)?;
    let n_signals = ctl.signal_names().len();
    let mapping = load_mapping(files)?;
    let n = rt::cpu_count();
    if let Some(c) = core.or((n >= 2).then_some(n - 1)) {
        rt::pin_to_core(c);
    }
    // An ECU is a real-time controller: SCHED_FIFO (over a tty only when its kernel workers are
    // real-time, as a realtime `bench-server run` holds them: see `fifo_for`), memory locked; a
    // refused call is said, not fatal.
    let fifo = fifo.unwrap_or_else(|| {
        let p = fifo_for(
            &[Some(bus)],
            hil_runtime::plan::ECU_PRIORITY,
            rt::tty_workers_realtime(),
        );
        if p == 0 {
            eprintln!(
                "virtual-ecu: SCHED_OTHER: the kernel's tty workers are SCHED_OTHER (a realtime bench-server run raises them; --fifo N to force)"
            );
        }
        p
    });
    let _setup = match fifo {
        0 => rt::RealtimeSetup::default(),
        p => {
            let s = rt::RealtimeSetup::enter(p);
            for d in &s.degraded {
                eprintln!("virtual-ecu: degraded: {d}");
            }
            s
        }
    };
    let mut bus = open_bus(bus, Duration::from_millis(wait_ms))?;
    let identity = ecu_identity_of(mode, &params);
    let mut identity_due = 0u64;
    let mut v = PlantValues::default();
    let mut steps = 0u64;
    let mut rejected = 0u64;
    let mut last = Instant::now();
    let timeout = Duration::from_millis(timeout_ms);
    let mut k = 0u64;
    let mut stale_skipped = 0u64;
    'run: loop {
        let Some(first) = bus.recv(Duration::from_millis(50))? else {
            if last.elapsed() > timeout {
                bail!("virtual ECU: no state frame for {} ms", timeout.as_millis());
            }
            if rt::stop_requested() {
                break;
            }
            continue;
        };
        last = Instant::now();
        // Every complete step is computed (the controller's filters run at 1 kHz), but after a
        // stall only the newest step is answered: an answer to an old step is useless to the
        // bench and would keep this ECU a step behind for ever.
        let mut answer: Option<TorqueRequest> = None;
        let mut next = Some(first);
        while let Some(f) = next {
            match mapping.decode_state(&f, &mut v) {
                Some(Ok(true)) => {
                    if v.status >= 2.0 {
                        break 'run;
                    }
                    let view = hil_runtime::stepper::StepView {
                        k,
                        pedal_pct: v.pedal_pct,
                        brake_torque_nm: 0.0,
                        wheel_torque_req_nm: None,
                        sample: plant::Sample {
                            k,
                            accel_mps2: v.accel_mps2,
                            speed_mps: v.speed_mps,
                            machine_speed_rad_s: v.machine_speed_rad_s,
                            wheel_speed_rad_s: v.wheel_speed_rad_s,
                            ..Default::default()
                        },
                        applied: None,
                        faults: 0,
                        driveline: None,
                    };
                    let cmd = Command::from_controller(ctl.as_mut(), &view, n_signals);
                    stale_skipped += answer.is_some() as u64;
                    answer = Some(TorqueRequest {
                        torque_nm: cmd.torque.to_array(),
                        counter: v.step,
                    });
                    steps += 1;
                    k += 1;
                }
                Some(Ok(false)) | None => {}
                Some(Err(_)) => rejected += 1,
            }
            next = bus.recv(Duration::ZERO)?;
        }
        if let Some(t) = answer {
            let due = last + Duration::from_micros(answer_delay_us);
            if let Some(wait) = due.checked_duration_since(Instant::now()) {
                std::thread::sleep(wait);
            }
            bus.send(&mapping.encode_torque(&t)?)?;
        }
        // Its identity at the message's cycle (100 ms), from the first answer on.
        if mapping.has_identity() && steps >= identity_due {
            bus.send(&mapping.encode_identity(&identity)?)?;
            identity_due = steps + 100;
        }
    }
    println!(
        "{}",
        json!({
            "steps": steps,
            "answers_skipped_after_stalls": stale_skipped,
            "rejected_frames": rejected,
            "bus": bus.stats()
        })
    );
    Ok(())
}

/// Sends a scenario's pedal as frames at the pedal message's cycle time.
pub fn virtual_pedal(
    to: &str,
    profile: Option<&Path>,
    files: &DbcFiles,
    delay_ms: u64,
) -> Result<()> {
    rt::install_stop_handler().map_err(anyhow::Error::msg)?;
    let scenario = hil_runtime::files::scenario(profile)?;
    let mapping = load_mapping(files)?;
    let cycle_ms = mapping.pedal_cycle_ms().unwrap_or(10).max(1) as u64;
    let mut bus = open_bus(to, Duration::from_secs(10))?;
    // A virtual adapter: wait for its host (frames before that would go nowhere).
    wait_ready(&mut *bus)?;
    std::thread::sleep(Duration::from_millis(delay_ms));
    let start = rt::monotonic_ns();
    let mut n = 0u64;
    let mut sent = 0u64;
    loop {
        let t_s = (n * cycle_ms) as f64 / 1000.0;
        if t_s > scenario.duration_s || rt::stop_requested() {
            break;
        }
        // Absolute deadlines: frame n at start + n x cycle.
        rt::sleep_until_ns(start + n * cycle_ms * 1_000_000);
        let f = mapping.encode_pedal(&PedalInput {
            pedal_pct: scenario.at(Signal::PedalPct, t_s),
            brake_torque_nm: scenario.at(Signal::BrakeTorqueNm, t_s),
            counter: n,
        })?;
        bus.send(&f)?;
        // Drain what comes back (acks of a virtual adapter), so buffers never fill.
        while bus.recv(Duration::ZERO)?.is_some() {}
        sent += 1;
        n += 1;
    }
    // Stay until the peer closes the channel (or a second): closing a virtual adapter at once
    // would take the last frames with it.
    let linger = Instant::now();
    while linger.elapsed() < Duration::from_secs(1) && bus.ready()? && !to.starts_with("udp://") {
        while bus.recv(Duration::ZERO)?.is_some() {}
        std::thread::sleep(Duration::from_millis(5));
    }
    println!(
        "{}",
        json!({ "frames": sent, "cycle_ms": cycle_ms, "bus": bus.stats() })
    );
    Ok(())
}

/// Records a bus to a candump log.
pub fn record(from: &str, to: &Path, duration_s: Option<f64>, iface: &str) -> Result<()> {
    rt::install_stop_handler().map_err(anyhow::Error::msg)?;
    let mut bus = open_bus(from, Duration::from_secs(10))?;
    let mut w = LogWriter::create(&to.to_string_lossy(), iface)?;
    let start = Instant::now();
    let mut n = 0u64;
    let replay = from.starts_with("log:");
    let mut quiet_since = Instant::now();
    loop {
        if duration_s.is_some_and(|d| start.elapsed().as_secs_f64() >= d) || rt::stop_requested() {
            break;
        }
        match bus.recv(Duration::from_millis(20))? {
            Some(f) => {
                w.write(&f)?;
                n += 1;
                quiet_since = Instant::now();
            }
            // A replayed log is over when it has nothing more for a while.
            None if replay && quiet_since.elapsed() > Duration::from_millis(200) => break,
            None => {}
        }
    }
    w.flush()?;
    println!(
        "{}",
        json!({ "frames": n, "bus": bus.stats(), "log": to.display().to_string() })
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use hil_runtime::faults::{Fault, FaultKind};

    fn fault(t_s: f64, corrupt: bool, rate: f64) -> Fault {
        let (message, seed) = ("TorqueRequest".to_string(), 5);
        Fault {
            t_s,
            duration_s: 0.01,
            kind: if corrupt {
                FaultKind::CanCorrupt {
                    message,
                    rate,
                    seed,
                }
            } else {
                FaultKind::CanDrop {
                    message,
                    rate,
                    seed,
                }
            },
        }
    }

    fn frames(cf: &mut CanFaults, id: u32) -> Vec<(CanEffect, CanFrame)> {
        (0..30u64)
            .map(|k| {
                let mut f = CanFrame::new(id, false, &[0u8; 8]).unwrap();
                (cf.apply(k, &mut f), f)
            })
            .collect()
    }

    #[test]
    fn can_faults_hit_their_message_in_their_window_as_the_seed_says() {
        let db = Database::bench_default();
        let list = [fault(0.010, false, 0.5), fault(0.020, true, 1.0)];
        let mut a = CanFaults::new(&list, &db).unwrap();
        let mut b = CanFaults::new(&list, &db).unwrap();
        let fa = frames(&mut a, 0x300);
        assert_eq!(fa, frames(&mut b, 0x300), "the same frames hit");
        for (k, (e, f)) in fa.iter().enumerate() {
            let flipped: u32 = f.data.iter().map(|x| x.count_ones()).sum();
            match k {
                0..10 => assert_eq!((*e, flipped), (CanEffect::None, 0), "k {k}"),
                10..20 => assert!(*e != CanEffect::Corrupted && flipped == 0, "k {k}"),
                _ => assert_eq!((*e, flipped), (CanEffect::Corrupted, 1), "k {k}"),
            }
        }
        let dropped = fa.iter().filter(|x| x.0 == CanEffect::Dropped).count();
        assert!((1..10).contains(&dropped), "rate 0.5 of 10: {dropped}");
        assert_eq!((a.dropped as usize, a.corrupted), (dropped, 10));
        // Another message is never touched; a message the DBC lacks is an error.
        let mut c = CanFaults::new(&list, &db).unwrap();
        assert!(frames(&mut c, 0x200).iter().all(|x| x.0 == CanEffect::None));
        let mut bad = fault(0.0, false, 1.0);
        bad.kind = FaultKind::CanDrop {
            message: "Nope".into(),
            rate: 1.0,
            seed: 0,
        };
        let e = CanFaults::new(&[bad], &db).err().unwrap().to_string();
        assert!(e.contains("fault[0].message"), "{e}");
    }
}
