//! The dallebot node API: what an operator is ([`Operator`], described by an
//! [`OperatorSpec`]), what it sees when it reacts ([`Context`]: logical time, seeded
//! randomness, parameters, typed inputs and outputs) and the [`Registry`] that lets a
//! `dataflow.yaml` name built-in operators.
//!
//! Operators never see threads, processes or transports: the same operator runs unchanged
//! in-process, as a process of its own or on another machine. Everything that could make a
//! reaction depend on timing (wall clock, entropy, scheduling) is kept out of the context.
//!
//! It depends only on the message plane (`dallebot-shm`), and must not depend on the
//! runtime, on a transport or on any operator.

use dallebot_shm::{EncodedPayload, Envelope, Payload, Time};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;
use serde::{Deserialize, Serialize};
use std::borrow::Cow;
use std::collections::BTreeMap;
use std::fmt;

pub use dallebot_shm as shm;

/// This crate's version (recordings store it).
pub const VERSION: &str = env!("CARGO_PKG_VERSION");

/// An input or output port of an operator, with the payload type it carries.
#[derive(Clone, Copy)]
pub struct PortSpec {
    pub name: &'static str,
    pub type_name: &'static str,
    pub type_version: u16,
    /// Renders an encoded payload of this port's type for humans (divergence reports).
    pub describe: fn(&[u8]) -> String,
    /// An output whose messages leave as they are sent, not when the reaction ends; an
    /// input whose messages each start a reaction as they arrive, before their time is
    /// complete, when it is the node's only trigger (see [`PortSpec::streamed`]).
    pub streamed: bool,
}

impl PortSpec {
    pub fn of<P: Payload>(name: &'static str) -> PortSpec {
        PortSpec {
            name,
            type_name: P::TYPE_NAME,
            type_version: P::VERSION,
            describe: describe_payload::<P>,
            streamed: false,
        }
    }

    /// Streamed: for work that arrives in parts (a generator's candidates). Each message
    /// of a streamed input is still its own reaction, in the order sent, with the other
    /// inputs' values complete for its time: the streaming changes when a reaction runs,
    /// never what it sees.
    pub fn streamed(self) -> PortSpec {
        PortSpec {
            streamed: true,
            ..self
        }
    }

    /// `name: type`.
    pub fn signature(&self) -> String {
        format!("{}: {}", self.name, self.type_name)
    }
}

impl fmt::Debug for PortSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.signature())
    }
}

fn describe_payload<P: Payload>(bytes: &[u8]) -> String {
    match dallebot_shm::decode::<P>(bytes) {
        Ok(value) => {
            let mut text = format!("{value:?}");
            if text.len() > 200 {
                let cut = (0..=200)
                    .rev()
                    .find(|&i| text.is_char_boundary(i))
                    .unwrap_or(0);
                text.truncate(cut);
                text.push('…');
            }
            text
        }
        Err(e) => format!("<{} bytes: {e}>", bytes.len()),
    }
}

/// The kind of a parameter value; descriptors and `--set` give values as text.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ParamKind {
    Bool,
    Int,
    Float,
    Text,
}

impl ParamKind {
    pub fn name(self) -> &'static str {
        match self {
            ParamKind::Bool => "a boolean (true or false)",
            ParamKind::Int => "an integer",
            ParamKind::Float => "a number",
            ParamKind::Text => "text",
        }
    }

    pub fn parse(self, text: &str) -> Result<ParamValue, String> {
        let bad = || format!("`{text}` is not {}", self.name());
        match self {
            ParamKind::Bool => match text {
                "true" => Ok(ParamValue::Bool(true)),
                "false" => Ok(ParamValue::Bool(false)),
                _ => Err(bad()),
            },
            ParamKind::Int => text.parse().map(ParamValue::Int).map_err(|_| bad()),
            ParamKind::Float => match text.parse::<f64>() {
                Ok(v) if v.is_finite() => Ok(ParamValue::Float(v)),
                _ => Err(bad()),
            },
            ParamKind::Text => Ok(ParamValue::Text(text.to_owned())),
        }
    }
}

/// A parameter an operator accepts.
#[derive(Clone, Debug)]
pub struct ParamSpec {
    pub name: &'static str,
    pub kind: ParamKind,
    /// `None`: the descriptor must set it. Owned where it is written from the algorithm's
    /// own default (`Params::default()`), so that the two cannot drift apart.
    pub default: Option<Cow<'static, str>>,
    pub doc: &'static str,
    /// The least and greatest value a number may take; `validate` refuses others.
    pub bounds: Option<(f64, f64)>,
}

