//! Tensor services: the ONE function that opens each hop, and its publisher/subscriber pair
//! (pub-sub for the data, an event service of the same name for blocking wake-ups).

use core::marker::PhantomData;

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::{Notifier, NotifierNotifyError};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use iceoryx2::sample_mut::SampleMut;
use iceoryx2::service::port_factory::{event, publish_subscribe};

use crate::error::WireError;
use crate::header::FrameHeader;
use crate::hop::{Hop, service_name};
use crate::node::IpcNode;
use crate::qos::{HopQos, Overflow, PUBLISHER_MAX_LOANED, TransportConfig};

/// Event id a listener receives when a notifier's process died.
pub const NOTIFIER_DEAD_EVENT: usize = 7;

/// A received tensor sample (read in place from shared memory).
pub type TensorSample<H> = Sample<ipc::Service, [<H as Hop>::Elem], FrameHeader>;
/// A loaned tensor sample being written in place.
pub type TensorSampleMut<H> = SampleMut<ipc::Service, [<H as Hop>::Elem], FrameHeader>;

/// An opened hop service: the factory for its publisher and subscribers.
pub struct TensorService<H: Hop> {
    name: String,
    qos: HopQos,
    pubsub: publish_subscribe::PortFactory<ipc::Service, [H::Elem], FrameHeader>,
    event: event::PortFactory<ipc::Service>,
    _hop: PhantomData<H>,
}

/// Opens (or creates) hop `H` with the QoS of the pipeline's transport config. Every process
/// opens the hop through this function, so all of them ask for the same QoS.
///
/// The payload keeps its element type's natural alignment (`u8`: 1, `f32`: 4; the chunk layout
/// puts it 8-aligned). No larger `payload_alignment` is asked for: iceoryx2 0.10 rounds every
/// slice ELEMENT up to that alignment when it sizes a chunk (`align(size, alignment) * len`),
/// so 64-byte alignment made each segment 64x (`u8`) or 16x (`f32`) the payload, 8 GiB of
/// sparse files for the default pipeline, while the slice itself stays dense.
pub fn open_tensor_service<H: Hop>(
    node: &IpcNode,
    transport: &TransportConfig,
) -> Result<TensorService<H>, WireError> {
    let qos = H::qos(transport).clone();
    let name = service_name(H::NAME);
    let service = ServiceName::new(&name).map_err(|e| WireError::ipc("name", &name, e))?;
    let pubsub = node
        .service_builder(&service)
        .publish_subscribe::<[H::Elem]>()
        .user_header::<FrameHeader>()
        .enable_safe_overflow(qos.overflow == Overflow::LatestWins)
        .subscriber_max_buffer_size(qos.buffer_size)
        .subscriber_max_borrowed_samples(qos.max_borrowed)
        .history_size(qos.history)
        .max_publishers(qos.max_publishers)
        .max_subscribers(qos.max_subscribers)
        .max_nodes(transport.max_nodes)
        .open_or_create()
        .map_err(|e| WireError::ipc("open the pub-sub service", &name, e))?;
    let event = node
        .service_builder(&service)
        .event()
        .max_notifiers(qos.max_publishers)
        .max_listeners(qos.max_subscribers)
        .max_nodes(transport.max_nodes)
        .notifier_dead_event(EventId::new(NOTIFIER_DEAD_EVENT))
        .open_or_create()
        .map_err(|e| WireError::ipc("open the event service", &name, e))?;
    Ok(TensorService {
        name,
        qos,
        pubsub,
        event,
        _hop: PhantomData,
    })
}

impl<H: Hop> TensorService<H> {
    /// The iceoryx2 service name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The QoS the service was opened with.
    pub fn qos(&self) -> &HopQos {
        &self.qos
    }

