//! Small operators for the example graph (`examples/basics.yaml`) and for trying the runtime:
//! a tick counter, a constant, arithmetic, a fan-in, Newton's square root as a feedback loop,
//! and a sink. They are deliberately tiny so that the runtime's behaviour is what a test sees.

use dallebot_node::{
    Context, Operator, OperatorError, OperatorSpec, ParamKind, ParamSpec, Params, PortSpec,
    Registry,
};
use serde::{Deserialize, Serialize};

/// A square-root estimate going round the Newton loop.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Estimate {
    /// The number whose root is sought.
    pub value: f64,
    pub guess: f64,
}

dallebot_shm::bincode_payload!(Estimate => "example/estimate");

pub fn register(r: &mut Registry) {
    sources(r);
    arithmetic(r);
    feedback(r);
    checks_and_sinks(r);
}

fn sources(r: &mut Registry) {
    r.register(OperatorSpec {
        name: "counter",
        summary: "source: emits the tick number 0, 1, 2, ..",
        inputs: vec![],
        outputs: vec![PortSpec::of::<u64>("n")],
        params: vec![],
        build: |_| Ok(Box::new(Counter(0))),
    })
    .register(OperatorSpec {
        name: "constant",
        summary: "source: emits the parameter `value`",
        inputs: vec![],
        outputs: vec![PortSpec::of::<f64>("value")],
        params: vec![ParamSpec {
            name: "value",
            kind: ParamKind::Float,
            default: None,
            doc: "the number to emit",
            bounds: None,
        }],
        build: |p| Ok(Box::new(Constant(p.f64("value")?))),
    });
}

fn arithmetic(r: &mut Registry) {
    r.register(OperatorSpec {
        name: "square",
        summary: "n -> n * n",
        inputs: vec![PortSpec::of::<u64>("n")],
        outputs: vec![PortSpec::of::<f64>("squared")],
        params: vec![],
        build: |_| Ok(Box::new(Square)),
    })
    .register(OperatorSpec {
        name: "scale",
        summary: "n -> n * gain + offset (gain usually latched)",
        inputs: vec![PortSpec::of::<u64>("n"), PortSpec::of::<f64>("gain")],
        outputs: vec![PortSpec::of::<f64>("scaled")],
        params: vec![ParamSpec {
            name: "offset",
            kind: ParamKind::Float,
            default: Some("0".into()),
            doc: "added after scaling",
            bounds: None,
        }],
        build: |p| {
            Ok(Box::new(Scale {
                offset: p.f64("offset")?,
            }))
        },
    })
    .register(OperatorSpec {
        name: "sum",
        summary: "a + b (join the inputs with trigger `all`)",
        inputs: vec![PortSpec::of::<f64>("a"), PortSpec::of::<f64>("b")],
        outputs: vec![PortSpec::of::<f64>("total")],
        params: vec![],
        build: |_| Ok(Box::new(Sum)),
    });
}

/// Newton's square root as a feedback loop: `converged` sends unfinished estimates back.
fn feedback(r: &mut Registry) {
    r.register(OperatorSpec {
        name: "newton",
        summary: "starts a square-root estimate for `value`, refines each `retry` once",
        inputs: vec![
            PortSpec::of::<f64>("value"),
            PortSpec::of::<Estimate>("retry"),
        ],
        outputs: vec![PortSpec::of::<Estimate>("estimate")],
        params: vec![],
        build: |_| Ok(Box::new(Newton)),
    })
    .register(OperatorSpec {
        name: "converged",
        summary: "passes a converged estimate on as `root`, sends the others back as `retry`",
        inputs: vec![PortSpec::of::<Estimate>("estimate")],
        outputs: vec![
            PortSpec::of::<Estimate>("retry"),
            PortSpec::of::<f64>("root"),
        ],
        params: vec![ParamSpec {
            name: "tolerance",
            kind: ParamKind::Float,
            default: Some("1e-9".into()),
            doc: "relative error |guess^2 - value| / value at which the estimate is final",
            bounds: Some((1e-15, 1.0)),
        }],
        build: |p| {
            let tolerance = p.f64("tolerance")?;
            if tolerance <= 0.0 {
                return Err(param_err("tolerance", "must be above zero"));
            }
            Ok(Box::new(Converged { tolerance }))
        },
    });
}

