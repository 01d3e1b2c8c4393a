//! The iceoryx2 link between the `plant`, `controller`, `recorder` and `io-bridge` processes:
//! publish-subscribe services per run (`hev-hil/<run-id>/plant-state`, `.../torque-command`,
//! `.../trace`, `.../driver-input`) with explicit QoS.
//!
//! QoS: one publisher and at most two subscribers per service; a subscriber buffer of 64 samples
//! (64 ms at 1 kHz: a reader stalled by the VM, up to ~10 ms here, loses nothing; the trace:
//! [`TRACE_BUFFER`], seconds of slack for a recorder at low priority); safe overflow (a stalled
//! reader loses the oldest sample, which the sequence numbers then show; the writer never
//! blocks; the lockstep trace is lossless instead, [`TraceDelivery`]); no history (a late joiner
//! must not act on an old command).

use std::time::{Duration, Instant};

use hil_samples::{
    DriverInput, PlantState, Progress, Sequenced, TOPIC_DRIVER_INPUT, TOPIC_PLANT_STATE,
    TOPIC_PROGRESS, TOPIC_TORQUE_COMMAND, TOPIC_TRACE, TorqueCommand, TraceRow, service_name,
};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;

/// Subscriber buffer size of the control services, samples.
pub const BUFFER: usize = 64;
/// Subscriber buffer size of the trace service: 8.192 s of rows at 1 kHz.
pub const TRACE_BUFFER: usize = 8192;

/// A link error, with what was being done.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("shared memory: {0}")]
pub struct ShmError(pub String);

fn err<E: std::fmt::Debug>(what: &str) -> impl FnOnce(E) -> ShmError + '_ {
    move |e| ShmError(format!("{what}: {e:?}"))
}

type Svc =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, PlantState, ()>;
type CmdSvc = iceoryx2::service::port_factory::publish_subscribe::PortFactory<
    ipc::Service,
    TorqueCommand,
    (),
>;
type TraceSvc =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, TraceRow, ()>;

/// One process's node and the run's services.
pub struct Link {
    node: Node<ipc::Service>,
    state: Svc,
    command: CmdSvc,
    trace: Option<TraceSvc>,
    run_id: String,
}

/// How the trace service treats a recorder that falls behind.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TraceDelivery {
    /// Realtime: the plant never waits; a full buffer loses its oldest row (safe overflow), which
    /// the recorder's sequence check counts.
    NeverBlock,
    /// Lockstep: nothing is lost; the plant waits (yielding its core) for the recorder, at most
    /// [`LOSSLESS_GIVE_UP`].
    Lossless,
}

/// How long a lossless trace publisher waits for a stalled recorder before dropping a row.
pub const LOSSLESS_GIVE_UP: Duration = Duration::from_secs(10);

/// Opens or creates one topic's service of run `run_id` with the bench's QoS (module docs).
fn open_service<T: std::fmt::Debug + ZeroCopySend + 'static>(
    node: &Node<ipc::Service>,
    run_id: &str,
    topic: &str,
    buffer: usize,
    safe_overflow: bool,
) -> Result<
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>,
    ShmError,
> {
    let name: ServiceName = service_name(run_id, topic)
        .as_str()
        .try_into()
        .map_err(err("invalid service name"))?;
    node.service_builder(&name)
        .publish_subscribe::<T>()
        .max_publishers(1)
        .max_subscribers(2)
        .subscriber_max_buffer_size(buffer)
        .history_size(0)
        .enable_safe_overflow(safe_overflow)
        .open_or_create()
        .map_err(|e| ShmError(format!("opening the {topic} service: {e:?}")))
}

