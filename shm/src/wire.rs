//! The wire form of a stream event, the same on every transport: a fixed `#[repr(C)]`
//! [`WireHeader`] and the payload bytes. iceoryx2 carries the header as its user header and
//! the payload as the sample; zenoh carries `header ++ payload`.

use crate::{CodecError, Envelope, Header, Time};
use bytemuck::{Pod, Zeroable};
use bytes::Bytes;
use iceoryx2::prelude::ZeroCopySend;

/// What a stream carries: messages, progress, and its end.
#[derive(Clone, Debug, PartialEq)]
pub enum WireEvent {
    Message(Envelope),
    /// Nothing earlier than this time will follow.
    Watermark(Time),
    End,
}

pub const KIND_MESSAGE: u32 = 1;
pub const KIND_WATERMARK: u32 = 2;
pub const KIND_END: u32 = 3;

/// The envelope header in fixed form. The stream name and payload type name are not sent:
/// both ends know them from the descriptor, and `type_hash` checks they agree.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Pod, Zeroable, ZeroCopySend)]
#[repr(C)]
#[type_name("dallebot.WireHeader.v1")]
pub struct WireHeader {
    pub kind: u32,
    pub type_version: u32,
    pub seq: u64,
    pub t: u64,
    pub iteration: u32,
    pub reserved: u32,
    pub type_hash: u64,
    pub content_hash: [u8; 16],
    pub payload_len: u64,
}

pub const WIRE_HEADER_LEN: usize = std::mem::size_of::<WireHeader>();

/// A stable 64-bit hash of a payload type name.
pub fn type_hash(type_name: &str) -> u64 {
    let h = blake3::hash(type_name.as_bytes());
    u64::from_le_bytes(h.as_bytes()[..8].try_into().expect("8 bytes"))
}

impl WireHeader {
    pub fn for_event(event: &WireEvent) -> WireHeader {
        match event {
            WireEvent::Message(e) => WireHeader::for_message(&e.header, e.payload.len()),
            WireEvent::Watermark(w) => WireHeader {
                kind: KIND_WATERMARK,
                t: w.t,
                iteration: w.iteration,
                ..WireHeader::default()
            },
            WireEvent::End => WireHeader {
                kind: KIND_END,
                ..WireHeader::default()
            },
        }
    }

    pub fn for_message(h: &Header, payload_len: usize) -> WireHeader {
        WireHeader {
            kind: KIND_MESSAGE,
            type_version: u32::from(h.type_version),
            seq: h.seq,
            t: h.time.t,
            iteration: h.time.iteration,
            reserved: 0,
            type_hash: type_hash(&h.type_name),
            content_hash: h.content_hash,
            payload_len: payload_len as u64,
        }
    }

    /// Rebuilds the event; `stream` and `type_name` are what the receiver expects.
    pub fn into_event(
        self,
        stream: &str,
        type_name: &str,
        payload: Bytes,
    ) -> Result<WireEvent, CodecError> {
        let bad = |reason: String| CodecError::Decode {
            type_name: format!("message on `{stream}`"),
            reason,
        };
        let time = Time {
            t: self.t,
            iteration: self.iteration,
        };
        match self.kind {
            KIND_WATERMARK => Ok(WireEvent::Watermark(time)),
            KIND_END => Ok(WireEvent::End),
            KIND_MESSAGE => {
                if self.type_hash != type_hash(type_name) {
                    return Err(bad(format!(
                        "its payload type is not `{type_name}` (was the sender built from another descriptor or version?)"
                    )));
                }
                if self.payload_len != payload.len() as u64 {
                    return Err(bad(format!(
                        "header says {} payload bytes, got {}",
                        self.payload_len,
                        payload.len()
                    )));
                }
                Ok(WireEvent::Message(Envelope {
                    header: Header {
                        stream: stream.to_owned(),
                        seq: self.seq,
                        time,
                        type_name: type_name.to_owned(),
                        type_version: u16::try_from(self.type_version)
                            .map_err(|_| bad("type version out of range".into()))?,
                        content_hash: self.content_hash,
                    },
                    payload,
                }))
            }
            other => Err(bad(format!("unknown event kind {other}"))),
        }
    }
}

