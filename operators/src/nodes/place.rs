//! From the chosen goal to a plan: pose per object, layout, projection to the robot, pick-and-place order [III-E].

use super::{failed, param, param_err, param_from};
use crate::autoregress;
use crate::layout::{self, Footprint};
use crate::messages::{
    CameraInfo, Described, Layout, Planned, Projected, Selected, Transforms, frame_depth,
    frame_rgb, from_png,
};
use crate::plan;
use crate::pose;
use crate::project::{self, Projector};
use crate::variant::Variant;
use dallebot_node::{
    Context, Operator, OperatorError, OperatorSpec, ParamKind, PortSpec, Registry,
};
use dallebot_shm::frame::Frame;
use dallebot_types::{PixelPoint, Plan, PlanObject, PlanStep, Pose3, wrap_angle};

struct PoseNode {
    params: pose::Params,
    judge: Option<std::sync::Arc<dyn pose::FlipJudge>>,
}

impl Operator for PoseNode {
    fn react(&mut self, ctx: &mut Context<'_>) -> Result<(), OperatorError> {
        let rgb = frame_rgb(&ctx.require::<Frame>("rgb")?).map_err(failed)?;
        let d: Described = ctx.require("described")?;
        let s: Selected = ctx.require("selected")?;
        let goal = from_png(s.goal()).map_err(failed)?;
        // The objects' poses over the cores, put together in object order.
        let judge = self.judge.as_deref();
        let n = d.objects.len().min(s.matches.len());
        let transforms = dallebot_scene::par::map(n as u32, |k| {
            let k = k as usize;
            s.matches[k].map(|j| {
                let twin = &s.goal_objects[j].mask;
                pose::estimate_judged(&rgb, &d.objects[k].mask, &goal, twin, &self.params, judge)
            })
        });
        ctx.send("transforms", &Transforms { transforms })
    }
}

/// The indices of the objects that are not supports (stationary objects others may be put
/// on).
fn not_supports(d: &Described) -> Vec<usize> {
    (0..d.objects.len())
        .filter(|&k| d.objects[k].movable)
        .collect()
}

/// Where objects may go: the table's box, a margin in from its edges (pixels).
fn table_bounds(d: &Described) -> layout::Bounds {
    let (x0, y0, x1, y1) = d.table.bbox();
    let m = 8.0;
    (x0 as f64 + m, y0 as f64 + m, x1 as f64 - m, y1 as f64 - m)
}

/// The items of `v` at `keep`.
fn pick<T: Copy>(v: &[T], keep: &[usize]) -> Vec<T> {
    keep.iter().map(|&k| v[k]).collect()
}

struct LayoutNode {
    variant: Variant,
    gap: f64,
}