    /// Creates the hop's publisher: static allocation sized to `max-len`, one loan at a time.
    pub fn publisher(&self) -> Result<TensorPublisher<H>, WireError> {
        let mut builder = self
            .pubsub
            .publisher_builder()
            .initial_max_slice_len(self.qos.max_len)
            .allocation_strategy(AllocationStrategy::Static)
            .max_loaned_samples(PUBLISHER_MAX_LOANED);
        if self.qos.overflow == Overflow::Backpressure {
            let bound = self.qos.backpressure_timeout;
            builder = builder
                .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
                .set_backpressure_handler(move |info: &iceoryx2::port::BackpressureInfo| {
                    if info.elapsed_time >= bound {
                        iceoryx2::port::BackpressureAction::DiscardDataAndFail
                    } else {
                        iceoryx2::port::BackpressureAction::Retry
                    }
                });
        }
        let publisher = builder
            .create()
            .map_err(|e| WireError::ipc("create the publisher", &self.name, e))?;
        let notifier = self
            .event
            .notifier_builder()
            .create()
            .map_err(|e| WireError::ipc("create the notifier", &self.name, e))?;
        Ok(TensorPublisher {
            name: self.name.clone(),
            max_len: self.qos.max_len,
            publisher,
            notifier,
            wake_pending: std::cell::Cell::new(false),
        })
    }

    /// Subscribers connected to the service right now (e.g. whether a pipeline listens).
    pub fn subscriber_count(&self) -> usize {
        self.pubsub.dynamic_config().number_of_subscribers()
    }

    /// Creates a wake-up listener of its own (for a loop that waits on the service while
    /// another part of the process holds the subscriber).
    pub fn listener(&self) -> Result<Listener<ipc::Service>, WireError> {
        self.event
            .listener_builder()
            .create()
            .map_err(|e| WireError::ipc("create the listener", &self.name, e))
    }

    /// Creates a subscriber with the service's full buffer and its wake-up listener.
    pub fn subscriber(&self) -> Result<TensorSubscriber<H>, WireError> {
        let subscriber = self
            .pubsub
            .subscriber_builder()
            .buffer_size(self.qos.buffer_size)
            .create()
            .map_err(|e| WireError::ipc("create the subscriber", &self.name, e))?;
        let listener = self
            .event
            .listener_builder()
            .create()
            .map_err(|e| WireError::ipc("create the listener", &self.name, e))?;
        Ok(TensorSubscriber {
            name: self.name.clone(),
            subscriber,
            listener,
            max_borrowed: self.qos.max_borrowed,
        })
    }
}

/// Writes tensors in place into shared memory and wakes the subscribers.
pub struct TensorPublisher<H: Hop> {
    name: String,
    max_len: usize,
    publisher: Publisher<ipc::Service, [H::Elem], FrameHeader>,
    notifier: Notifier<ipc::Service>,
    /// Samples went out through [`TensorPublisher::send_quiet`] and no wake-up followed yet.
    wake_pending: std::cell::Cell<bool>,
}

impl<H: Hop> TensorPublisher<H> {
    /// Largest payload (elements) a loan may have.
    pub fn max_len(&self) -> usize {
        self.max_len
    }

    /// Loans a sample of `len` elements whose payload the caller overwrites in place. The
    /// payload holds whatever that shared-memory chunk held before (zeros or an older frame):
    /// the producer must write every element.
    pub fn loan(&self, len: usize) -> Result<TensorSampleMut<H>, WireError> {
        if len > self.max_len {
            return Err(WireError::TooLarge {
                service: self.name.clone(),
                requested: len,
                max_len: self.max_len,
            });
        }
        let sample = self
            .publisher
            .loan_slice_uninit(len)
            .map_err(|e| WireError::ipc("loan a sample", &self.name, e))?;
        // SAFETY: the payload lies in a shared-memory mapping (an ftruncate'd POSIX shm file),
        // whose bytes the OS always initialises (zero pages, or bytes an earlier sample wrote);
        // `H::Elem: Pod` accepts every bit pattern, so each element is a valid value. Skipping
        // the memset keeps the hop zero-copy; callers overwrite the whole payload.
        let mut sample = unsafe { sample.assume_init() };
        let header = sample.user_header_mut();
        header.dtype = H::DTYPE as u32;
        Ok(sample)
    }

    /// Sends a written sample and wakes the subscribers; returns the number of receivers. The
    /// header's `dtype` is set to the hop's ([`Hop::DTYPE`]) whatever the caller wrote there.
    pub fn send(&self, sample: TensorSampleMut<H>) -> Result<usize, WireError> {
        let receivers = self.send_quiet(sample)?;
        self.wake()?;
        Ok(receivers)
    }