impl ParamSpec {
    /// Bounds the parameter's value to `lo..=hi`: what the algorithm can do in reasonable
    /// time and memory, or what its meaning allows.
    pub fn within(mut self, lo: f64, hi: f64) -> ParamSpec {
        self.bounds = Some((lo, hi));
        self
    }

    /// Why `value` is outside the bounds, if it is.
    pub fn out_of_bounds(&self, value: &ParamValue) -> Option<String> {
        let (lo, hi) = self.bounds?;
        let v = match value {
            ParamValue::Int(v) => *v as f64,
            ParamValue::Float(v) => *v,
            _ => return None,
        };
        (!(lo..=hi).contains(&v)).then(|| {
            format!(
                "`{value}` is out of range: `{}` is from {} to {}",
                self.name,
                bound(lo),
                bound(hi)
            )
        })
    }
}

/// A bound as people write it: `256`, `0.05`, `1e-15`.
pub fn bound(v: f64) -> String {
    if v.fract() == 0.0 && v.abs() < 1e15 {
        format!("{}", v as i64)
    } else {
        format!("{v:?}")
    }
}

/// A resolved parameter value.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum ParamValue {
    Bool(bool),
    Int(i64),
    Float(f64),
    Text(String),
}

impl fmt::Display for ParamValue {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ParamValue::Bool(v) => write!(f, "{v}"),
            ParamValue::Int(v) => write!(f, "{v}"),
            ParamValue::Float(v) => write!(f, "{v:?}"),
            ParamValue::Text(v) => f.write_str(v),
        }
    }
}

/// A node's resolved parameters: every parameter of its operator, with defaults filled in.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Params(pub BTreeMap<String, ParamValue>);

impl Params {
    fn get(&self, name: &str) -> Result<&ParamValue, OperatorError> {
        self.0.get(name).ok_or_else(|| OperatorError::Param {
            param: name.to_owned(),
            reason: "not set".into(),
        })
    }

    fn wrong(name: &str, value: &ParamValue, kind: ParamKind) -> OperatorError {
        OperatorError::Param {
            param: name.to_owned(),
            reason: format!("`{value}` is not {}", kind.name()),
        }
    }

    pub fn f64(&self, name: &str) -> Result<f64, OperatorError> {
        match self.get(name)? {
            ParamValue::Float(v) => Ok(*v),
            ParamValue::Int(v) => Ok(*v as f64),
            other => Err(Self::wrong(name, other, ParamKind::Float)),
        }
    }

    pub fn i64(&self, name: &str) -> Result<i64, OperatorError> {
        match self.get(name)? {
            ParamValue::Int(v) => Ok(*v),
            other => Err(Self::wrong(name, other, ParamKind::Int)),
        }
    }

    pub fn bool(&self, name: &str) -> Result<bool, OperatorError> {
        match self.get(name)? {
            ParamValue::Bool(v) => Ok(*v),
            other => Err(Self::wrong(name, other, ParamKind::Bool)),
        }
    }

    pub fn text(&self, name: &str) -> Result<&str, OperatorError> {
        match self.get(name)? {
            ParamValue::Text(v) => Ok(v),
            other => Err(Self::wrong(name, other, ParamKind::Text)),
        }
    }
}

/// Why a reaction (or building an operator) failed.
#[derive(Debug, thiserror::Error)]
pub enum OperatorError {
    #[error("input `{input}`: {reason}")]
    Input { input: String, reason: String },
    #[error("output `{output}`: {reason}")]
    Output { output: String, reason: String },
    #[error("parameter `{param}`: {reason}")]
    Param { param: String, reason: String },
    #[error("{0}")]
    Failed(String),
}