impl Operator for LayoutNode {
    fn react(&mut self, ctx: &mut Context<'_>) -> Result<(), OperatorError> {
        let d: Described = ctx.require("described")?;
        let t: Transforms = ctx.require("transforms")?;
        let initial: Vec<Footprint> = d.objects.iter().map(|o| Footprint::of(&o.mask)).collect();
        let n = d.objects.len();
        let matched: Vec<bool> = t.transforms.iter().map(Option::is_some).collect();
        // The auto-regressive variant moves one object per step; the rest wait their turn.
        let next = (self.variant == Variant::Ar)
            .then(|| autoregress::next_object(&d.objects, &matched))
            .flatten();
        let remaining: Vec<usize> = match self.variant {
            Variant::Ar => (0..n)
                .filter(|&k| d.objects[k].movable && !d.objects[k].placed && Some(k) != next)
                .collect(),
            _ => Vec::new(),
        };
        let fixed: Vec<bool> = (0..n)
            .map(|k| match self.variant {
                Variant::Ar => Some(k) != next,
                // Without filtering an object without a twin moves too, to a random place.
                Variant::Nf => d.objects[k].kept(),
                _ => d.objects[k].kept() || !matched[k],
            })
            .collect();
        // What stays keeps its footprint, even where its twin in the image is a pixel off.
        let goals: Vec<Footprint> = initial
            .iter()
            .zip(&t.transforms)
            .zip(&fixed)
            .map(|((f, t), &fixed)| match t.filter(|_| !fixed) {
                Some(t) => f.moved(&t),
                None => *f,
            })
            .collect();
        let scales: Vec<f64> = t
            .transforms
            .iter()
            .map(|t| t.map_or(1.0, |t| t.scale))
            .collect();
        // Stationary objects are supports: others may be put on them (fruit in the basket),
        // so they take no part in collisions; unmatched objects stay and are obstacles.
        let keep = not_supports(&d);
        let unmatched: Vec<bool> = (0..n).map(|k| !fixed[k] && !matched[k]).collect();
        let placed: Vec<bool> = d.objects.iter().map(|o| o.placed).collect();
        let goal_k = self
            .goals(
                ctx,
                [&initial, &goals].map(|v| pick(v, &keep)),
                &pick(&scales, &keep),
                [&fixed, &unmatched, &placed].map(|v| pick(v, &keep)),
                table_bounds(&d),
            )
            .map_err(failed)?;
        let mut goal = initial.clone();
        for (g, &k) in goal_k.into_iter().zip(&keep) {
            goal[k] = g;
        }
        ctx.send(
            "layout",
            &Layout {
                mode: self.variant.name().to_owned(),
                initial,
                goal,
                fixed,
                placing: next,
                remaining,
            },
        )
    }
}

impl LayoutNode {
    /// The variant's goal footprints of the objects that take part in collisions.
    fn goals(
        &self,
        ctx: &mut Context<'_>,
        [initial, goals]: [Vec<Footprint>; 2],
        scales: &[f64],
        [fixed, unmatched, placed]: [Vec<bool>; 3],
        bounds: layout::Bounds,
    ) -> Result<Vec<Footprint>, layout::LayoutError> {
        let gap = self.gap;
        match self.variant {
            Variant::DallEBot => layout::correct_size_mismatch(&goals, scales, &fixed, gap, bounds),
            Variant::Nf => {
                layout::no_filtering(&goals, scales, &fixed, &unmatched, gap, bounds, ctx.rng())
            }
            // No size-mismatch correction, collisions still pushed apart; an object the
            // image had no twin for goes to a random free place, as Rand-No-Coll puts all.
            Variant::Ar if !unmatched.contains(&true) => {
                let ones = vec![1.0; goals.len()];
                layout::correct_size_mismatch(&goals, &ones, &fixed, gap, bounds)
            }
            Variant::Ar | Variant::RandNoColl => {
                layout::random_no_collision(&initial, &fixed, gap, bounds, ctx.rng())
            }
            // With objects kept where they are, the paper's baseline for completing a
            // partial arrangement (IV-C).
            Variant::Geometric if placed.contains(&true) => {
                layout::geometric_completion(&initial, &placed, gap, bounds)
            }
            Variant::Geometric => layout::geometric(&initial, &fixed, gap, bounds),
        }
    }
}

fn projector(info: &CameraInfo, depth: &project::Depth) -> Result<Projector, OperatorError> {
    let plane = project::fit_table_plane(depth, &info.intrinsics, 0.004).map_err(failed)?;
    Ok(Projector {
        intrinsics: info.intrinsics,
        plane,
        camera_to_base: info.camera_to_base,
        assumed: info.assumed,
    })
}

struct ProjectNode;

