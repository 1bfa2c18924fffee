//! A human's place settings, for the experiment of completing a partial arrangement (paper
//! IV-C): a plate, a fork, a knife and a spoon laid for a diner who sits at the image's bottom
//! edge, with the other poses that diner would also accept for each object.
//!
//! The rules come from a table-manners guide's basic setting, not from the procedural
//! generator: the plate an inch or so from the table's edge; the fork on the left, the knife
//! and then the spoon on the right, a finger's width from the plate; the cutlery's ends in
//! line with the plate's bottom rim. Diners differ: their gaps and offsets are drawn, some
//! are left-handed (fork and knife swap sides), and each accepts a few alternatives (cutlery a
//! little further out, a dessert fork or spoon across the top of the plate, the plate a
//! little further in). Scoring the generator against these rules is not scoring it against
//! its own.

use crate::Class;
use crate::instance::{Instance, Style};
use crate::render::{Placed, Scene};
use crate::synth::{free_area, overlaps, random_table};
use dallebot_types::{Camera, Pose2};
use rand::Rng;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::f64::consts::{FRAC_PI_2, PI};

/// The four objects of a setting, in the order of [`Setting::scene`]'s objects.
pub const CLASSES: [Class; 4] = [Class::Plate, Class::Fork, Class::Knife, Class::Spoon];

/// One diner's arrangement: the scene as they laid it, and for each object the poses they
/// would accept (their own first), the other objects staying where they are.
#[derive(Clone, Debug, PartialEq)]
pub struct Setting {
    pub scene: Scene,
    pub acceptable: Vec<Vec<Pose2>>,
    pub left_handed: bool,
}

/// How one diner lays the table (metres, radians).
struct Diner {
    left_handed: bool,
    /// From the table's edge to the plate's rim.
    edge: f64,
    /// From the plate's rim to the cutlery beside it, and between knife and spoon.
    gap: f64,
    between: f64,
    /// The plate's sideways offset from the middle of the table.
    across: f64,
    /// How far the cutlery's ends sit above the plate's bottom rim.
    rise: f64,
    /// Each object's small deviation from parallel.
    tilt: [f64; 4],
    /// Which alternatives this diner would also accept.
    accepts: [bool; 3],
}

impl Diner {
    fn random(rng: &mut impl Rng) -> Diner {
        Diner {
            left_handed: rng.random_bool(0.2),
            edge: rng.random_range(0.02..0.04),
            gap: rng.random_range(0.01..0.03),
            between: rng.random_range(0.01..0.02),
            across: rng.random_range(-0.03..0.03),
            rise: rng.random_range(0.0..0.012),
            tilt: [(); 4].map(|()| rng.random_range(-0.035..0.035)),
            accepts: [(); 3].map(|()| rng.random_bool(0.6)),
        }
    }
}

/// The setting of the diner drawn from `seed`, on a camera of `table_m` metres in view and
/// `px` pixels.
pub fn setting(seed: u64, table_m: f64, px: u32) -> Setting {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let camera = Camera::top_down(table_m, px, dallebot_types::camera::DEFAULT_HEIGHT);
    loop {
        let table = random_table(&mut rng);
        let instances = CLASSES.map(|c| Instance::random(c, Style::Real, &mut rng));
        let diner = Diner::random(&mut rng);
        let area = free_area(&camera, &table, 0.0);
        let acceptable = lay(&instances, &diner, area);
        let objects: Vec<Placed> = instances
            .iter()
            .zip(&acceptable)
            .map(|(i, poses)| Placed {
                instance: i.clone(),
                pose: poses[0],
            })
            .collect();
        let scene = Scene {
            camera,
            table,
            objects,
        };
        if within(&scene, area) && no_overlaps(&scene.objects) {
            let acceptable = keep_possible(&scene, acceptable, area);
            return Setting {
                scene,
                acceptable,
                left_handed: diner.left_handed,
            };
        }
    }
}