/// `header ++ payload`, for byte-stream transports.
pub fn to_frame(event: &WireEvent) -> Vec<u8> {
    let payload: &[u8] = match event {
        WireEvent::Message(e) => &e.payload,
        _ => &[],
    };
    frame(WireHeader::for_event(event), payload)
}

/// `header ++ payload`.
pub fn frame(header: WireHeader, payload: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(WIRE_HEADER_LEN + payload.len());
    out.extend_from_slice(bytemuck::bytes_of(&header));
    out.extend_from_slice(payload);
    out
}

/// Parses what [`to_frame`] produced; the payload is a slice of `bytes`, not a copy.
pub fn from_frame(stream: &str, type_name: &str, bytes: Bytes) -> Result<WireEvent, CodecError> {
    if bytes.len() < WIRE_HEADER_LEN {
        return Err(CodecError::Decode {
            type_name: format!("message on `{stream}`"),
            reason: format!("{} bytes are too few for a header", bytes.len()),
        });
    }
    let header: WireHeader = bytemuck::pod_read_unaligned(&bytes[..WIRE_HEADER_LEN]);
    header.into_event(stream, type_name, bytes.slice(WIRE_HEADER_LEN..))
}

/// What a receiver has seen of one stream, to refuse what the stream's one producer never
/// sends: a message out of its order (a duplicate, a replay, another sender's) or anything
/// after the end.
#[derive(Debug, Default)]
pub struct StreamOrder {
    next: u64,
    ended: bool,
}

impl StreamOrder {
    /// Takes `event` as the stream's next, or says why it cannot be.
    pub fn check(&mut self, event: &WireEvent) -> Result<(), String> {
        if self.ended {
            return Err("an event after the stream's end".into());
        }
        match event {
            WireEvent::Message(e) if e.header.seq != self.next => Err(format!(
                "message {} where message {} comes next: a duplicate, a replay or another sender's",
                e.header.seq, self.next
            )),
            WireEvent::Message(_) => {
                self.next += 1;
                Ok(())
            }
            WireEvent::Watermark(_) => Ok(()),
            WireEvent::End => {
                self.ended = true;
                Ok(())
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::encode;

    #[test]
    fn a_stream_takes_its_messages_in_order_and_nothing_after_its_end() {
        let message = |seq| {
            WireEvent::Message(Envelope::new(
                "a/x",
                seq,
                Time::at(seq),
                encode(&1u64).unwrap(),
            ))
        };
        let mut order = StreamOrder::default();
        for ev in [message(0), WireEvent::Watermark(Time::at(1)), message(1)] {
            order.check(&ev).unwrap();
        }
        let dup = order.check(&message(1)).unwrap_err();
        assert!(dup.contains("message 1 where message 2"), "{dup}");
        assert!(order.check(&message(5)).is_err(), "a gap");
        order.check(&message(2)).unwrap();
        order.check(&WireEvent::End).unwrap();
        for ev in [message(3), WireEvent::End] {
            assert!(
                order
                    .check(&ev)
                    .unwrap_err()
                    .contains("after the stream's end")
            );
        }
    }

    #[test]
    fn events_round_trip_through_frames() {
        let env = Envelope::new(
            "a/x",
            4,
            Time { t: 9, iteration: 2 },
            encode(&1.5f64).unwrap(),
        );
        for ev in [
            WireEvent::Message(env),
            WireEvent::Watermark(Time::at(30)),
            WireEvent::End,
        ] {
            let back = from_frame("a/x", "f64", Bytes::from(to_frame(&ev))).unwrap();
            assert_eq!(back, ev);
        }
    }

    #[test]
    fn a_wrong_type_or_length_is_refused() {
        let env = Envelope::new("a/x", 0, Time::ZERO, encode(&1u64).unwrap());
        let frame = to_frame(&WireEvent::Message(env));
        let e = from_frame("a/x", "f64", Bytes::from(frame.clone())).unwrap_err();
        assert!(e.to_string().contains("payload type is not `f64`"), "{e}");
        let short = Bytes::from(frame[..frame.len() - 1].to_vec());
        assert!(from_frame("a/x", "u64", short).is_err());
        assert!(from_frame("a/x", "u64", Bytes::from_static(b"tiny")).is_err());
    }
}
