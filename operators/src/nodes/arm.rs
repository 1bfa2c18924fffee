//! The arm: the plan executed by the realtime bridge, on the simulated Panda inside this
//! node or by a `dallebot-bridge` process on this node's machine (the simulated Panda in
//! real time, or a Panda through libfranka) fed by the run's pulse as its heartbeat; what
//! the arm did as streams (events, the commanded trajectory at 100 Hz); and in an
//! auto-regressive run the table's next view as the simulated world looks after the step.

use super::{failed, param, param_err, param_from};
use crate::autoregress::{Moved, Slip, moved_scene};
use crate::messages::{
    ArmEvent, CameraInfo, Executed, Layout, Placement, Planned, Trajectory, View, World, depth_png,
    png,
};
use dallebot_bridge::config::Config;
use dallebot_bridge::execute::{Observed, execute_observed};
use dallebot_bridge::link::{BridgeProcess, Finished, Order};
use dallebot_bridge::sim::SimPanda;
use dallebot_node::{
    Context, Operator, OperatorError, OperatorSpec, ParamKind, PortSpec, Registry,
};
use dallebot_types::Plan;
use std::path::PathBuf;

/// Where the plan is executed.
enum Bridge {
    /// The simulated Panda inside this node, as fast as it computes (the embedded
    /// default, tests).
    InNode,
    /// A `dallebot-bridge serve` process on this machine.
    Process(ProcessBridge),
}

/// How the bridge process is started: its program and its arguments but `--link`.
struct ProcessBridge {
    program: PathBuf,
    args: Vec<String>,
    /// A real robot's: its plans run only when confirmed (`--confirm`, or a yes at the prompt).
    robot: Option<Robot>,
}

/// A real robot.
struct Robot {
    address: String,
}

struct ArmNode {
    config: Config,
    slip: Slip,
    bridge: Bridge,
}

impl Operator for ArmNode {
    fn react(&mut self, ctx: &mut Context<'_>) -> Result<(), OperatorError> {
        let Planned(plan) = ctx.require::<Planned>("plan")?;
        let layout: Layout = ctx.require("layout")?;
        let labels = Labels(&plan);
        let mut stream = Streams::default();
        let finished = match &self.bridge {
            Bridge::InNode => {
                let mut seen = Vec::new();
                let finished = self.in_node(&plan, &mut |o| seen.push(o));
                for o in seen {
                    stream.observed(ctx, o, &labels, false)?;
                }
                finished
            }
            Bridge::Process(bridge) => {
                if let Some(robot) = &bridge.robot {
                    robot.confirm(&plan, ctx.confirmed())?;
                }
                let pulse = ctx.pulse().ok_or_else(|| {
                    failed("a bridge process needs the run's pulse for its heartbeat, and this runtime beats none")
                })?;
                let mut bridge_process =
                    BridgeProcess::spawn(bridge.command()).map_err(|e| failed(e.to_string()))?;
                let order = Order {
                    plan: plan.clone(),
                    config: self.config.clone(),
                };
                let count = || pulse.count();
                let mut sent: Result<(), OperatorError> = Ok(());
                let result = bridge_process.execute(&order, &count, &mut |o| {
                    if sent.is_ok() {
                        sent = stream.observed(ctx, o, &labels, true);
                    }
                });
                sent?;
                result.map_err(|e| failed(e.to_string()))?
            }
        };
        stream.flush(ctx)?;
        let Finished {
            backend,
            mut outcome,
            series,
            objects,
            violations,
            reports_lost,
        } = finished;
        // Timing goes to the terminal, not into the message (it differs between runs).
        eprintln!(
            "{}: {}/{} steps on the {} in {:.1} s of motion; {}",
            ctx.node_id(),
            outcome.steps_done,
            outcome.steps,
            if backend == "franka" {
                "Panda"
            } else {
                "simulated Panda"
            },
            outcome.duration,
            outcome.stats
        );
        if violations > 0 {
            eprintln!(
                "{}: the simulated Panda found {violations} commands beyond its limits",
                ctx.node_id()
            );
        }
        outcome.stats = Default::default();
        let completed = outcome.abort.is_none();
        let executed = Executed {
            backend,
            outcome,
            series,
            objects,
            limit_fraction: self.config.limit_fraction,
        };
        ctx.send("executed", &executed)?;
        if reports_lost > 0 {
            return Err(failed(format!(
                "the bridge could not send {reports_lost} of its reports while the arm moved (this node fell behind): the arm's events and trajectory streams have gaps; the report shows the outcome"
            )));
        }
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

/// The object each step moves, by name.
struct Labels<'a>(&'a Plan);

impl Labels<'_> {
    fn of_step(&self, step: usize) -> String {
        self.0
            .steps
            .get(step)
            .map(|s| self.0.label(s.object).to_string())
            .unwrap_or_default()
    }
}

/// The arm's streams as they are sent: each event at once, the trajectory by the second.
#[derive(Default)]
struct Streams {
    trajectory: Trajectory,
}

