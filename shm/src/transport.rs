//! The seam between the runtime and the transports: a stream's sending and receiving ends
//! as traits, whichever carries them (iceoryx2 shared memory on the host, zenoh between
//! machines), with one error type. The runtime decides per stream which end to open and
//! from then on sees only these traits.

use crate::ipc;
use crate::net::{NetError, NetPublisher, NetSubscriber};
use crate::wire::{WireEvent, WireHeader};
use bytes::Bytes;
use std::time::Duration;

/// Why a stream's end failed, on either transport.
#[derive(Debug, thiserror::Error)]
pub enum StreamError {
    #[error(transparent)]
    Host(#[from] ipc::TransportError),
    #[error(transparent)]
    Network(#[from] NetError),
}

/// The sending end of a stream in another process or on another machine.
pub trait StreamSender: Send + Sync {
    /// Sends `header ++ payload` (a message, or a bare event with an empty payload).
    fn send_parts(&self, header: WireHeader, payload: &Bytes) -> Result<(), StreamError>;
}

/// The receiving end of a stream from another process or another machine.
pub trait StreamReceiver: Send {
    /// The next event within `timeout`, if any.
    fn recv_timeout(&self, timeout: Duration) -> Result<Option<WireEvent>, StreamError>;
    /// Waits until the stream's publisher exists, so that nothing it sends from then on
    /// is missed (shared memory; on zenoh subscriptions announce themselves instead).
    fn connect(&self, _timeout: Duration) -> Result<(), StreamError> {
        Ok(())
    }
}

impl StreamSender for ipc::Publisher {
    fn send_parts(&self, header: WireHeader, payload: &Bytes) -> Result<(), StreamError> {
        ipc::Publisher::send_parts(self, header, payload)?;
        Ok(())
    }
}

impl StreamSender for NetPublisher {
    fn send_parts(&self, header: WireHeader, payload: &Bytes) -> Result<(), StreamError> {
        // Bytes clones share the buffer: zenoh takes the payload without a copy.
        Ok(NetPublisher::send_parts(self, header, payload.clone())?)
    }
}

impl StreamReceiver for ipc::Subscriber {
    fn recv_timeout(&self, timeout: Duration) -> Result<Option<WireEvent>, StreamError> {
        Ok(ipc::Subscriber::recv_timeout(self, timeout)?)
    }

    fn connect(&self, timeout: Duration) -> Result<(), StreamError> {
        Ok(ipc::Subscriber::connect(self, timeout)?)
    }
}

impl StreamReceiver for NetSubscriber {
    fn recv_timeout(&self, timeout: Duration) -> Result<Option<WireEvent>, StreamError> {
        Ok(NetSubscriber::recv_timeout(self, timeout)?)
    }
}
