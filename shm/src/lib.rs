//! The dallebot message plane: the [`Envelope`] that every stream carries, the logical
//! [`Time`] it is stamped with, and the [`Payload`] codec (serde + bincode 2).
//!
//! Everything that crosses a node boundary — between threads, processes or machines, or into
//! a recording — is an envelope produced here, so that a recording, a replay and a live run
//! hash the very same bytes.
//!
//! It depends on no other dallebot crate and must not: it knows nothing of operators, of
//! the pipeline or of the runtime that schedules them.

use serde::{Deserialize, Serialize, de::DeserializeOwned};
use std::fmt;

pub mod frame;
pub mod ipc;
pub mod net;
pub mod transport;
pub mod wire;
pub use frame::{Encoding, Frame, FrameHeader, FrameView};

/// This crate's version (recordings store it).
pub const VERSION: &str = env!("CARGO_PKG_VERSION");

/// Logical time: `t` in nanoseconds on the dataflow's clock, and the feedback `iteration`
/// within that `t`. A feedback edge delivers a message sent at `(t, i)` at `(t, i + 1)`, so
/// loops advance without inventing wall-clock instants. Ordered lexicographically.
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize,
)]
pub struct Time {
    pub t: u64,
    pub iteration: u32,
}

impl Time {
    pub const ZERO: Time = Time { t: 0, iteration: 0 };
    /// Later than any message: the frontier of a stream that has ended.
    pub const END: Time = Time {
        t: u64::MAX,
        iteration: u32::MAX,
    };

    pub const fn at(t: u64) -> Time {
        Time { t, iteration: 0 }
    }

    /// The time a feedback edge delivers a message sent at `self`.
    pub fn next_iteration(self) -> Time {
        if self == Time::END {
            return self;
        }
        Time {
            t: self.t,
            iteration: self.iteration.saturating_add(1),
        }
    }
}

impl fmt::Display for Time {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if *self == Time::END {
            return f.write_str("end");
        }
        write!(f, "{}", format_nanos(self.t))?;
        if self.iteration > 0 {
            write!(f, "#{}", self.iteration)?;
        }
        Ok(())
    }
}

/// Nanoseconds as the shortest exact unit: `0s`, `10ms`, `1.5s`, `250us`.
pub fn format_nanos(ns: u64) -> String {
    const UNITS: [(u64, &str); 4] = [
        (1_000_000_000, "s"),
        (1_000_000, "ms"),
        (1_000, "us"),
        (1, "ns"),
    ];
    if ns == 0 {
        return "0s".into();
    }
    for (scale, unit) in UNITS {
        if ns >= scale {
            let whole = ns / scale;
            let frac = ns % scale;
            if frac == 0 {
                return format!("{whole}{unit}");
            }
            let digits = scale.ilog10() as usize;
            let frac = format!("{frac:0digits$}");
            return format!("{whole}.{}{unit}", frac.trim_end_matches('0'));
        }
    }
    unreachable!("ns >= 1 matches the last unit")
}

/// What every message says about itself.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Header {
    /// `node/output`.
    pub stream: String,
    /// Per-stream sequence number, from 0.
    pub seq: u64,
    pub time: Time,
    /// The payload's type name ([`Payload::TYPE_NAME`]) and version.
    pub type_name: String,
    pub type_version: u16,
    /// blake3 of the payload bytes, truncated to 128 bits.
    pub content_hash: [u8; 16],
}

/// One message: header plus the encoded payload. The payload bytes may live in shared
/// memory (a received iceoryx2 sample): cloning an envelope never copies them.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Envelope {
    pub header: Header,
    pub payload: bytes::Bytes,
}

impl Envelope {
    pub fn new(stream: &str, seq: u64, time: Time, payload: EncodedPayload) -> Envelope {
        Envelope {
            header: Header {
                stream: stream.to_owned(),
                seq,
                time,
                type_name: payload.type_name.to_owned(),
                type_version: payload.type_version,
                content_hash: content_hash(&payload.bytes),
            },
            payload: payload.bytes.into(),
        }
    }

    /// The envelope's wire form (also what recordings store).
    pub fn to_bytes(&self) -> Vec<u8> {
        bincode::serde::encode_to_vec(self, config()).expect("an envelope always encodes")
    }