impl Streams {
    fn observed(
        &mut self,
        ctx: &mut Context<'_>,
        observed: Observed,
        labels: &Labels<'_>,
        live: bool,
    ) -> Result<(), OperatorError> {
        let step = match &observed {
            Observed::Sample(sample) => {
                self.trajectory.samples.push(*sample);
                if self.trajectory.samples.len() == Trajectory::CHUNK {
                    ctx.send("trajectory", &std::mem::take(&mut self.trajectory))?;
                }
                return Ok(());
            }
            Observed::Event(e) => e.step as usize,
            Observed::Fault { step, .. } | Observed::Recovered { step } => *step,
        };
        let event = ArmEvent {
            step,
            label: labels.of_step(step),
            observed,
        };
        // Live, each event on the terminal names the step: if this process dies, the
        // last lines of its log say where the arm was.
        if live {
            eprintln!("{}: {event}", ctx.node_id());
        }
        ctx.send("events", &event)
    }

    fn flush(&mut self, ctx: &mut Context<'_>) -> Result<(), OperatorError> {
        if self.trajectory.samples.is_empty() {
            return Ok(());
        }
        ctx.send("trajectory", &std::mem::take(&mut self.trajectory))
    }
}

impl Robot {
    /// Passes when the plan may run: confirmed ahead, or a yes from the operator at the
    /// terminal after seeing its steps. Anything else refuses it, before anything moves.
    fn confirm(&self, plan: &Plan, confirmed: bool) -> Result<(), OperatorError> {
        use std::io::{BufRead, IsTerminal, Write};
        if confirmed {
            return Ok(());
        }
        let refused = |why: &str| {
            failed(format!(
                "the plan of {} steps was not executed on the Panda at {}: {why}; nothing moved. Review the plan (`dallebot plan` writes it) and run with --confirm, or run in-process on a terminal to be asked",
                plan.steps.len(),
                self.address
            ))
        };
        if !(std::io::stdin().is_terminal() && std::io::stderr().is_terminal()) {
            return Err(refused(
                "a real robot moves only after an explicit confirmation, and there is no terminal to ask on",
            ));
        }
        let mut err = std::io::stderr().lock();
        let _ = writeln!(err, "\nThe plan for the Panda at {}:", self.address);
        for (k, step) in plan.steps.iter().enumerate() {
            let (a, b) = (step.pick, step.place);
            let _ = writeln!(
                err,
                "  {}. {}{}: from ({:.3}, {:.3}, {:.3}) m to ({:.3}, {:.3}, {:.3}) m, turning {:.1} degrees",
                k + 1,
                plan.label(step.object),
                if step.intermediate {
                    " (out of the way)"
                } else {
                    ""
                },
                a.x,
                a.y,
                a.z,
                b.x,
                b.y,
                b.z,
                (b.yaw - a.yaw).to_degrees()
            );
        }
        let _ = write!(
            err,
            "Execute these {} steps? Type yes to move the arm: ",
            plan.steps.len()
        );
        let _ = err.flush();
        let mut answer = String::new();
        let _ = std::io::stdin().lock().read_line(&mut answer);
        if answer.trim().eq_ignore_ascii_case("yes") {
            Ok(())
        } else {
            Err(refused("the operator did not answer yes"))
        }
    }
}

impl ProcessBridge {
    fn command(&self) -> std::process::Command {
        let mut command = std::process::Command::new(&self.program);
        command.args(&self.args);
        command
    }
}

