//! The arm: the plan executed by the realtime bridge on the simulated Panda, and in an
//! auto-regressive run the table's next view as the simulated world looks after the step.

use super::{failed, param, param_err, param_from};
use crate::autoregress::{Moved, Slip, moved_scene};
use crate::messages::{
    CameraInfo, Executed, Layout, Placement, Planned, View, World, depth_png, png,
};
use dallebot_bridge::config::Config;
use dallebot_bridge::execute::execute;
use dallebot_bridge::sim::SimPanda;
use dallebot_node::{
    Context, Operator, OperatorError, OperatorSpec, ParamKind, PortSpec, Registry,
};
use dallebot_types::Plan;

struct ArmNode {
    config: Config,
    slip: Slip,
}

impl Operator for ArmNode {
    fn react(&mut self, ctx: &mut Context<'_>) -> Result<(), OperatorError> {
        let Planned(plan) = ctx.require::<Planned>("plan")?;
        let layout: Layout = ctx.require("layout")?;
        let mut arm = SimPanda::new(self.config.home, SimPanda::objects_of(&plan));
        arm.record_trace();
        let mut outcome = execute(plan.clone(), &self.config, &mut arm);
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
        let completed = outcome.abort.is_none();
        let executed = Executed {
            backend: "sim".into(),
            outcome,
            series: dallebot_bridge::plots::series(&trace, 20),
            objects: arm.objects,
            limit_fraction: self.config.limit_fraction,
        };
        ctx.send("executed", &executed)?;
        // The auto-regressive loop: the table as the step left it is the next step's view.
        if layout.remaining.is_empty() {
            return Ok(());
        }
        if !completed {
            return Err(failed(format!(
                "the auto-regressive run stops: its step was not completed, and {} object(s) are not placed; the report shows the step",
                layout.remaining.len()
            )));
        }
        let info: CameraInfo = ctx.require("info")?;
        let view = self.next_view(ctx, &plan, &layout, &info, &executed)?;
        ctx.send("view", &view)
    }
}

impl ArmNode {
    /// The simulated world after `executed`: its scene with the moved objects where the
    /// simulated arm left them (and slipped), drawn again; the placements so far in it.
    fn next_view(
        &self,
        ctx: &mut Context<'_>,
        plan: &Plan,
        layout: &Layout,
        info: &CameraInfo,
        executed: &Executed,
    ) -> Result<View, OperatorError> {
        let Some(world) = &info.world else {
            return Err(failed(
                "the auto-regressive variant needs the table's next view after each step, which the simulated arm draws only for a synthetic scene; with image files use another `layout.mode`",
            ));
        };
        let moves: Vec<Moved> = executed
            .objects
            .iter()
            .filter_map(|o| {
                let step = plan.steps.iter().find(|s| s.object == o.id)?;
                let object = plan.objects.iter().find(|p| p.id == o.id)?;
                Some(Moved {
                    noun: object.label.clone(),
                    centroid: (object.initial_px.x, object.initial_px.y),
                    pick: step.pick,
                    ended: o.pose,
                })
            })
            .collect();
        // The object of this step is placed, moved or not (its goal may be where it lay).
        let mut placed = info.placed.clone();
        let object = layout
            .placing
            .and_then(|k| plan.objects.iter().find(|p| p.id == k))
            .ok_or_else(|| failed("an auto-regressive step without an object to place"))?;
        placed.push(Placement {
            noun: object.label.clone(),
            x: object.goal_px.x,
            y: object.goal_px.y,
        });
        let scene = moved_scene(
            &world.scene(),
            &info.truth,
            &info.camera_to_base,
            &moves,
            self.slip,
            ctx.rng(),
        );
        let drawn = dallebot_scene::render(&scene);
        Ok(View {
            rgb: png(&drawn.rgb),
            depth: depth_png(&drawn.depth),
            info: CameraInfo {
                truth: drawn.truth,
                world: Some(World {
                    poses: scene.objects.iter().map(|o| o.pose).collect(),
                    ..world.clone()
                }),
                placed,
                ..info.clone()
            },
        })
    }
}

pub(super) fn register(r: &mut Registry) {
    use ParamKind::*;
    r.register(OperatorSpec {
        name: "bridge",
        summary: "the realtime arm bridge: validates the plan and executes it on the simulated Panda",
        inputs: vec![
            PortSpec::of::<Planned>("plan"),
            PortSpec::of::<Layout>("layout"),
            PortSpec::of::<CameraInfo>("info"),
        ],
        outputs: vec![PortSpec::of::<Executed>("executed"), PortSpec::of::<View>("view")],
        params: vec![
            param("backend", Text, Some("sim"), "`sim`: the simulated Panda (a real Panda runs through `dallebot-bridge`)"),
            param("config", Text, Some(""), "bridge settings file (JSON, the README's bridge settings); empty for the defaults"),
            param_from("limit_fraction", Float, Config::default().limit_fraction, "share of the Panda's Cartesian limits plans run at (overrides the settings file's)").within(0.01, 1.0),
            param("slip", Float, Some("0.004"), "sim, auto-regressive: how far a released object may slide in the next view, metres").within(0.0, 0.1),
            param("slip_angle", Float, Some("2"), "sim, auto-regressive: how far a released object may turn in the next view, degrees").within(0.0, 45.0),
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
            let slip = Slip {
                distance: p.f64("slip")?,
                angle: p.f64("slip_angle")?.to_radians(),
            };
            Ok(Box::new(ArmNode { config, slip }))
        },
    });
}
