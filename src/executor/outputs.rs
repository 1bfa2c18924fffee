//! Where a node's messages go: its output streams with their sequence numbers, digests,
//! watermarks and subscribers (threads of this process, shared memory, zenoh).

use super::{Event, Message, RunError};
use crate::dataflow::Node;
use crate::digest::StreamDigest;
use bytes::Bytes;
use crossbeam_channel::Sender;
use dallebot_shm::transport::StreamSender;
use dallebot_shm::wire::{WireEvent, WireHeader};
use dallebot_shm::{EncodedPayload, Envelope, Time};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;
use std::sync::Arc;
use std::time::Duration;

/// Where an output's messages go: a node thread of this process, or the subscribers of
/// another process or machine through a transport's sending end.
pub(crate) enum Sink {
    Local(Sender<Event>),
    Remote(Arc<dyn StreamSender>),
}

impl Sink {
    pub(crate) fn send(&self, event: Event) -> Result<(), String> {
        match self {
            // A subscriber that has ended needs nothing more.
            Sink::Local(tx) => {
                let _ = tx.send(event);
                Ok(())
            }
            Sink::Remote(p) => {
                let none = Bytes::new();
                let (header, payload) = match &event {
                    Event::Message(m) => (
                        WireHeader::for_message(&m.header, m.payload.len()),
                        &m.payload,
                    ),
                    Event::Watermark(w) => {
                        (WireHeader::for_event(&WireEvent::Watermark(*w)), &none)
                    }
                    Event::End => (WireHeader::for_event(&WireEvent::End), &none),
                };
                p.send_parts(header, payload).map_err(|e| e.to_string())
            }
        }
    }
}

pub(super) struct Outputs {
    node: String,
    streams: Vec<String>,
    stream_ids: Vec<usize>,
    subscribers: Vec<Vec<Sink>>,
    seq: Vec<u64>,
    digests: Vec<StreamDigest>,
    collected: Vec<Vec<Message>>,
    collect: bool,
    tap: Option<Sender<(usize, Message)>>,
    watermark: Time,
    /// The latest time [`Outputs::hint`] announced.
    hinted: Time,
}

impl Outputs {
    pub(super) fn new(
        node: &Node,
        stream_ids: Vec<usize>,
        subscribers: Vec<Vec<Sink>>,
        collect: bool,
        tap: Option<Sender<(usize, Message)>>,
    ) -> Outputs {
        let n = node.spec.outputs.len();
        Outputs {
            node: node.id.clone(),
            streams: (0..n).map(|o| node.stream(o)).collect(),
            stream_ids,
            subscribers,
            seq: vec![0; n],
            digests: vec![StreamDigest::default(); n],
            collected: vec![Vec::new(); n],
            collect,
            tap,
            watermark: Time::ZERO,
            hinted: Time::ZERO,
        }
    }

    fn transport(&self, error: String) -> RunError {
        RunError::Transport {
            node: self.node.clone(),
            error,
        }
    }

    pub(super) fn emit(
        &mut self,
        output: usize,
        time: Time,
        payload: EncodedPayload,
        chaos: &mut Chaos,
    ) -> Result<(), RunError> {
        let env = Envelope::new(&self.streams[output], self.seq[output], time, payload);
        self.seq[output] += 1;
        self.forward(output, Arc::new(env), chaos)
    }

    /// Delivers a message that already has its header (own or recorded).
    pub(super) fn forward(
        &mut self,
        output: usize,
        msg: Message,
        chaos: &mut Chaos,
    ) -> Result<(), RunError> {
        self.digests[output].update(&msg);
        if self.collect {
            self.collected[output].push(msg.clone());
        }
        if let Some(tap) = &self.tap {
            // A recorder that went away has reported its own error.
            let _ = tap.send((self.stream_ids[output], msg.clone()));
        }
        self.hint(output, msg.header.time);
        for sub in &self.subscribers[output] {
            chaos.perturb();
            sub.send(Event::Message(msg.clone()))
                .map_err(|e| self.transport(e))?;
        }
        Ok(())
    }

    /// Drops every subscriber's sender, so that they notice this node has gone.
    pub(super) fn disconnect(&mut self) {
        self.subscribers.clear();
    }

    pub(super) fn finish(self) -> Vec<(StreamDigest, Vec<Message>)> {
        self.digests.into_iter().zip(self.collected).collect()
    }

    /// Before a message at `time` on `output`, which may wait for room: tells the local
    /// subscribers of the other outputs, where they have room, that nothing earlier than
    /// `time` comes from this node (reactions run in time order). A subscriber that holds
    /// back a full input from this node while it waits on another of its outputs then sees
    /// that output move on at once.
    fn hint(&mut self, output: usize, time: Time) {
        if time <= self.hinted {
            return;
        }
        self.hinted = time;
        for (o, subs) in self.subscribers.iter().enumerate() {
            for sub in subs.iter().filter(|_| o != output) {
                if let Sink::Local(tx) = sub {
                    let _ = tx.try_send(Event::Watermark(time));
                }
            }
        }
    }

    pub(super) fn advance(&mut self, w: Time) -> Result<(), RunError> {
        if w > self.watermark {
            self.watermark = w;
            for sub in self.subscribers.iter().flatten() {
                sub.send(if w == Time::END {
                    Event::End
                } else {
                    Event::Watermark(w)
                })
                .map_err(|e| self.transport(e))?;
            }
        }
        Ok(())
    }
}

/// Random sleeps and yields for schedule-perturbation tests; a no-op otherwise.
pub(super) struct Chaos(Option<ChaCha8Rng>);

impl Chaos {
    pub(super) fn new(seed: Option<u64>, node: usize) -> Chaos {
        Chaos(seed.map(|s| {
            ChaCha8Rng::seed_from_u64(s ^ (node as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15))
        }))
    }
    pub(super) fn perturb(&mut self) {
        if let Some(rng) = &mut self.0 {
            match rng.random_range(0..8u8) {
                0..=3 => {}
                4 | 5 => std::thread::yield_now(),
                _ => std::thread::sleep(Duration::from_micros(rng.random_range(1..300))),
            }
        }
    }
}
