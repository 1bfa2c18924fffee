//! The arm: the plan executed by the realtime bridge on the simulated Panda.

use super::{param, param_err, param_from};
use crate::messages::{Executed, Planned};
use dallebot_bridge::config::Config;
use dallebot_bridge::execute::execute;
use dallebot_bridge::sim::SimPanda;
use dallebot_node::{
    Context, Operator, OperatorError, OperatorSpec, ParamKind, PortSpec, Registry,
};

struct ArmNode {
    config: Config,
}

impl Operator for ArmNode {
    fn react(&mut self, ctx: &mut Context<'_>) -> Result<(), OperatorError> {
        let Planned(plan) = ctx.require::<Planned>("plan")?;
        let mut arm = SimPanda::new(self.config.home, SimPanda::objects_of(&plan));
        arm.record_trace();
        let mut outcome = execute(plan, &self.config, &mut arm);
        // Timing goes to the terminal, not into the message (it differs between runs).
        eprintln!(
            "{}: {}/{} steps on the simulated Panda in {:.1} s of motion; {}",
            ctx.node_id(),
            outcome.steps_done,
            outcome.steps,
            outcome.duration,
            outcome.stats
        );
        outcome.stats = Default::default();
        let trace = arm.trace.take().unwrap_or_default();
        ctx.send(
            "executed",
            &Executed {
                backend: "sim".into(),
                outcome,
                series: dallebot_bridge::plots::series(&trace, 20),
                objects: arm.objects,
                limit_fraction: self.config.limit_fraction,
            },
        )
    }
}

pub(super) fn register(r: &mut Registry) {
    use ParamKind::*;
    r.register(OperatorSpec {
        name: "bridge",
        summary: "the realtime arm bridge: validates the plan and executes it on the simulated Panda",
        inputs: vec![PortSpec::of::<Planned>("plan")],
        outputs: vec![PortSpec::of::<Executed>("executed")],
        params: vec![
            param("backend", Text, Some("sim"), "`sim`: the simulated Panda (a real Panda runs through `dallebot-bridge`)"),
            param("config", Text, Some(""), "bridge settings file (JSON, the README's bridge settings); empty for the defaults"),
            param_from("limit_fraction", Float, Config::default().limit_fraction, "share of the Panda's Cartesian limits plans run at (overrides the settings file's)").within(0.01, 1.0),
        ],
        build: |p| {
            let backend = p.text("backend")?;
            if backend != "sim" {
                return Err(param_err("backend", format!("`{backend}` is not a backend of this node; use `sim` (a real Panda runs through `dallebot-bridge`)")));
            }
            let path = p.text("config")?;
            let mut config = if path.is_empty() {
                Config::default()
            } else {
                let text = std::fs::read_to_string(path)
                    .map_err(|e| param_err("config", format!("cannot read `{path}`: {e}")))?;
                serde_json::from_str(&text).map_err(|e| param_err("config", format!("`{path}`: {e}")))?
            };
            config.limit_fraction = p.f64("limit_fraction")?;
            config.check().map_err(|e| param_err("config", e.to_string()))?;
            Ok(Box::new(ArmNode { config }))
        },
    });
}