fn checks_and_sinks(r: &mut Registry) {
    r.register(OperatorSpec {
        name: "in_order",
        summary: "checks that tick numbers arrive one after another; optionally slow",
        inputs: vec![PortSpec::of::<u64>("n")],
        outputs: vec![PortSpec::of::<u64>("count")],
        params: vec![ParamSpec {
            name: "pause_us",
            kind: ParamKind::Int,
            default: Some("0".into()),
            doc: "microseconds to spend on each message (a slow consumer)",
            bounds: Some((0.0, 1e6)),
        }],
        build: |p| {
            let pause = u64::try_from(p.i64("pause_us")?)
                .map_err(|_| param_err("pause_us", "must not be negative"))?;
            Ok(Box::new(InOrder {
                next: 0,
                pause: std::time::Duration::from_micros(pause),
            }))
        },
    })
    .register(OperatorSpec {
        name: "log",
        summary: "sink: prints every value with its logical time",
        inputs: vec![PortSpec::of::<f64>("value")],
        outputs: vec![],
        params: vec![ParamSpec {
            name: "quiet",
            kind: ParamKind::Bool,
            default: Some("false".into()),
            doc: "print nothing",
            bounds: None,
        }],
        build: |p: &Params| {
            Ok(Box::new(Log {
                quiet: p.bool("quiet")?,
            }))
        },
    });
}

fn param_err(param: &str, reason: &str) -> OperatorError {
    OperatorError::Param {
        param: param.into(),
        reason: reason.into(),
    }
}

struct Counter(u64);
impl Operator for Counter {
    fn react(&mut self, ctx: &mut Context<'_>) -> Result<(), OperatorError> {
        ctx.send("n", &self.0)?;
        self.0 += 1;
        Ok(())
    }
}

struct Constant(f64);
impl Operator for Constant {
    fn react(&mut self, ctx: &mut Context<'_>) -> Result<(), OperatorError> {
        ctx.send("value", &self.0)
    }
}

struct Square;
impl Operator for Square {
    fn react(&mut self, ctx: &mut Context<'_>) -> Result<(), OperatorError> {
        let n = ctx.require::<u64>("n")? as f64;
        ctx.send("squared", &(n * n))
    }
}

struct Scale {
    offset: f64,
}
impl Operator for Scale {
    fn react(&mut self, ctx: &mut Context<'_>) -> Result<(), OperatorError> {
        let n = ctx.require::<u64>("n")? as f64;
        let gain = ctx.input::<f64>("gain")?.unwrap_or(1.0);
        ctx.send("scaled", &(n * gain + self.offset))
    }
}

struct Sum;
impl Operator for Sum {
    fn react(&mut self, ctx: &mut Context<'_>) -> Result<(), OperatorError> {
        let total = ctx.require::<f64>("a")? + ctx.require::<f64>("b")?;
        ctx.send("total", &total)
    }
}

struct Newton;
impl Operator for Newton {
    fn react(&mut self, ctx: &mut Context<'_>) -> Result<(), OperatorError> {
        let next = if let Some(value) = ctx.input::<f64>("value")? {
            if value < 0.0 {
                return Err(OperatorError::Input {
                    input: "value".into(),
                    reason: format!("{value} has no real square root"),
                });
            }
            Estimate {
                value,
                guess: value.max(1.0),
            }
        } else {
            let e = ctx.require::<Estimate>("retry")?;
            Estimate {
                value: e.value,
                guess: 0.5 * (e.guess + e.value / e.guess),
            }
        };
        ctx.send("estimate", &next)
    }
}

struct Converged {
    tolerance: f64,
}
impl Operator for Converged {
    fn react(&mut self, ctx: &mut Context<'_>) -> Result<(), OperatorError> {
        let e = ctx.require::<Estimate>("estimate")?;
        let error = (e.guess * e.guess - e.value).abs() / e.value.max(f64::MIN_POSITIVE);
        if error <= self.tolerance {
            ctx.send("root", &e.guess)
        } else {
            ctx.send("retry", &e)
        }
    }
}

struct InOrder {
    next: u64,
    pause: std::time::Duration,
}
impl Operator for InOrder {
    fn react(&mut self, ctx: &mut Context<'_>) -> Result<(), OperatorError> {
        let n = ctx.require::<u64>("n")?;
        if n != self.next {
            return Err(OperatorError::Input {
                input: "n".into(),
                reason: format!("expected tick {}, got {n}", self.next),
            });
        }
        // Deliberately slow, to exercise backpressure; sleeping does not change outputs.
        std::thread::sleep(self.pause);
        self.next += 1;
        ctx.send("count", &self.next)
    }
}

struct Log {
    quiet: bool,
}
impl Operator for Log {
    fn react(&mut self, ctx: &mut Context<'_>) -> Result<(), OperatorError> {
        let value = ctx.require::<f64>("value")?;
        if !self.quiet {
            println!("{} {} = {value}", ctx.time(), ctx.node_id());
        }
        Ok(())
    }
}
