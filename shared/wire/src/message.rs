//! Control-plane services: small fixed-size messages (health heartbeats, frame-done
//! acknowledgements) and the supervisor's control events, each opened by ONE function.

use core::fmt::Debug;

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{event, publish_subscribe};

use crate::control::{FrameDone, Heartbeat};
use crate::error::WireError;
use crate::hop::service_name;
use crate::node::IpcNode;
use crate::qos::TransportConfig;
use crate::tensor::{NOTIFIER_DEAD_EVENT, notify};

/// Short name of the health service (every stage publishes [`Heartbeat`]s, the supervisor reads).
pub const HEALTH: &str = "health";
/// Short name of the progress service (the last stage publishes [`FrameDone`], ingest reads).
pub const PROGRESS: &str = "progress";
/// Short name of the control event service (supervisor -> stages).
pub const CONTROL: &str = "control";

/// Publishers on the health service: four stages plus restarted replacements.
const HEALTH_PUBLISHERS: usize = 8;
/// Queued heartbeats per subscriber; latest wins, so a slow reader only loses old beats.
const HEALTH_BUFFER: usize = 64;
/// Subscribers (and listeners) per message service: the supervisor, a soak's verifier and
/// two monitors (`flowssc top`).
const MESSAGE_SUBSCRIBERS: usize = 4;

/// An opened message service of `T`.
pub struct MessageService<T: Debug + ZeroCopySend + Copy + 'static> {
    name: String,
    buffer: usize,
    pubsub: publish_subscribe::PortFactory<ipc::Service, T, ()>,
    event: event::PortFactory<ipc::Service>,
}

/// Whether opening a message service may create it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Opening {
    /// The pipeline's own processes: whoever comes first creates it.
    OpenOrCreate,
    /// An observer (the monitor): the service must exist already.
    ExistingOnly,
}

fn open_message<T: Debug + ZeroCopySend + Copy + 'static>(
    node: &IpcNode,
    transport: &TransportConfig,
    short: &str,
    publishers: usize,
    buffer: usize,
    history: usize,
    opening: Opening,
) -> Result<MessageService<T>, WireError> {
    let name = service_name(short);
    let service = ServiceName::new(&name).map_err(|e| WireError::ipc("name", &name, e))?;
    let pubsub = node
        .service_builder(&service)
        .publish_subscribe::<T>()
        .enable_safe_overflow(true)
        .subscriber_max_buffer_size(buffer)
        .subscriber_max_borrowed_samples(1)
        .history_size(history)
        .max_publishers(publishers)
        .max_subscribers(MESSAGE_SUBSCRIBERS)
        .max_nodes(transport.max_nodes);
    let pubsub = match opening {
        Opening::OpenOrCreate => pubsub.open_or_create(),
        Opening::ExistingOnly => pubsub.open().map_err(Into::into),
    }
    .map_err(|e| WireError::ipc("open the pub-sub service", &name, e))?;
    let event = node
        .service_builder(&service)
        .event()
        .max_notifiers(publishers)
        .max_listeners(MESSAGE_SUBSCRIBERS)
        .max_nodes(transport.max_nodes)
        .notifier_dead_event(EventId::new(NOTIFIER_DEAD_EVENT));
    let event = match opening {
        Opening::OpenOrCreate => event.open_or_create(),
        Opening::ExistingOnly => event.open().map_err(Into::into),
    }
    .map_err(|e| WireError::ipc("open the event service", &name, e))?;
    Ok(MessageService {
        name,
        buffer,
        pubsub,
        event,
    })
}

/// The health service's settings, opened as `opening` says.
fn health_service(
    node: &IpcNode,
    transport: &TransportConfig,
    opening: Opening,
) -> Result<MessageService<Heartbeat>, WireError> {
    let (publishers, buffer) = (HEALTH_PUBLISHERS, HEALTH_BUFFER);
    open_message(node, transport, HEALTH, publishers, buffer, 0, opening)
}

/// Opens the health service (heartbeats of every stage).
pub fn open_health(
    node: &IpcNode,
    transport: &TransportConfig,
) -> Result<MessageService<Heartbeat>, WireError> {
    health_service(node, transport, Opening::OpenOrCreate)
}

/// Opens the health service of a running pipeline without creating it (an observer such as
/// `flowssc top`): fails when no stage of the prefix has opened it.
pub fn attach_health(
    node: &IpcNode,
    transport: &TransportConfig,
) -> Result<MessageService<Heartbeat>, WireError> {
    health_service(node, transport, Opening::ExistingOnly)
}

/// Opens the progress service (frame-done acknowledgements). History 1, so a restarted ingest
/// learns the last completed frame.
pub fn open_progress(
    node: &IpcNode,
    transport: &TransportConfig,
) -> Result<MessageService<FrameDone>, WireError> {
    open_message(node, transport, PROGRESS, 2, 64, 1, Opening::OpenOrCreate)
}

/// Opens the control event service (ids in [`control_event`](crate::control::control_event)).
pub fn open_control(
    node: &IpcNode,
    transport: &TransportConfig,
) -> Result<event::PortFactory<ipc::Service>, WireError> {
    let name = service_name(CONTROL);
    let service = ServiceName::new(&name).map_err(|e| WireError::ipc("name", &name, e))?;
    node.service_builder(&service)
        .event()
        .max_notifiers(2)
        .max_listeners(8)
        .max_nodes(transport.max_nodes)
        .open_or_create()
        .map_err(|e| WireError::ipc("open the event service", &name, e))
}