    pub fn from_bytes(bytes: &[u8]) -> Result<Envelope, CodecError> {
        let (envelope, used): (Envelope, usize) =
            bincode::serde::decode_from_slice(bytes, decode_config()).map_err(|e| {
                CodecError::Decode {
                    type_name: "Envelope".into(),
                    reason: e.to_string(),
                }
            })?;
        if used != bytes.len() {
            return Err(CodecError::Decode {
                type_name: "Envelope".into(),
                reason: format!("{} trailing bytes", bytes.len() - used),
            });
        }
        if envelope.header.content_hash != content_hash(&envelope.payload) {
            return Err(CodecError::Decode {
                type_name: "Envelope".into(),
                reason: "content hash does not match the payload".into(),
            });
        }
        Ok(envelope)
    }

    pub fn decode<P: Payload>(&self) -> Result<P, CodecError> {
        if self.header.type_name != P::TYPE_NAME || self.header.type_version != P::VERSION {
            return Err(CodecError::TypeMismatch {
                expected: format!("{} v{}", P::TYPE_NAME, P::VERSION),
                found: format!("{} v{}", self.header.type_name, self.header.type_version),
            });
        }
        decode::<P>(&self.payload)
    }
}

/// A type that can travel on a stream. The name is what descriptors type-check against,
/// so it must be stable; bump `VERSION` when the encoding changes.
///
/// Serde types use bincode ([`bincode_payload!`]); images and other large arrays use their
/// own fixed layout ([`frame`]) so that they can be read in place.
pub trait Payload: fmt::Debug + Send + Sized + 'static {
    const TYPE_NAME: &'static str;
    const VERSION: u16;
    fn encode_bytes(&self) -> Result<Vec<u8>, CodecError>;
    fn decode_bytes(bytes: &[u8]) -> Result<Self, CodecError>;
}

/// Makes serde types [`Payload`]s encoded with bincode:
/// `bincode_payload!(MyType => "lab/my-type");` or `bincode_payload!(MyType => "lab/my-type", 2);`
#[macro_export]
macro_rules! bincode_payload {
    ($($ty:ty => $name:literal $(, $version:literal)?);* $(;)?) => {
        $(impl $crate::Payload for $ty {
            const TYPE_NAME: &'static str = $name;
            const VERSION: u16 = $crate::bincode_payload!(@version $($version)?);
            fn encode_bytes(&self) -> Result<Vec<u8>, $crate::CodecError> {
                $crate::bincode_encode(self, $name)
            }
            fn decode_bytes(bytes: &[u8]) -> Result<Self, $crate::CodecError> {
                $crate::bincode_decode(bytes, $name)
            }
        })*
    };
    (@version) => { 1 };
    (@version $v:literal) => { $v };
}

bincode_payload!(
    bool => "bool";
    u64 => "u64";
    i64 => "i64";
    f64 => "f64";
    String => "string";
    Vec<f64> => "f64[]";
);

/// A payload already turned into bytes, with what it is.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct EncodedPayload {
    pub type_name: &'static str,
    pub type_version: u16,
    pub bytes: Vec<u8>,
}

#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum CodecError {
    #[error("cannot encode a `{type_name}` payload: {reason}")]
    Encode { type_name: String, reason: String },
    #[error("cannot decode a `{type_name}` payload: {reason}")]
    Decode { type_name: String, reason: String },
    #[error("payload type mismatch: expected `{expected}`, found `{found}`")]
    TypeMismatch { expected: String, found: String },
}

fn config() -> bincode::config::Configuration {
    bincode::config::standard()
}

/// The most bytes a decoded value may claim. Bincode allocates a string or byte buffer at the
/// length its prefix says before reading it, so a damaged or hostile message could otherwise
/// ask for any amount; beyond this it is refused. Larger than any frame a host carries.
pub const MAX_DECODED_BYTES: usize = 1 << 30;

fn decode_config() -> bincode::config::Configuration<
    bincode::config::LittleEndian,
    bincode::config::Varint,
    bincode::config::Limit<MAX_DECODED_BYTES>,
> {
    config().with_limit::<MAX_DECODED_BYTES>()
}

pub fn encode<P: Payload>(payload: &P) -> Result<EncodedPayload, CodecError> {
    Ok(EncodedPayload {
        type_name: P::TYPE_NAME,
        type_version: P::VERSION,
        bytes: payload.encode_bytes()?,
    })
}