/// Every object's poses by the diner's rules: their own first, then the alternatives.
fn lay(inst: &[Instance; 4], d: &Diner, (_, _, y0, _): (f64, f64, f64, f64)) -> Vec<Vec<Pose2>> {
    let [plate, fork, knife, spoon] = inst.each_ref().map(|i| i.half_extents());
    let r = plate.0;
    let (px, py) = (d.across, y0 + d.edge + r);
    let bottom = py - r + d.rise;
    // The fork's side is -1 (left) for a right-handed diner.
    let side = if d.left_handed { 1.0 } else { -1.0 };
    let upright = |half: (f64, f64), x: f64, tilt: f64| Pose2 {
        x,
        y: bottom + half.0,
        theta: FRAC_PI_2 + tilt,
    };
    let fork_x = px + side * (r + d.gap + fork.1);
    let knife_x = px - side * (r + d.gap + knife.1);
    let spoon_x = knife_x - side * (knife.1 + d.between + spoon.1);
    let top = py + r;
    let further = |p: Pose2, by: f64| Pose2 { x: p.x + by, ..p };
    let own = [
        Pose2 {
            x: px,
            y: py,
            theta: d.tilt[0],
        },
        upright(fork, fork_x, d.tilt[1]),
        upright(knife, knife_x, d.tilt[2]),
        upright(spoon, spoon_x, d.tilt[3]),
    ];
    // Alternatives, each accepted or not by this diner.
    let alternatives = [
        vec![Pose2 {
            y: py + 0.03,
            ..own[0]
        }],
        vec![
            further(own[1], side * 0.025),
            // A dessert fork across the top of the plate, tines towards the knife's side.
            Pose2 {
                x: px,
                y: top + d.gap + fork.1,
                theta: if d.left_handed { PI } else { 0.0 },
            },
        ],
        vec![Pose2 {
            y: own[2].y + 0.03,
            ..own[2]
        }],
        vec![
            further(own[3], -side * 0.02),
            // A dessert spoon across the top, handle towards the knife's side.
            Pose2 {
                x: px,
                y: top + d.gap + spoon.1,
                theta: if d.left_handed { 0.0 } else { PI },
            },
        ],
    ];
    own.iter()
        .zip(alternatives)
        .map(|(&own, alts)| {
            let mut poses = vec![own];
            for (k, alt) in alts.into_iter().enumerate() {
                if d.accepts[k] {
                    poses.push(alt);
                }
            }
            poses
        })
        .collect()
}

/// Whether every object lies wholly within the visible table `area`.
fn within(scene: &Scene, area: (f64, f64, f64, f64)) -> bool {
    scene.objects.iter().all(|p| fits(p, area))
}

fn fits(p: &Placed, (x0, x1, y0, y1): (f64, f64, f64, f64)) -> bool {
    let (hl, hw) = p.instance.half_extents();
    let (s, c) = p.pose.theta.sin_cos();
    let ex = hl * c.abs() + hw * s.abs();
    let ey = hl * s.abs() + hw * c.abs();
    p.pose.x - ex >= x0 && p.pose.x + ex <= x1 && p.pose.y - ey >= y0 && p.pose.y + ey <= y1
}

fn no_overlaps(objects: &[Placed]) -> bool {
    (0..objects.len()).all(|i| (0..i).all(|j| !overlaps(&objects[i], &objects[j], 0.0)))
}

/// Drops the alternatives that would touch another object or leave the table: a diner
/// accepts only poses the object can take with the rest where they are.
fn keep_possible(
    scene: &Scene,
    acceptable: Vec<Vec<Pose2>>,
    area: (f64, f64, f64, f64),
) -> Vec<Vec<Pose2>> {
    acceptable
        .into_iter()
        .enumerate()
        .map(|(k, poses)| {
            poses
                .into_iter()
                .enumerate()
                .filter(|&(n, pose)| n == 0 || possible(scene, k, pose, area))
                .map(|(_, pose)| pose)
                .collect()
        })
        .collect()
}

fn possible(scene: &Scene, k: usize, pose: Pose2, area: (f64, f64, f64, f64)) -> bool {
    let moved = Placed {
        instance: scene.objects[k].instance.clone(),
        pose,
    };
    fits(&moved, area)
        && scene
            .objects
            .iter()
            .enumerate()
            .all(|(j, o)| j == k || !overlaps(o, &moved, 0.0))
}

/// A completion task: the setting with object `missing` moved off to a free place on the
/// table (seeded), as the diner left it for the robot to put back.
#[derive(Clone, Debug, PartialEq)]
pub struct Task {
    pub initial: Scene,
    pub missing: usize,
    pub acceptable: Vec<Pose2>,
}

impl Task {
    /// The scene with the missing object at `pose`, the rest as they are.
    pub fn with_missing_at(&self, pose: Pose2) -> Scene {
        let mut scene = self.initial.clone();
        scene.objects[self.missing].pose = pose;
        scene
    }
}