/// A dataflow operator. `react` runs once per logical time at which its inputs trigger it
/// (see the determinism contract); its state carries over between reactions, which run in a
/// deterministic order.
pub trait Operator: Send {
    fn react(&mut self, ctx: &mut Context<'_>) -> Result<(), OperatorError>;
}

pub type BuildFn = fn(&Params) -> Result<Box<dyn Operator>, OperatorError>;

/// What an operator is called, what it consumes and produces, and how to build one.
#[derive(Clone)]
pub struct OperatorSpec {
    pub name: &'static str,
    pub summary: &'static str,
    pub inputs: Vec<PortSpec>,
    pub outputs: Vec<PortSpec>,
    pub params: Vec<ParamSpec>,
    pub build: BuildFn,
}

impl OperatorSpec {
    pub fn input(&self, name: &str) -> Option<&PortSpec> {
        self.inputs.iter().find(|p| p.name == name)
    }
    pub fn output(&self, name: &str) -> Option<&PortSpec> {
        self.outputs.iter().find(|p| p.name == name)
    }
    pub fn param(&self, name: &str) -> Option<&ParamSpec> {
        self.params.iter().find(|p| p.name == name)
    }
}

impl fmt::Debug for OperatorSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("OperatorSpec")
            .field("name", &self.name)
            .field("inputs", &self.inputs)
            .field("outputs", &self.outputs)
            .finish_non_exhaustive()
    }
}

/// Whether a node of an operator, built with these parameters, is a source of the world
/// (a paid, non-deterministic service): its outputs cannot be made again.
pub type WorldFn = fn(&Params) -> bool;

/// Operators known by name.
#[derive(Clone, Debug, Default)]
pub struct Registry {
    specs: BTreeMap<&'static str, OperatorSpec>,
    world: BTreeMap<&'static str, WorldFn>,
}

impl Registry {
    pub fn new() -> Registry {
        Registry::default()
    }

    /// Adds an operator. Names are unique: registering a name twice is a programming error.
    pub fn register(&mut self, spec: OperatorSpec) -> &mut Registry {
        let name = spec.name;
        assert!(
            self.specs.insert(name, spec).is_none(),
            "operator `{name}` registered twice"
        );
        self
    }

    /// Puts `spec` in place of the operator of the same name (e.g. a lab's own version of
    /// a built-in), returning the one it replaces.
    pub fn replace(&mut self, spec: OperatorSpec) -> Option<OperatorSpec> {
        self.specs.insert(spec.name, spec)
    }

    pub fn get(&self, name: &str) -> Option<&OperatorSpec> {
        self.specs.get(name)
    }

    /// Declares when the operator `name` is a source of the world: a replay then takes such
    /// a node's outputs from the recording instead of running it (the recording is the
    /// truth; a service is never asked again).
    pub fn world_source(&mut self, name: &'static str, when: WorldFn) -> &mut Registry {
        self.world.insert(name, when);
        self
    }

    pub fn is_world_source(&self, name: &str, params: &Params) -> bool {
        self.world.get(name).is_some_and(|f| f(params))
    }

    /// Names in alphabetical order.
    pub fn names(&self) -> impl Iterator<Item = &'static str> + '_ {
        self.specs.keys().copied()
    }

    pub fn specs(&self) -> impl Iterator<Item = &OperatorSpec> {
        self.specs.values()
    }

    /// Renders an encoded payload of the named type, if any registered port carries it.
    pub fn describe(&self, type_name: &str, bytes: &[u8]) -> String {
        self.specs
            .values()
            .flat_map(|s| s.inputs.iter().chain(&s.outputs))
            .find(|p| p.type_name == type_name)
            .map(|p| (p.describe)(bytes))
            .unwrap_or_else(|| format!("<{} bytes of {type_name}>", bytes.len()))
    }
}

/// One input as a reaction sees it: the message that triggered or joined into this reaction,
/// or the latched value, or nothing.
#[derive(Clone, Copy, Debug)]
pub struct InputSlot<'a> {
    pub name: &'a str,
    pub message: Option<&'a Envelope>,
}

/// The run's pulse: a count the runtime advances every [`PULSE_PERIOD`] while the run goes
/// on and this node hears its coordinator. It stops when the coordinator, the link to it
/// or the node's own process is gone; an operator that drives hardware passes it on as
/// the hardware's heartbeat.
#[derive(Clone, Debug, Default)]
pub struct Pulse(std::sync::Arc<std::sync::atomic::AtomicU64>);

/// How often the runtime beats a run's pulse.
pub const PULSE_PERIOD: std::time::Duration = std::time::Duration::from_millis(20);

impl Pulse {
    /// The runtime's side: one beat.
    pub fn beat(&self) {
        self.0.fetch_add(1, std::sync::atomic::Ordering::Release);
    }

    /// Beats so far.
    pub fn count(&self) -> u64 {
        self.0.load(std::sync::atomic::Ordering::Acquire)
    }
}