impl ArmNode {
    /// The plan on the simulated Panda inside this node.
    fn in_node(&self, plan: &Plan, observe: &mut (dyn FnMut(Observed) + Send)) -> Finished {
        let mut arm = SimPanda::new(self.config.home, SimPanda::objects_of(plan));
        arm.record_trace();
        let outcome = execute_observed(plan.clone(), &self.config, &mut arm, observe);
        Finished::simulated("sim", outcome, &mut arm)
    }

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
        summary: "the realtime arm bridge: validates the plan and executes it on the simulated Panda (in this node or a bridge process) or a Panda through libfranka (a bridge process), fed by the run's pulse",
        inputs: vec![
            PortSpec::of::<Planned>("plan"),
            PortSpec::of::<Layout>("layout"),
            PortSpec::of::<CameraInfo>("info"),
        ],
        outputs: vec![
            PortSpec::of::<Executed>("executed"),
            PortSpec::of::<View>("view"),
            PortSpec::of::<ArmEvent>("events").streamed(),
            PortSpec::of::<Trajectory>("trajectory").streamed(),
        ],
        params: vec![
            param("backend", Text, Some("sim"), "`sim`: the simulated Panda; `franka`: a Panda through libfranka (`bridge: process` only)"),
            param("bridge", Text, Some("node"), "`node`: the simulated Panda runs inside this node, as fast as it computes; `process`: a `dallebot-bridge` process on this node's machine executes the plan in real time, with the run's pulse as its heartbeat"),
            param("address", Text, Some(""), "franka: the robot controller's address (the FCI address set in Desk)"),
            param("suction", Text, Some("franka"), "franka: `franka` (the vacuum gripper on the robot) or `serial:<device>` (a valve controller)"),
            param("valve_protocol", Text, Some(""), "franka, `serial:` suction: the valve's line protocol (JSON, the README's)"),
            param("cpu", Int, Some("-1"), "bridge process: pin the control loop to this CPU (-1: no pinning)").within(-1.0, 1023.0),
            param("realtime", Bool, Some("true"), "franka: insist on realtime scheduling (libfranka's kEnforce); false only for trying out, never next to people"),
            param("heartbeat_timeout", Float, Some("0.5"), "bridge process: the arm brakes when the run's pulse has not advanced for this long, seconds").within(0.05, 5.0),
            param("journal", Text, Some(""), "bridge process: append what happens (JSON lines, wall-clock times) to this file on the arm's machine"),
            param("bridge_exe", Text, Some(""), "bridge process: the `dallebot-bridge` program; empty: the one beside this program, else the one on PATH"),
            param("config", Text, Some(""), "bridge settings file (JSON, the README's bridge settings); empty for the defaults"),
            param_from("limit_fraction", Float, Config::default().limit_fraction, "share of the Panda's Cartesian limits plans run at (overrides the settings file's)").within(0.01, 1.0),
            param("slip", Float, Some("0.004"), "sim, auto-regressive: how far a released object may slide in the next view, metres").within(0.0, 0.1),
            param("slip_angle", Float, Some("2"), "sim, auto-regressive: how far a released object may turn in the next view, degrees").within(0.0, 45.0),
        ],
        build: |p| {
            let path = p.text("config")?;
            let mut config = if path.is_empty() {
                Config::default()
            } else {
                let text = std::fs::read_to_string(path)
                    .map_err(|e| param_err("config", format!("cannot read `{path}`: {e}")))?;
                serde_json::from_str(&text).map_err(|e| param_err("config", format!("`{path}`: {e}")))?
            };
            config.limit_fraction = p.f64("limit_fraction")?;
            let backend = p.text("backend")?;
            let bridge = match (p.text("bridge")?, backend) {
                ("node", "sim") => Bridge::InNode,
                ("node", "franka") => {
                    return Err(param_err("bridge", "a real Panda is driven only by a bridge process: set `bridge: process`"));
                }
                ("process", "sim" | "franka") => {
                    config.heartbeat_timeout = p.f64("heartbeat_timeout")?;
                    Bridge::Process(process_bridge(p, backend)?)
                }
                (_, "sim" | "franka") => {
                    return Err(param_err("bridge", format!("`{}` is not a way to run the bridge; use `node` or `process`", p.text("bridge")?)));
                }
                (_, other) => {
                    return Err(param_err("backend", format!("`{other}` is not a backend of this node; use `sim` or `franka`")));
                }
            };
            config.check().map_err(|e| param_err("config", e.to_string()))?;
            let slip = Slip {
                distance: p.f64("slip")?,
                angle: p.f64("slip_angle")?.to_radians(),
            };
            Ok(Box::new(ArmNode { config, slip, bridge }))
        },
    });
    // An arm driven by a bridge process is a source of the world (real time, a real
    // robot): a replay takes what it did from the recording and never drives it again.
    // The simulated Panda inside the node is computation, which a replay checks.
    r.world_source("bridge", |p| p.text("bridge").is_ok_and(|b| b == "process"));
}

/// The bridge process's program and arguments, as the parameters say.
fn process_bridge(
    p: &dallebot_node::Params,
    backend: &str,
) -> Result<ProcessBridge, OperatorError> {
    let mut args = vec!["serve".to_string(), "--backend".into(), backend.into()];
    let mut robot = None;
    if backend == "franka" {
        let address = p.text("address")?;
        robot = Some(Robot {
            address: address.into(),
        });
        if address.is_empty() {
            return Err(param_err(
                "address",
                "the franka backend needs the robot controller's address",
            ));
        }
        args.extend(["--address".into(), address.into()]);
        args.extend(["--suction".into(), p.text("suction")?.into()]);
        let protocol = p.text("valve_protocol")?;
        if !protocol.is_empty() {
            args.extend(["--valve-protocol".into(), protocol.into()]);
        }
        if !p.bool("realtime")? {
            args.push("--no-realtime".into());
        }
    }
    let cpu = p.i64("cpu")?;
    if cpu >= 0 {
        args.extend(["--cpu".into(), cpu.to_string()]);
    }
    let journal = p.text("journal")?;
    if !journal.is_empty() {
        args.extend(["--journal".into(), journal.into()]);
    }
    let exe = p.text("bridge_exe")?;
    let program = if exe.is_empty() {
        std::env::current_exe()
            .ok()
            .map(|e| e.with_file_name("dallebot-bridge"))
            .filter(|beside| beside.exists())
            .unwrap_or_else(|| PathBuf::from("dallebot-bridge"))
    } else {
        PathBuf::from(exe)
    };
    Ok(ProcessBridge {
        program,
        args,
        robot,
    })
}