impl Link {
    /// Opens (or creates) the run's services. Dead nodes of crashed runs are cleaned up first.
    pub fn open(run_id: &str) -> Result<Link, ShmError> {
        // Only errors: "no config file, using defaults" is the bench's intended setup.
        set_log_level(LogLevel::Error);
        let node = NodeBuilder::new()
            // The bench's processes handle SIGINT/SIGTERM themselves (`rt::install_stop_handler`:
            // finish the step, flush, exit); a process killed otherwise leaves a dead node that
            // the next start cleans up.
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(err("creating the iceoryx2 node"))?;
        let _ = node.try_cleanup_dead_nodes();
        let state = open_service::<PlantState>(&node, run_id, TOPIC_PLANT_STATE, BUFFER, true)?;
        let command =
            open_service::<TorqueCommand>(&node, run_id, TOPIC_TORQUE_COMMAND, BUFFER, true)?;
        Ok(Link {
            node,
            state,
            command,
            trace: None,
            run_id: run_id.to_string(),
        })
    }

    fn trace_service(&mut self, delivery: TraceDelivery) -> Result<&TraceSvc, ShmError> {
        if self.trace.is_none() {
            self.trace = Some(open_service::<TraceRow>(
                &self.node,
                &self.run_id,
                TOPIC_TRACE,
                TRACE_BUFFER,
                delivery == TraceDelivery::NeverBlock,
            )?);
        }
        Ok(self.trace.as_ref().expect("just opened"))
    }

    fn driver_service(
        &self,
    ) -> Result<
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<
            ipc::Service,
            DriverInput,
            (),
        >,
        ShmError,
    > {
        open_service::<DriverInput>(&self.node, &self.run_id, TOPIC_DRIVER_INPUT, BUFFER, true)
    }

    /// The plant's progress output (a reader that falls behind loses the oldest; the plant never
    /// waits).
    pub fn progress_outbox(&self) -> Result<Outbox<Progress>, ShmError> {
        let svc = open_service::<Progress>(&self.node, &self.run_id, TOPIC_PROGRESS, 4, true)?;
        let p = svc.publisher_builder().create();
        Ok(Outbox::new(p.map_err(err("progress publisher"))?))
    }

    /// The supervisor's progress input.
    pub fn progress_inbox(&self) -> Result<Inbox<Progress>, ShmError> {
        let svc = open_service::<Progress>(&self.node, &self.run_id, TOPIC_PROGRESS, 4, true)?;
        let s = svc.subscriber_builder().create();
        let mut inbox = Inbox::new(s.map_err(err("progress subscriber"))?);
        inbox.joins_late = true;
        Ok(inbox)
    }

    /// The plant's live driver input (from io-bridge).
    pub fn driver_inbox(&self) -> Result<Inbox<DriverInput>, ShmError> {
        let s = self.driver_service()?.subscriber_builder().create();
        let mut inbox = Inbox::new(s.map_err(err("driver-input subscriber"))?);
        inbox.joins_late = true;
        Ok(inbox)
    }

    /// io-bridge's driver-input output.
    pub fn driver_outbox(&self) -> Result<Outbox<DriverInput>, ShmError> {
        let p = self.driver_service()?.publisher_builder().create();
        Ok(Outbox::new(p.map_err(err("driver-input publisher"))?))
    }

    /// The plant's trace output (both sides of a run must use the same `delivery`).
    pub fn trace_outbox(&mut self, delivery: TraceDelivery) -> Result<Outbox<TraceRow>, ShmError> {
        let svc = self.trace_service(delivery)?;
        let b = svc.publisher_builder();
        let p = match delivery {
            TraceDelivery::NeverBlock => b.backpressure_strategy(BackpressureStrategy::DiscardData),
            TraceDelivery::Lossless => b
                .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
                .set_backpressure_handler(|info: &iceoryx2::port::BackpressureInfo| {
                    if info.elapsed_time > LOSSLESS_GIVE_UP {
                        iceoryx2::port::BackpressureAction::DiscardData
                    } else {
                        // The recorder may share this core: let it run.
                        std::thread::yield_now();
                        iceoryx2::port::BackpressureAction::Retry
                    }
                }),
        }
        .create();
        Ok(Outbox::new(p.map_err(err("trace publisher"))?))
    }

    /// The recorder's trace input.
    pub fn trace_inbox(&mut self, delivery: TraceDelivery) -> Result<Inbox<TraceRow>, ShmError> {
        let s = self.trace_service(delivery)?.subscriber_builder().create();
        Ok(Inbox::new(s.map_err(err("trace subscriber"))?))
    }