/// What the runtime hands a reaction; see [`Context::new`].
pub struct Reaction<'a> {
    pub node_id: &'a str,
    pub time: Time,
    pub seed: u64,
    /// Index of this reaction among those of the node at `time`.
    pub index: u32,
    pub params: &'a Params,
    pub inputs: &'a [InputSlot<'a>],
    pub outputs: &'a [PortSpec],
    /// Where `send` puts (output index, payload); the runtime stamps and delivers them.
    pub sent: &'a mut Vec<(usize, EncodedPayload)>,
    /// Delivers a streamed output's message at once; without it, streamed outputs wait in
    /// `sent` like the others. A failure (downstream gone) is the runtime's to report.
    pub deliver: Option<&'a mut dyn FnMut(usize, EncodedPayload) -> Result<(), ()>>,
    /// Called on every input read and send; the runtime's schedule-perturbation tests hook
    /// random sleeps in here.
    pub hook: Option<&'a mut dyn FnMut()>,
    /// The run's pulse; `None` where nothing beats it (a test's reaction).
    pub pulse: Option<&'a Pulse>,
    /// Whoever started the run confirmed that real hardware may move (`dallebot run
    /// --confirm`).
    pub confirmed: bool,
}

/// Everything a reaction may read and do.
pub struct Context<'a> {
    r: Reaction<'a>,
    rng: Option<ChaCha8Rng>,
}

impl<'a> Context<'a> {
    pub fn new(reaction: Reaction<'a>) -> Context<'a> {
        Context {
            r: reaction,
            rng: None,
        }
    }

    fn poke(&mut self) {
        if let Some(hook) = self.r.hook.as_mut() {
            hook();
        }
    }

    /// Logical time in nanoseconds.
    pub fn now(&self) -> u64 {
        self.r.time.t
    }

    /// Logical time including the feedback iteration.
    pub fn time(&self) -> Time {
        self.r.time
    }

    pub fn node_id(&self) -> &str {
        self.r.node_id
    }

    pub fn params(&self) -> &Params {
        self.r.params
    }

    /// The run's pulse (see [`Pulse`]); `None` where the runtime beats none.
    pub fn pulse(&self) -> Option<Pulse> {
        self.r.pulse.cloned()
    }

    /// Whether whoever started the run confirmed, when starting it, that real hardware
    /// may move (`dallebot run --confirm`). Never a parameter: a descriptor cannot say it.
    pub fn confirmed(&self) -> bool {
        self.r.confirmed
    }

    /// Randomness seeded from (dataflow seed, node id, logical time, reaction index): the
    /// same numbers in every run, whatever the schedule.
    pub fn rng(&mut self) -> &mut ChaCha8Rng {
        let r = &self.r;
        self.rng.get_or_insert_with(|| {
            let mut h = blake3::Hasher::new();
            h.update(b"dallebot.rng.v1");
            h.update(&r.seed.to_le_bytes());
            h.update(&(r.node_id.len() as u64).to_le_bytes());
            h.update(r.node_id.as_bytes());
            h.update(&r.time.t.to_le_bytes());
            h.update(&r.time.iteration.to_le_bytes());
            h.update(&r.index.to_le_bytes());
            ChaCha8Rng::from_seed(*h.finalize().as_bytes())
        })
    }

    fn slot(&self, name: &str) -> Result<&InputSlot<'a>, OperatorError> {
        self.r
            .inputs
            .iter()
            .find(|s| s.name == name)
            .ok_or_else(|| OperatorError::Input {
                input: name.to_owned(),
                reason: "the operator has no such input".into(),
            })
    }

    /// Whether `name` has a message in this reaction.
    pub fn has(&self, name: &str) -> bool {
        self.slot(name).is_ok_and(|s| s.message.is_some())
    }

    /// The message on input `name` in this reaction, decoded; `None` if it has none.
    pub fn input<P: Payload>(&mut self, name: &str) -> Result<Option<P>, OperatorError> {
        self.poke();
        let slot = self.slot(name)?;
        slot.message
            .map(|m| m.decode::<P>())
            .transpose()
            .map_err(|e| OperatorError::Input {
                input: name.to_owned(),
                reason: e.to_string(),
            })
    }

    /// Like [`Context::input`], but the input must have a message.
    pub fn require<P: Payload>(&mut self, name: &str) -> Result<P, OperatorError> {
        self.input(name)?.ok_or_else(|| OperatorError::Input {
            input: name.to_owned(),
            reason: "no message in this reaction".into(),
        })
    }