impl Operator for ProjectNode {
    fn react(&mut self, ctx: &mut Context<'_>) -> Result<(), OperatorError> {
        let depth = frame_depth(&ctx.require::<Frame>("depth")?).map_err(failed)?;
        let info: CameraInfo = ctx.require("info")?;
        let d: Described = ctx.require("described")?;
        let l: Layout = ctx.require("layout")?;
        let proj = projector(&info, &depth)?;
        let mut out = Projected {
            initial: Vec::new(),
            goal: Vec::new(),
            grasp_px: Vec::new(),
            grasp_height: Vec::new(),
            projector: proj.clone(),
        };
        for (k, o) in d.objects.iter().enumerate() {
            let (i, g) = (l.initial[k], l.goal[k]);
            out.initial
                .push(proj.pose(i.x, i.y, i.angle).map_err(failed)?);
            out.goal.push(proj.pose(g.x, g.y, g.angle).map_err(failed)?);
            let ((gu, gv), _) = plan::grasp_point(&o.mask);
            out.grasp_px.push((gu, gv));
            out.grasp_height
                .push(proj.height_at(&depth, gu as u32, gv as u32).unwrap_or(0.0));
        }
        ctx.send("projected", &out)
    }
}

struct PlanNode {
    gap: f64,
}

impl Operator for PlanNode {
    fn react(&mut self, ctx: &mut Context<'_>) -> Result<(), OperatorError> {
        let d: Described = ctx.require("described")?;
        let s: Selected = ctx.require("selected")?;
        let l: Layout = ctx.require("layout")?;
        let p: Projected = ctx.require("projected")?;
        let bounds = table_bounds(&d);
        // Supports neither move nor block (see layout).
        let keep = not_supports(&d);
        let mut moves = plan::order(
            &pick(&l.initial, &keep),
            &pick(&l.goal, &keep),
            &pick(&l.fixed, &keep),
            self.gap,
            bounds,
        )
        .map_err(|e| match e {
            plan::PlanError::NoFreePlace { objects } => {
                let names: Vec<String> = objects
                    .iter()
                    .map(|&k| format!("{} (object {})", d.objects[keep[k]].noun, keep[k]))
                    .collect();
                failed(format!(
                    "the {} stand on each other's goals and the table has no free place to set one aside meanwhile: make room on the table, or plan for another goal",
                    names.join(" and the ")
                ))
            }
        })?;
        for m in &mut moves {
            m.object = keep[m.object];
        }
        let steps = moves
            .iter()
            .map(|m| {
                Ok(PlanStep {
                    object: m.object,
                    pick: suction_point(&p, &l, &m.from, m.object)?,
                    place: suction_point(&p, &l, &m.to, m.object)?,
                    intermediate: m.intermediate,
                })
            })
            .collect::<Result<Vec<_>, OperatorError>>()?;
        ctx.send(
            "plan",
            &Planned(Plan {
                objects: plan_objects(&d, &s, &l, &p),
                steps,
                assumed_camera: p.projector.assumed,
            }),
        )
    }
}

/// Every object of the plan: where it is and goes in the image and in the base frame, and
/// how similar its generated twin was.
fn plan_objects(d: &Described, s: &Selected, l: &Layout, p: &Projected) -> Vec<PlanObject> {
    let verdict = &s.verdicts[s.chosen];
    d.objects
        .iter()
        .enumerate()
        .map(|(k, o)| {
            let (i, g) = (l.initial[k], l.goal[k]);
            PlanObject {
                id: k,
                label: o.noun.clone(),
                movable: o.movable,
                initial_px: PixelPoint { x: i.x, y: i.y },
                goal_px: PixelPoint { x: g.x, y: g.y },
                rotation: wrap_angle(g.angle - i.angle),
                similarity: s.matches[k].map_or(0.0, |j| verdict.similarity[k][j]),
                initial_world: p.initial[k],
                goal_world: p.goal[k],
            }
        })
        .collect()
}

/// The suction point of object `k` at footprint `f`, in the base frame: the grasp point
/// moves with the object (its offset from the centroid rotates with it).
fn suction_point(
    p: &Projected,
    l: &Layout,
    f: &Footprint,
    k: usize,
) -> Result<Pose3, OperatorError> {
    let (gu, gv) = p.grasp_px[k];
    let i = l.initial[k];
    let (dx, dy) = (gu - i.x, -(gv - i.y));
    let (sn, cs) = (f.angle - i.angle).sin_cos();
    let (u, v) = (f.x + cs * dx - sn * dy, f.y - (sn * dx + cs * dy));
    let w = p.projector.pose(u, v, f.angle).map_err(failed)?;
    let table = p.projector.to_base(u, v).map_err(failed)?;
    Ok(Pose3 {
        x: w.x,
        y: w.y,
        z: table.z + p.grasp_height[k],
        yaw: w.yaw,
    })
}