    /// Waits until a recorder subscribes to the trace (the plant's first row must not be lost).
    pub fn wait_for_recorder(&self, timeout: Duration) -> Result<(), ShmError> {
        let start = Instant::now();
        let Some(trace) = &self.trace else {
            return Err(ShmError("no trace service opened".into()));
        };
        while trace.dynamic_config().number_of_subscribers() < 1 {
            // A stop (the supervisor died or asked) ends the wait: no process outlives it.
            if crate::rt::stop_requested() {
                return Err(ShmError("stopped while waiting for the recorder".into()));
            }
            if start.elapsed() > timeout {
                return Err(ShmError(format!(
                    "the recorder did not connect within {} ms",
                    timeout.as_millis()
                )));
            }
            std::thread::sleep(Duration::from_micros(200));
        }
        Ok(())
    }

    /// Whether the plant's trace publisher is still connected (the recorder's liveness check).
    pub fn trace_publisher_alive(&self) -> bool {
        self.trace
            .as_ref()
            .is_some_and(|t| t.dynamic_config().number_of_publishers() >= 1)
    }

    /// The plant side: publishes states, receives commands.
    pub fn plant_ports(&self) -> Result<PlantPorts, ShmError> {
        let publisher = self.state.publisher_builder().create();
        let subscriber = self.command.subscriber_builder().create();
        Ok(Ports::new(
            publisher.map_err(err("plant-state publisher"))?,
            subscriber.map_err(err("torque-command subscriber"))?,
        ))
    }

    /// The controller side: receives states, publishes commands.
    pub fn controller_ports(&self) -> Result<ControllerPorts, ShmError> {
        let publisher = self.command.publisher_builder().create();
        let subscriber = self.state.subscriber_builder().create();
        Ok(Ports::new(
            publisher.map_err(err("torque-command publisher"))?,
            subscriber.map_err(err("plant-state subscriber"))?,
        ))
    }

    /// Waits until the peer's ports are connected: a subscriber on plant-state and a publisher on
    /// torque-command (plant side), or the reverse.
    pub fn wait_for_peer(&self, plant_side: bool, timeout: Duration) -> Result<(), ShmError> {
        let start = Instant::now();
        loop {
            let ready = if plant_side {
                self.state.dynamic_config().number_of_subscribers() >= 1
                    && self.command.dynamic_config().number_of_publishers() >= 1
            } else {
                self.command.dynamic_config().number_of_subscribers() >= 1
                    && self.state.dynamic_config().number_of_publishers() >= 1
            };
            if ready {
                return Ok(());
            }
            if crate::rt::stop_requested() {
                return Err(ShmError(
                    "stopped while waiting for the peer process".into(),
                ));
            }
            if start.elapsed() > timeout {
                return Err(ShmError(format!(
                    "the peer process did not connect within {} ms",
                    timeout.as_millis()
                )));
            }
            std::thread::sleep(Duration::from_micros(200));
        }
    }

    /// The node (for its name in messages).
    pub fn node(&self) -> &Node<ipc::Service> {
        &self.node
    }
}

static IPC_ALLOCATIONS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

/// Heap allocations made inside iceoryx2's `loan_uninit`/`send` so far (counted where
/// [`crate::rt::CountingAlloc`] is the global allocator). iceoryx2 0.10 allocates one small `Rc`
/// per loaned sample (upstream issue eclipse-iceoryx/iceoryx2#101); the bench counts them apart
/// so that its own loops can be shown to allocate nothing.
pub fn ipc_allocations() -> u64 {
    IPC_ALLOCATIONS.load(std::sync::atomic::Ordering::Relaxed)
}

/// A publishing port that numbers what it sends.
pub struct Outbox<T: std::fmt::Debug + ZeroCopySend + Sequenced + 'static> {
    publisher: Publisher<ipc::Service, T, ()>,
    seq: u64,
}