    /// Sends `payload` on output `name`, stamped with this reaction's time.
    pub fn send<P: Payload>(&mut self, name: &str, payload: &P) -> Result<(), OperatorError> {
        self.poke();
        let out_err = |reason: String| OperatorError::Output {
            output: name.to_owned(),
            reason,
        };
        let index = self
            .r
            .outputs
            .iter()
            .position(|p| p.name == name)
            .ok_or_else(|| out_err("the operator has no such output".into()))?;
        let port = &self.r.outputs[index];
        if port.type_name != P::TYPE_NAME {
            return Err(out_err(format!(
                "declared as `{}`, sent a `{}`",
                port.type_name,
                P::TYPE_NAME
            )));
        }
        let encoded = dallebot_shm::encode(payload).map_err(|e| out_err(e.to_string()))?;
        let streamed = port.streamed;
        match self.r.deliver.as_mut().filter(|_| streamed) {
            Some(deliver) => {
                deliver(index, encoded).map_err(|()| out_err("it could not be delivered".into()))
            }
            None => {
                self.r.sent.push((index, encoded));
                Ok(())
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    fn reaction<'a>(
        sent: &'a mut Vec<(usize, EncodedPayload)>,
        params: &'a Params,
        inputs: &'a [InputSlot<'a>],
        outputs: &'a [PortSpec],
        time: Time,
    ) -> Reaction<'a> {
        Reaction {
            node_id: "n",
            time,
            seed: 1,
            index: 0,
            params,
            inputs,
            outputs,
            sent,
            deliver: None,
            hook: None,
            pulse: None,
            confirmed: false,
        }
    }

    #[test]
    fn rng_depends_on_time_not_on_call_site() {
        let params = Params::default();
        let draw = |time| {
            let mut sent = Vec::new();
            let mut ctx = Context::new(reaction(&mut sent, &params, &[], &[], time));
            ctx.rng().random::<u64>()
        };
        assert_eq!(draw(Time::at(5)), draw(Time::at(5)));
        assert_ne!(draw(Time::at(5)), draw(Time::at(6)));
        assert_ne!(draw(Time::at(5)), draw(Time::at(5).next_iteration()));
    }

    #[test]
    fn send_checks_output_name_and_type() {
        let params = Params::default();
        let outputs = [PortSpec::of::<f64>("y")];
        let mut sent = Vec::new();
        let mut ctx = Context::new(reaction(&mut sent, &params, &[], &outputs, Time::ZERO));
        ctx.send("y", &1.0f64).unwrap();
        assert!(matches!(
            ctx.send("y", &1u64),
            Err(OperatorError::Output { .. })
        ));
        assert!(ctx.send("z", &1.0f64).is_err());
        assert_eq!(sent.len(), 1);
    }

    #[test]
    fn inputs_decode_typed() {
        let env = Envelope::new("a/x", 0, Time::ZERO, dallebot_shm::encode(&3u64).unwrap());
        let inputs = [
            InputSlot {
                name: "x",
                message: Some(&env),
            },
            InputSlot {
                name: "y",
                message: None,
            },
        ];
        let params = Params::default();
        let mut sent = Vec::new();
        let mut ctx = Context::new(reaction(&mut sent, &params, &inputs, &[], Time::ZERO));
        assert_eq!(ctx.require::<u64>("x").unwrap(), 3);
        assert_eq!(ctx.input::<u64>("y").unwrap(), None);
        assert!(ctx.input::<f64>("x").is_err());
        assert!(ctx.input::<u64>("nope").is_err());
        assert!(ctx.has("x") && !ctx.has("y"));
    }

    #[test]
    fn params_parse_by_kind() {
        assert_eq!(ParamKind::Float.parse("2"), Ok(ParamValue::Float(2.0)));
        assert!(ParamKind::Float.parse("nan").is_err());
        assert!(ParamKind::Int.parse("2.5").is_err());
        assert_eq!(ParamKind::Bool.parse("true"), Ok(ParamValue::Bool(true)));
        let p = Params(BTreeMap::from([("k".into(), ParamValue::Int(3))]));
        assert_eq!(p.f64("k").unwrap(), 3.0);
        assert!(p.bool("k").is_err());
        assert!(p.i64("missing").is_err());
    }
}