    /// Sends a written sample without waking the subscribers yet: a subscriber that polls sees
    /// it, one that blocks on the listener wakes at the next [`TensorPublisher::wake`]. A stage
    /// uses it to put its heartbeat (which counts the frame) out before the wake-up, so a
    /// consumer woken by a frame always finds it in the supervisor's ledger. Returns the number
    /// of receivers.
    pub fn send_quiet(&self, mut sample: TensorSampleMut<H>) -> Result<usize, WireError> {
        sample.user_header_mut().dtype = H::DTYPE as u32;
        let receivers = sample
            .send()
            .map_err(|e| WireError::ipc("send a sample", &self.name, e))?;
        self.wake_pending.set(true);
        Ok(receivers)
    }

    /// Wakes the subscribers if samples went out through [`TensorPublisher::send_quiet`] since
    /// the last wake-up (one notification for all of them).
    pub fn wake(&self) -> Result<(), WireError> {
        if self.wake_pending.replace(false) {
            notify(&self.notifier, &self.name)?;
        }
        Ok(())
    }
}

/// Notifies, treating a missed event deadline (reported although delivered) as success.
pub(crate) fn notify(notifier: &Notifier<ipc::Service>, name: &str) -> Result<(), WireError> {
    match notifier.notify() {
        Ok(_) | Err(NotifierNotifyError::MissedDeadline) => Ok(()),
        Err(e) => Err(WireError::ipc("notify", name, e)),
    }
}

/// Receives tensors in place from shared memory; attach [`TensorSubscriber::listener`] to a
/// `WaitSet` to block until one arrives.
///
/// Keep receiving: iceoryx2 0.10 connects a subscriber to a new publisher (e.g. a restarted
/// stage's) only in `receive()`. Samples a publisher sent before this subscriber's first
/// `receive()` after the publisher appeared are lost once that publisher is gone (its process
/// died and was cleaned up), although its `send()` counted this subscriber; once connected, the
/// subscriber keeps every queued sample of a publisher that dies.
pub struct TensorSubscriber<H: Hop> {
    name: String,
    subscriber: Subscriber<ipc::Service, [H::Elem], FrameHeader>,
    listener: Listener<ipc::Service>,
    /// Samples this subscriber may hold at once (the hop's `max-borrowed`).
    max_borrowed: usize,
}

/// What [`TensorSubscriber::receive_newest`] returns: the sample to process and how many
/// older frames it superseded.
pub struct Newest<H: Hop> {
    /// The sample to process: the newest queued frame, or a tombstone queued before it.
    pub sample: TensorSample<H>,
    /// Frames dropped unread because a newer sample was queued behind them.
    pub skipped: u64,
}

impl<H: Hop> TensorSubscriber<H> {
    /// The wake-up listener (attach it to a `WaitSet`).
    pub fn listener(&self) -> &Listener<ipc::Service> {
        &self.listener
    }

    /// Consumes pending wake-up events without blocking (call before draining samples).
    pub fn clear_events(&self) -> Result<(), WireError> {
        self.listener
            .try_wait(|_| {})
            .map(|_| ())
            .map_err(|e| WireError::ipc("read events", &self.name, e))
    }

    /// The oldest queued sample, if any.
    pub fn receive(&self) -> Result<Option<TensorSample<H>>, WireError> {
        self.subscriber
            .receive()
            .map_err(|e| WireError::ipc("receive a sample", &self.name, e))
    }

    /// Live mode's receive: a frame with a newer sample queued behind it is stale (the stage
    /// fell behind), so it is dropped unread and the next one taken, until the newest frame.
    /// Tombstones (header-only samples of dropped frames) are returned in turn, never skipped,
    /// so their drop reasons reach the accounting. The skipped frames become gaps that the
    /// last stage counts as [`DropReason::Overload`](crate::DropReason::Overload), as
    /// latest-frame-wins overflow does. A hop that lets a subscriber hold only one sample
    /// (`max-borrowed = 1`) gets plain [`receive`](Self::receive).
    pub fn receive_newest(&self) -> Result<Option<Newest<H>>, WireError> {
        let Some(mut sample) = self.receive()? else {
            return Ok(None);
        };
        let mut skipped = 0;
        if self.max_borrowed < 2 {
            return Ok(Some(Newest { sample, skipped }));
        }
        while !sample.user_header().is_dropped() {
            let Some(newer) = self.receive()? else {
                break;
            };
            drop(std::mem::replace(&mut sample, newer));
            skipped += 1;
        }
        Ok(Some(Newest { sample, skipped }))
    }
}