impl<T: std::fmt::Debug + ZeroCopySend + Sequenced + 'static> Outbox<T> {
    fn new(publisher: Publisher<ipc::Service, T, ()>) -> Self {
        Outbox { publisher, seq: 0 }
    }

    /// Publishes a sample (its sequence number is set here).
    pub fn send(&mut self, mut s: T) -> Result<(), ShmError> {
        s.set_seq(self.seq);
        self.seq += 1;
        let before = crate::rt::allocations();
        let sample = self
            .publisher
            .loan_uninit()
            .map_err(err("loaning a sample"))?;
        sample
            .write_payload(s)
            .send()
            .map_err(err("sending a sample"))?;
        IPC_ALLOCATIONS.fetch_add(
            crate::rt::allocations() - before,
            std::sync::atomic::Ordering::Relaxed,
        );
        Ok(())
    }

    /// Samples sent so far.
    pub fn sent(&self) -> u64 {
        self.seq
    }
}

/// A subscribing port that counts the gaps in the sequence numbers it receives.
pub struct Inbox<T: std::fmt::Debug + ZeroCopySend + Sequenced + Copy + 'static> {
    subscriber: Subscriber<ipc::Service, T, ()>,
    last_seen: Option<u64>,
    lost: u64,
    // A stream the subscriber joins while it runs (a live pedal): what came before is not lost.
    joins_late: bool,
}

impl<T: std::fmt::Debug + ZeroCopySend + Sequenced + Copy + 'static> Inbox<T> {
    fn new(subscriber: Subscriber<ipc::Service, T, ()>) -> Self {
        Inbox {
            subscriber,
            last_seen: None,
            lost: 0,
            joins_late: false,
        }
    }

    /// The next sample, if one arrived.
    pub fn try_receive(&mut self) -> Result<Option<T>, ShmError> {
        match self
            .subscriber
            .receive()
            .map_err(err("receiving a sample"))?
        {
            Some(sample) => {
                let v = *sample;
                match self.last_seen {
                    Some(prev) => self.lost += v.seq().saturating_sub(prev + 1),
                    // The publisher numbers from 0: a first sample above 0 means the first ones
                    // were lost.
                    None if !self.joins_late => self.lost += v.seq(),
                    None => {}
                }
                self.last_seen = Some(v.seq());
                Ok(Some(v))
            }
            None => Ok(None),
        }
    }

    /// Samples missing from the received sequence so far.
    pub fn lost(&self) -> u64 {
        self.lost
    }
}

/// One side's two ports: it publishes `Out` and receives `In`.
pub struct Ports<Out, In>
where
    Out: std::fmt::Debug + ZeroCopySend + Sequenced + 'static,
    In: std::fmt::Debug + ZeroCopySend + Sequenced + Copy + 'static,
{
    outbox: Outbox<Out>,
    inbox: Inbox<In>,
}

/// Plant-side ports: states out, commands in.
pub type PlantPorts = Ports<PlantState, TorqueCommand>;
/// Controller-side ports: commands out, states in.
pub type ControllerPorts = Ports<TorqueCommand, PlantState>;

impl<Out, In> Ports<Out, In>
where
    Out: std::fmt::Debug + ZeroCopySend + Sequenced + 'static,
    In: std::fmt::Debug + ZeroCopySend + Sequenced + Copy + 'static,
{
    fn new(
        publisher: Publisher<ipc::Service, Out, ()>,
        subscriber: Subscriber<ipc::Service, In, ()>,
    ) -> Self {
        Ports {
            outbox: Outbox::new(publisher),
            inbox: Inbox::new(subscriber),
        }
    }

    /// Publishes a sample (its sequence number is set here).
    #[inline]
    pub fn send(&mut self, s: Out) -> Result<(), ShmError> {
        self.outbox.send(s)
    }

    /// The next sample, if one arrived.
    #[inline]
    pub fn try_receive(&mut self) -> Result<Option<In>, ShmError> {
        self.inbox.try_receive()
    }

    /// Samples missing from the received sequence so far.
    pub fn lost(&self) -> u64 {
        self.inbox.lost()
    }
}

