//! The iceoryx2 link between the `plant` and `controller` processes: two publish-subscribe
//! services per run (`hev-hil/<run-id>/plant-state` and `.../torque-command`) with explicit QoS.
//!
//! QoS: one publisher and at most two subscribers per service (the peer, and a recorder later),
//! a subscriber buffer of 16 samples with safe overflow (a stalled reader loses the oldest sample,
//! which the sequence numbers then show; the writer never blocks), no history (a late joiner must
//! not act on an old command).

use std::time::{Duration, Instant};

use hil_samples::{
    PlantState, Sequenced, TOPIC_PLANT_STATE, TOPIC_TORQUE_COMMAND, TorqueCommand, service_name,
};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;

/// Subscriber buffer size, samples.
pub const BUFFER: usize = 16;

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

/// One side's node and both services.
pub struct Link {
    node: Node<ipc::Service>,
    state: Svc,
    command: CmdSvc,
}

/// Opens or creates one topic's service of run `run_id` with the bench's QoS (module docs).
fn open_service<T: std::fmt::Debug + ZeroCopySend + 'static>(
    node: &Node<ipc::Service>,
    run_id: &str,
    topic: &str,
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
        .subscriber_max_buffer_size(BUFFER)
        .history_size(0)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| ShmError(format!("opening the {topic} service: {e:?}")))
}

impl Link {
    /// Opens (or creates) the run's services. Dead nodes of crashed runs are cleaned up first.
    pub fn open(run_id: &str) -> Result<Link, ShmError> {
        // Only errors: "no config file, using defaults" is the bench's intended setup.
        set_log_level(LogLevel::Error);
        let node = NodeBuilder::new()
            // iceoryx2 installs no signal handlers: the default action (terminate) applies, and
            // dead nodes are cleaned up at the next start. (Graceful SIGINT/SIGTERM: issue 4.)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(err("creating the iceoryx2 node"))?;
        let _ = node.try_cleanup_dead_nodes();
        let state = open_service::<PlantState>(&node, run_id, TOPIC_PLANT_STATE)?;
        let command = open_service::<TorqueCommand>(&node, run_id, TOPIC_TORQUE_COMMAND)?;
        Ok(Link {
            node,
            state,
            command,
        })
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

/// One side's two ports: it publishes `Out` and receives `In`, numbering what it sends and
/// counting the gaps in what it receives.
pub struct Ports<Out, In>
where
    Out: std::fmt::Debug + ZeroCopySend + Sequenced + 'static,
    In: std::fmt::Debug + ZeroCopySend + Sequenced + Copy + 'static,
{
    publisher: Publisher<ipc::Service, Out, ()>,
    subscriber: Subscriber<ipc::Service, In, ()>,
    seq: u64,
    last_seen: Option<u64>,
    lost: u64,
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
            publisher,
            subscriber,
            seq: 0,
            last_seen: None,
            lost: 0,
        }
    }

    /// Publishes a sample (its sequence number is set here).
    pub fn send(&mut self, mut s: Out) -> Result<(), ShmError> {
        s.set_seq(self.seq);
        self.seq += 1;
        let sample = self
            .publisher
            .loan_uninit()
            .map_err(err("loaning a sample"))?;
        sample
            .write_payload(s)
            .send()
            .map_err(err("sending a sample"))?;
        Ok(())
    }

    /// The next sample, if one arrived.
    pub fn try_receive(&mut self) -> Result<Option<In>, ShmError> {
        match self
            .subscriber
            .receive()
            .map_err(err("receiving a sample"))?
        {
            Some(sample) => {
                let v = *sample;
                if let Some(prev) = self.last_seen {
                    self.lost += v.seq().saturating_sub(prev + 1);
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

/// Waiting for a sample without blocking: spin briefly (the answer is usually a microsecond
/// away), then yield the core on every poll so that two busy peers sharing one core (a loaded
/// machine, a CI runner) still make progress at scheduler speed instead of by timeslice.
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