pub fn decode<P: Payload>(bytes: &[u8]) -> Result<P, CodecError> {
    P::decode_bytes(bytes)
}

/// The bincode encoding of a serde payload (see [`bincode_payload!`]).
pub fn bincode_encode<T: Serialize>(value: &T, type_name: &str) -> Result<Vec<u8>, CodecError> {
    bincode::serde::encode_to_vec(value, config()).map_err(|e| CodecError::Encode {
        type_name: type_name.into(),
        reason: e.to_string(),
    })
}

pub fn bincode_decode<T: DeserializeOwned>(bytes: &[u8], type_name: &str) -> Result<T, CodecError> {
    let err = |reason: String| CodecError::Decode {
        type_name: type_name.into(),
        reason,
    };
    let (value, used) = bincode::serde::decode_from_slice(bytes, decode_config())
        .map_err(|e| err(e.to_string()))?;
    if used != bytes.len() {
        return Err(err(format!("{} trailing bytes", bytes.len() - used)));
    }
    Ok(value)
}

pub fn content_hash(bytes: &[u8]) -> [u8; 16] {
    let hash = blake3::hash(bytes);
    let mut out = [0u8; 16];
    out.copy_from_slice(&hash.as_bytes()[..16]);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lengths_that_claim_more_than_a_message_can_hold_are_refused_not_allocated() {
        let empty = EncodedPayload {
            type_name: "empty",
            type_version: 1,
            bytes: Vec::new(),
        };
        let env = Envelope::new("a/b", 0, Time::ZERO, empty);
        let good = env.to_bytes();
        assert_eq!(Envelope::from_bytes(&good).unwrap(), env);
        // Varint 253 announces a u64; 2^60 bytes of payload, then of stream name.
        let huge: Vec<u8> = std::iter::once(253)
            .chain((1u64 << 60).to_le_bytes())
            .collect();
        assert_eq!(
            *good.last().unwrap(),
            0,
            "the empty payload's length ends the envelope"
        );
        let payload = [&good[..good.len() - 1], &huge].concat();
        let stream = [&huge[..], &good[1..]].concat();
        for bytes in [payload, stream] {
            let e = Envelope::from_bytes(&bytes).unwrap_err().to_string();
            assert!(e.contains("Envelope"), "{e}");
        }
    }

    #[test]
    fn time_orders_by_t_then_iteration() {
        let a = Time { t: 5, iteration: 3 };
        let b = Time { t: 6, iteration: 0 };
        assert!(a < b);
        assert!(a < a.next_iteration());
        assert_eq!(Time::END.next_iteration(), Time::END);
        assert!(b < Time::END);
    }

    #[test]
    fn nanos_format_exactly() {
        assert_eq!(format_nanos(0), "0s");
        assert_eq!(format_nanos(10_000_000), "10ms");
        assert_eq!(format_nanos(1_500_000_000), "1.5s");
        assert_eq!(format_nanos(250_000), "250us");
        assert_eq!(format_nanos(1_000_001), "1.000001ms");
        assert_eq!(
            Time {
                t: 20_000_000,
                iteration: 2
            }
            .to_string(),
            "20ms#2"
        );
    }

    #[test]
    fn envelope_round_trips_and_checks_its_hash() {
        let env = Envelope::new("a/b", 3, Time::at(7), encode(&2.5f64).unwrap());
        let bytes = env.to_bytes();
        let back = Envelope::from_bytes(&bytes).unwrap();
        assert_eq!(back, env);
        assert_eq!(back.decode::<f64>().unwrap(), 2.5);
        assert!(matches!(
            back.decode::<u64>(),
            Err(CodecError::TypeMismatch { .. })
        ));
        let mut tampered = env.clone();
        let mut flipped = tampered.payload.to_vec();
        flipped[0] ^= 1;
        tampered.payload = flipped.into();
        assert!(Envelope::from_bytes(&tampered.to_bytes()).is_err());
        assert!(Envelope::from_bytes(&bytes[..bytes.len() - 1]).is_err());
    }

    #[test]
    fn decode_rejects_trailing_bytes() {
        let mut bytes = encode(&7u64).unwrap().bytes;
        bytes.push(0);
        assert!(decode::<u64>(&bytes).is_err());
    }
}
