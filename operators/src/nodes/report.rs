//! The sink: writes plan.json and the HTML report.

use super::{failed, param};
use crate::messages::{
    CameraInfo, Described, Executed, Layout, Planned, Projected, Prompted, Selected, Transforms,
    frame_rgb, png,
};
use crate::report::Step;
use crate::variant::Variant;
use dallebot_node::{
    Context, Operator, OperatorError, OperatorSpec, ParamKind, PortSpec, Registry,
};
use dallebot_shm::frame::Frame;
use std::path::Path;

struct ReportNode {
    out: String,
    steps: Vec<Step>,
}

impl Operator for ReportNode {
    fn react(&mut self, ctx: &mut Context<'_>) -> Result<(), OperatorError> {
        let rgb = frame_rgb(&ctx.require::<Frame>("rgb")?).map_err(failed)?;
        let layout: Layout = ctx.require("layout")?;
        let selected: Selected = ctx.require("selected")?;
        let plan = ctx.require::<Planned>("plan")?.0;
        // An auto-regressive run reports after each step; the report shows them all.
        if layout.mode == Variant::Ar.name() {
            self.steps.push(Step {
                initial: png(&rgb),
                goal: selected.goal().to_vec(),
                placed: plan
                    .steps
                    .first()
                    .map_or("nothing".into(), |s| plan.label(s.object).to_owned()),
            });
        }
        let parts = crate::report::Parts {
            initial: rgb,
            info: ctx.require("info")?,
            described: ctx.require("described")?,
            prompted: ctx.require("prompted")?,
            selected,
            transforms: ctx.require("transforms")?,
            layout,
            plan,
            projected: ctx.require("projected")?,
            executed: ctx.require("executed")?,
            steps: self.steps.clone(),
        };
        crate::report::write(Path::new(&self.out), &parts).map_err(failed)?;
        ctx.send("written", &self.out.clone())
    }
}

pub(super) fn register(r: &mut Registry) {
    use ParamKind::*;
    r.register(OperatorSpec {
        name: "report",
        summary: "sink: writes plan.json and a self-contained HTML report",
        inputs: vec![
            PortSpec::of::<Planned>("plan"),
            PortSpec::of::<Frame>("rgb"),
            PortSpec::of::<CameraInfo>("info"),
            PortSpec::of::<Described>("described"),
            PortSpec::of::<Prompted>("prompted"),
            PortSpec::of::<Selected>("selected"),
            PortSpec::of::<Transforms>("transforms"),
            PortSpec::of::<Layout>("layout"),
            PortSpec::of::<Projected>("projected"),
            PortSpec::of::<Executed>("executed"),
        ],
        outputs: vec![PortSpec::of::<String>("written")],
        params: vec![param(
            "out",
            Text,
            Some("out"),
            "folder for plan.json and report.html",
        )],
        build: |p| {
            Ok(Box::new(ReportNode {
                out: p.text("out")?.to_owned(),
                steps: Vec::new(),
            }))
        },
    });
}
