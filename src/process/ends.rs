//! The one place that decides which transport carries a stream between processes: shared
//! memory between processes of one machine, zenoh between machines. Past this, the
//! runtime sees only the transport seam's traits.

use super::placement::{Placement, presence_key, presence_pattern, stream_key};
use super::{RunId, setup_err};
use crate::dataflow::{Dataflow, StreamRef};
use crate::executor::{Event, RunError, Sink};
use dallebot_shm::ipc::Domain;
use dallebot_shm::net::Net;
use dallebot_shm::transport::StreamReceiver;
use dallebot_shm::wire::WireEvent;
use std::sync::Arc;

pub(super) fn to_event(ev: WireEvent) -> Event {
    match ev {
        WireEvent::Message(e) => Event::Message(Arc::new(e)),
        WireEvent::Watermark(w) => Event::Watermark(w),
        WireEvent::End => Event::End,
    }
}

/// A stream's receiving end in this process, whichever transport carries it.
pub(super) type Incoming = Box<dyn StreamReceiver>;

/// One run's view of the transports of a process: enough to open any stream's end.
pub(super) struct Ends<'a> {
    pub df: &'a Dataflow,
    pub place: &'a Placement,
    pub run: &'a RunId,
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
                &stream_key(run, df, s),
                &df.stream_name(s),
                port.type_name,
                place.shape(df, s),
            )
            .map_err(setup_err)?;
        Ok(Box::new(sub))
    } else {
        let net = net.ok_or_else(|| setup_err("a stream from another machine needs zenoh"))?;
        let sub = net
            .subscriber(
                &stream_key(run, df, s),
                &df.stream_name(s),
                port.type_name,
                &presence_key(run, df, s, who),
            )
            .map_err(setup_err)?;
        Ok(Box::new(sub))
    }
}

/// Remote subscribers a producer waits for: their presence pattern and how many.
pub(super) type RemoteSubscribers = (String, usize);

/// The sending ends of `s` from its producer: shared memory when a consumer is on the
/// producer's machine, zenoh when one is on another; with zenoh, the presence pattern and
/// how many remote subscribers to wait for.
pub(super) fn outgoing(
    e: &Ends<'_>,
    s: StreamRef,
) -> Result<(Vec<Sink>, Option<RemoteSubscribers>), RunError> {
    let (df, place, run) = (e.df, e.place, e.run);
    let mut out = Vec::new();
    if place.local_consumers(df, s) > 0 {
        let p = e
            .domain
            .publisher(&stream_key(run, df, s), place.shape(df, s))
            .map_err(setup_err)?;
        out.push(Sink::Remote(Arc::new(p)));
    }
    let n = place.remote_consumers(df, s);
    if n == 0 {
        return Ok((out, None));
    }
    let net = e
        .net
        .ok_or_else(|| setup_err("a stream to another machine needs zenoh"))?;
    let p = net.publisher(&stream_key(run, df, s)).map_err(setup_err)?;
    out.push(Sink::Remote(Arc::new(p)));
    Ok((out, Some((presence_pattern(e.run, df, s), n))))
}