/// The sample the plant publishes for step `v`, stamped `t_ns` (0 in lockstep).
pub fn state_sample(v: &crate::stepper::StepView, t_ns: u64) -> PlantState {
    PlantState {
        k: v.k,
        t_ns,
        pedal_pct: v.pedal_pct,
        wheel_torque_req_nm: v.wheel_torque_req_nm.unwrap_or(f64::NAN),
        brake_torque_nm: v.brake_torque_nm,
        accel_mps2: v.sample.accel_mps2,
        speed_mps: v.sample.speed_mps,
        machine_speed_rad_s: v.sample.machine_speed_rad_s,
        wheel_speed_rad_s: v.sample.wheel_speed_rad_s,
        applied_torque_nm: v.applied.map_or([0.0; 3], |a| a.torque_nm.to_array()),
        command_state: crate::gate::CommandState::of(v.applied.map(|a| a.by)) as u32,
        faults: v.faults,
        driveline: plant::Driveline::code(v.driveline),
        ..Default::default()
    }
}

/// What the controller side knows of a received state.
pub fn view_of(s: &PlantState) -> crate::stepper::StepView {
    crate::stepper::StepView {
        k: s.k,
        pedal_pct: s.pedal_pct,
        brake_torque_nm: s.brake_torque_nm,
        wheel_torque_req_nm: (!s.wheel_torque_req_nm.is_nan()).then_some(s.wheel_torque_req_nm),
        sample: plant::Sample {
            k: s.k,
            accel_mps2: s.accel_mps2,
            speed_mps: s.speed_mps,
            machine_speed_rad_s: s.machine_speed_rad_s,
            wheel_speed_rad_s: s.wheel_speed_rad_s,
            ..Default::default()
        },
        applied: {
            let by = match s.command_state {
                1 => Some(controller::Fallback::Held),
                2 => Some(controller::Fallback::Safe),
                3 => Some(controller::Fallback::Ramping),
                4 => Some(controller::Fallback::Derated),
                _ => None,
            };
            by.map(|by| controller::Applied {
                torque_nm: plant::MachineTorques::from_array(s.applied_torque_nm),
                by,
            })
        },
        faults: s.faults,
        driveline: plant::Driveline::from_code(s.driveline),
    }
}

/// The command a received sample stands for.
pub fn command_of(c: &TorqueCommand) -> crate::stepper::Command {
    crate::stepper::Command {
        wheel_torque_req_nm: c.wheel_torque_req_nm,
        torque: plant::MachineTorques::from_array(c.torque_nm),
        trim: plant::MachineTorques::from_array(c.trim_nm),
        signals: c.signals,
    }
}

/// The sample of a command for step `k`, stamped `t_ns`, with its first `n_signals` signals.
pub fn command_sample(
    k: u64,
    t_ns: u64,
    cmd: &crate::stepper::Command,
    n_signals: usize,
) -> TorqueCommand {
    TorqueCommand {
        k,
        t_ns,
        torque_nm: cmd.torque.to_array(),
        wheel_torque_req_nm: cmd.wheel_torque_req_nm,
        trim_nm: cmd.trim.to_array(),
        signals: cmd.signals,
        n_signals: n_signals as u32,
        ..Default::default()
    }
}

/// Waiting for a sample without blocking: spin for about the time an answer takes (a few µs),
/// then yield the core on every poll, so that two busy peers sharing one core (a loaded
/// machine, a CI runner) still make progress at scheduler speed instead of by timeslice.
///
/// Not `crossbeam_utils::Backoff`: it yields after about 127 spins, and measured side by side
/// (`bench-server bench ipc lockstep`, three runs each) its early `sched_yield` calls cost
/// 15-30 % of the lockstep loop's steps per second on this machine.
#[derive(Debug, Default)]
pub struct Backoff {
    spins: u32,
}

impl Backoff {
    /// Spins before yielding.
    pub const SPINS: u32 = 2000;

    /// One idle poll.
    #[inline]
    pub fn snooze(&mut self) {
        if self.spins < Self::SPINS {
            self.spins += 1;
            std::hint::spin_loop();
        } else {
            std::thread::yield_now();
        }
    }

    /// A sample arrived: spin again next time.
    #[inline]
    pub fn reset(&mut self) {
        self.spins = 0;
    }
}