pub(super) fn register(r: &mut Registry) {
    use ParamKind::*;
    r
    .register(OperatorSpec {
        name: "pose",
        summary: "per object: rescale, multi-start ICP, feature-map or photometric choice among symmetric fits",
        inputs: vec![PortSpec::of::<Selected>("selected"), PortSpec::of::<Frame>("rgb"), PortSpec::of::<Described>("described")],
        outputs: vec![PortSpec::of::<Transforms>("transforms")],
        params: vec![
            param_from("starts", Int, pose::Params::default().starts, "ICP starting angles spread over the full turn").within(1.0, 360.0),
            param_from("trim", Float, pose::Params::default().trim, "share of ICP correspondences kept (the rest are outliers)").within(0.05, 1.0),
            param("flips", Text, Some("photometric"), "what tells near-equal fits (a knife either way round) apart: `photometric` or `features` (MobileNetV2's feature maps of the crops' edges; needs ONNX Runtime)"),
            param("models", Text, Some(""), "models folder for `features` (empty: DALLEBOT_MODELS or the shipped one)"),
        ],
        build: |p| {
            let trim = p.f64("trim")?;
            if !(0.1..=1.0).contains(&trim) {
                return Err(param_err("trim", "must be between 0.1 and 1"));
            }
            let judge = super::flip_judge_for(p.text("flips")?, p.text("models")?)
                .map_err(|e| param_err("flips", e))?;
            Ok(Box::new(PoseNode {
                params: pose::Params {
                    starts: p.i64("starts")?.clamp(1, 64) as usize,
                    trim,
                    ..pose::Params::default()
                },
                judge,
            }))
        },
    })
    .register(OperatorSpec {
        name: "layout",
        summary: "goal footprints: size-mismatch spacing without collisions, or a baseline",
        inputs: vec![PortSpec::of::<Transforms>("transforms"), PortSpec::of::<Described>("described")],
        outputs: vec![PortSpec::of::<Layout>("layout")],
        params: vec![
            param("mode", Text, Some("dall-e-bot"), "the method (paper IV-B): dall-e-bot, nf (no filtering), ar (auto-regressive: one object per generated image, closed loop), rand-no-coll or geometric; `select` and `arm` follow it"),
            param("gap", Float, Some("4"), "least distance between objects, pixels").within(0.0, 256.0),
        ],
        build: |p| {
            let variant = p.text("mode")?.parse().map_err(|e| param_err("mode", e))?;
            Ok(Box::new(LayoutNode { variant, gap: p.f64("gap")? }))
        },
    })
    .register(OperatorSpec {
        name: "project",
        summary: "pixels to the robot base frame through the table plane fitted to depth",
        inputs: vec![
            PortSpec::of::<Layout>("layout"),
            PortSpec::of::<Frame>("depth"),
            PortSpec::of::<CameraInfo>("info"),
            PortSpec::of::<Described>("described"),
        ],
        outputs: vec![PortSpec::of::<Projected>("projected")],
        params: vec![],
        build: |_| Ok(Box::new(ProjectNode)),
    })
    .register(OperatorSpec {
        name: "plan",
        summary: "orders the pick-and-place steps (blockers set aside first), grasp points inside masks",
        inputs: vec![
            PortSpec::of::<Projected>("projected"),
            PortSpec::of::<Layout>("layout"),
            PortSpec::of::<Described>("described"),
            PortSpec::of::<Selected>("selected"),
        ],
        outputs: vec![PortSpec::of::<Planned>("plan")],
        params: vec![param("gap", Float, Some("4"), "least distance between objects, pixels").within(0.0, 256.0)],
        build: |p| Ok(Box::new(PlanNode { gap: p.f64("gap")? })),
    });
}