/// A listener on the control event service that reports REPLAY requests (the supervisor's
/// "a stage was restarted": a dataset-mode producer sends its frames in flight again).
pub struct ReplayListener {
    listener: Listener<ipc::Service>,
}

impl ReplayListener {
    /// Listens on the control service of `transport`'s pipeline.
    pub fn open(node: &IpcNode, transport: &TransportConfig) -> Result<Self, WireError> {
        let listener = open_control(node, transport)?
            .listener_builder()
            .create()
            .map_err(|e| WireError::ipc("create the listener", &service_name(CONTROL), e))?;
        Ok(Self { listener })
    }

    /// Whether a REPLAY was requested since the last call (never blocks).
    pub fn take_replay(&self) -> Result<bool, WireError> {
        let mut replay = false;
        self.listener
            .try_wait(|ev| replay |= ev.id.as_value() == crate::control_event::REPLAY)
            .map_err(|e| WireError::ipc("read events", &service_name(CONTROL), e))?;
        Ok(replay)
    }
}

impl<T: Debug + ZeroCopySend + Copy + 'static> MessageService<T> {
    /// Creates a sender (publisher + notifier).
    pub fn sender(&self) -> Result<MessageSender<T>, WireError> {
        let publisher = self
            .pubsub
            .publisher_builder()
            .create()
            .map_err(|e| WireError::ipc("create the publisher", &self.name, e))?;
        let notifier = self
            .event
            .notifier_builder()
            .create()
            .map_err(|e| WireError::ipc("create the notifier", &self.name, e))?;
        Ok(MessageSender {
            name: self.name.clone(),
            publisher,
            notifier,
        })
    }

    /// Creates a poller: a subscriber without a listener, so senders wake no one more on its
    /// account (an observer that reads on its own schedule, e.g. `flowssc top`).
    pub fn poller(&self) -> Result<MessagePoller<T>, WireError> {
        let subscriber = self
            .pubsub
            .subscriber_builder()
            .buffer_size(self.buffer)
            .create()
            .map_err(|e| WireError::ipc("create the subscriber", &self.name, e))?;
        Ok(MessagePoller {
            name: self.name.clone(),
            subscriber,
        })
    }

    /// Creates a receiver (subscriber + listener); it also gets the service's history.
    pub fn receiver(&self) -> Result<MessageReceiver<T>, WireError> {
        let messages = self.poller()?;
        let listener = self
            .event
            .listener_builder()
            .create()
            .map_err(|e| WireError::ipc("create the listener", &self.name, e))?;
        Ok(MessageReceiver { messages, listener })
    }
}

/// Sends messages of `T` and wakes the receivers.
pub struct MessageSender<T: Debug + ZeroCopySend + Copy + 'static> {
    name: String,
    publisher: Publisher<ipc::Service, T, ()>,
    notifier: Notifier<ipc::Service>,
}

impl<T: Debug + ZeroCopySend + Copy + 'static> MessageSender<T> {
    /// Sends one message (a copy: the messages are a few dozen bytes) and notifies.
    pub fn send(&self, message: T) -> Result<(), WireError> {
        self.publisher
            .send_copy(message)
            .map_err(|e| WireError::ipc("send a message", &self.name, e))?;
        notify(&self.notifier, &self.name)
    }

    /// Connects receivers created since the last send and hands them the service's history
    /// (iceoryx2 0.10 does it only in a send or here): a late receiver, e.g. a restarted
    /// producer asking where the pipeline stands, need not wait for the next message.
    pub fn update_connections(&self) -> Result<(), WireError> {
        use iceoryx2::port::update_connections::UpdateConnections;
        self.publisher
            .update_connections()
            .map_err(|e| WireError::ipc("update connections", &self.name, e))
    }
}

/// Receives messages of `T`.
pub struct MessageReceiver<T: Debug + ZeroCopySend + Copy + 'static> {
    messages: MessagePoller<T>,
    listener: Listener<ipc::Service>,
}

impl<T: Debug + ZeroCopySend + Copy + 'static> MessageReceiver<T> {
    /// The wake-up listener (attach it to a `WaitSet`).
    pub fn listener(&self) -> &Listener<ipc::Service> {
        &self.listener
    }

    /// Blocks until a message may have arrived or `timeout` passed (read them with
    /// [`MessageReceiver::drain`]).
    pub fn wait(&self, timeout: core::time::Duration) -> Result<(), WireError> {
        self.listener
            .timed_wait(|_| {}, timeout)
            .map(|_| ())
            .map_err(|e| WireError::ipc("wait", &self.messages.name, e))
    }

    /// Consumes pending wake-up events, then returns every queued message, oldest first.
    pub fn drain(&self, each: impl FnMut(T)) -> Result<(), WireError> {
        self.listener
            .try_wait(|_| {})
            .map_err(|e| WireError::ipc("read events", &self.messages.name, e))?;
        self.messages.drain(each)
    }
}

/// Reads messages of `T` when asked, without a wake-up listener (see
/// [`MessageService::poller`]). Messages beyond the service's buffer between two reads are
/// lost, oldest first.
pub struct MessagePoller<T: Debug + ZeroCopySend + Copy + 'static> {
    name: String,
    subscriber: Subscriber<ipc::Service, T, ()>,
}

impl<T: Debug + ZeroCopySend + Copy + 'static> MessagePoller<T> {
    /// Returns every queued message, oldest first.
    pub fn drain(&self, mut each: impl FnMut(T)) -> Result<(), WireError> {
        while let Some(sample) = self
            .subscriber
            .receive()
            .map_err(|e| WireError::ipc("receive a message", &self.name, e))?
        {
            each(*sample.payload());
        }
        Ok(())
    }
}
