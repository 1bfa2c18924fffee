//! The receiving end of a stream in a process: shared memory from a producer on the same
//! machine, zenoh from one on another.

use super::placement::{Placement, presence_key, stream_key};
use super::setup_err;
use crate::dataflow::{Dataflow, StreamRef};
use crate::executor::{Event, RunError};
use dallebot_shm::ipc::Domain;
use dallebot_shm::net::Net;
use dallebot_shm::wire::WireEvent;
use std::sync::Arc;
use std::time::Duration;

pub(super) fn to_event(ev: WireEvent) -> Event {
    match ev {
        WireEvent::Message(e) => Event::Message(Arc::new(e)),
        WireEvent::Watermark(w) => Event::Watermark(w),
        WireEvent::End => Event::End,
    }
}

/// Either end of a stream's receiving side.
pub(super) enum Incoming {
    Shm(Box<dallebot_shm::ipc::Subscriber>),
    Net(dallebot_shm::net::NetSubscriber),
}

impl Incoming {
    pub(super) fn recv_timeout(&self, t: Duration) -> Result<Option<WireEvent>, String> {
        match self {
            Incoming::Shm(s) => s.recv_timeout(t).map_err(|e| e.to_string()),
            Incoming::Net(s) => s.recv_timeout(t).map_err(|e| e.to_string()),
        }
    }
}

/// One run's view of the transports of a process: enough to open any stream's end.
pub(super) struct Ends<'a> {
    pub df: &'a Dataflow,
    pub place: &'a Placement,
    pub run: &'a str,
    pub domain: &'a Domain,
    pub net: Option<&'a Net>,
}

/// Opens the receiving end of `s` for a consumer on `here` named `who`.
pub(super) fn incoming(
    e: &Ends<'_>,
    s: StreamRef,
    here: Option<&str>,
    who: &str,
) -> Result<Incoming, RunError> {
    let (df, place, run, domain, net) = (e.df, e.place, e.run, e.domain, e.net);
    let port = &df.nodes[s.node].spec.outputs[s.output];
    if place.machine(df, s.node) == here {
        let sub = domain
            .subscriber(
                &stream_key(df, s),
                &df.stream_name(s),
                port.type_name,
                place.shape(df, s),
            )
            .map_err(setup_err)?;
        Ok(Incoming::Shm(Box::new(sub)))
    } else {
        let net = net.ok_or_else(|| setup_err("a stream from another machine needs zenoh"))?;
        let sub = net
            .subscriber(
                &stream_key(df, s),
                &df.stream_name(s),
                port.type_name,
                &presence_key(run, df, s, who),
            )
            .map_err(setup_err)?;
        Ok(Incoming::Net(sub))
    }
}