/// The task of putting back object `missing` of `setting`: it lies at a random free place
/// (`seed`), clear of the others by 2 cm and of all its acceptable poses' centres by 10 cm.
/// `None` when no such place is found.
pub fn task(setting: &Setting, missing: usize, seed: u64) -> Option<Task> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let scene = &setting.scene;
    let area = free_area(&scene.camera, &scene.table, 0.01);
    let acceptable = setting.acceptable[missing].clone();
    for _ in 0..2000 {
        let pose = Pose2 {
            x: rng.random_range(area.0..area.1),
            y: rng.random_range(area.2..area.3),
            theta: rng.random_range(-PI..PI),
        };
        let moved = Placed {
            instance: scene.objects[missing].instance.clone(),
            pose,
        };
        let clear = fits(&moved, area)
            && scene
                .objects
                .iter()
                .enumerate()
                .all(|(j, o)| j == missing || !overlaps(o, &moved, 0.02))
            && acceptable
                .iter()
                .all(|a| (a.x - pose.x).hypot(a.y - pose.y) > 0.10);
        if clear {
            let task = Task {
                initial: scene.clone(),
                missing,
                acceptable,
            };
            let initial = task.with_missing_at(pose);
            return Some(Task { initial, ..task });
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    const PX: u32 = 700;
    const TABLE: f64 = 0.64;

    #[test]
    fn the_rules_lay_fork_left_knife_and_spoon_right_ends_in_line() {
        for seed in 0..30 {
            let s = setting(seed, TABLE, PX);
            assert_eq!(s, setting(seed, TABLE, PX), "deterministic");
            let [plate, fork, knife, spoon] = [0, 1, 2, 3].map(|k| s.scene.objects[k].pose);
            let side = if s.left_handed { 1.0 } else { -1.0 };
            assert!(
                side * (fork.x - plate.x) > 0.12,
                "seed {seed}: fork beside the plate"
            );
            assert!(side * (plate.x - knife.x) > 0.12, "knife on the other side");
            assert!(side * (knife.x - spoon.x) > 0.0, "spoon outside the knife");
            for c in [fork, knife, spoon] {
                assert!((c.theta - FRAC_PI_2).abs() < 0.04, "upright, head away");
            }
            // The cutlery's ends within 1.2 cm above the plate's bottom rim.
            let r = s.scene.objects[0].instance.half_extents().0;
            for k in 1..4 {
                let o = &s.scene.objects[k];
                let end = o.pose.y - o.instance.half_extents().0 * o.pose.theta.sin();
                let rim = plate.y - r;
                assert!((-0.002..0.014).contains(&(end - rim)), "seed {seed}: {k}");
            }
            assert!(no_overlaps(&s.scene.objects));
        }
    }

    #[test]
    fn every_alternative_is_a_pose_the_object_can_take_and_the_own_one_comes_first() {
        let mut alternatives = 0;
        for seed in 0..30 {
            let s = setting(seed, TABLE, PX);
            let area = free_area(&s.scene.camera, &s.scene.table, 0.0);
            for (k, poses) in s.acceptable.iter().enumerate() {
                assert_eq!(poses[0], s.scene.objects[k].pose);
                for &p in &poses[1..] {
                    assert!(possible(&s.scene, k, p, area), "seed {seed} object {k}");
                    alternatives += 1;
                }
            }
        }
        assert!(
            alternatives > 40,
            "diners accept alternatives: {alternatives}"
        );
    }

    #[test]
    fn a_task_moves_only_the_missing_object_away_from_its_acceptable_poses() {
        let s = setting(4, TABLE, PX);
        for missing in 0..4 {
            let t = task(&s, missing, 9).expect("a free place");
            assert_eq!(t, task(&s, missing, 9).unwrap(), "deterministic");
            for (k, o) in t.initial.objects.iter().enumerate() {
                let moved = o.pose != s.scene.objects[k].pose;
                assert_eq!(moved, k == missing, "object {k}");
            }
            let at = t.initial.objects[missing].pose;
            assert!(
                t.acceptable
                    .iter()
                    .all(|a| (a.x - at.x).hypot(a.y - at.y) > 0.1)
            );
            assert_eq!(t.with_missing_at(t.acceptable[0]), s.scene);
        }
    }
}
