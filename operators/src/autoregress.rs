//! The auto-regressive variant's bookkeeping (paper Section IV-B, DALL-E-Bot-AR): which real
//! objects earlier steps placed, which object goes next, and the simulated world after a
//! step: the scene's objects moved as the simulated arm moved them, with the small slip a
//! suction cup's release gives, so that errors accumulate over the steps as on a real table.

use crate::messages::Placement;
use crate::select::Seen;
use dallebot_scene::Scene;
use dallebot_types::{Pose3, Truth};
use nalgebra::{Isometry3, Point3};
use rand::Rng;

/// Marks the objects that lie where the arm put one down: for each placement in turn the
/// nearest unmarked object within `radius` pixels, one of the same noun if there is one.
pub fn mark_placed(objects: &mut [Seen], placed: &[Placement], radius: f64) {
    for p in placed {
        let distance = |o: &Seen| {
            let (u, v) = o.mask.centroid();
            (u - p.x).hypot(v - p.y)
        };
        let nearest = |same_noun: bool| {
            (0..objects.len())
                .filter(|&k| !objects[k].placed && objects[k].movable)
                .filter(|&k| !same_noun || objects[k].noun == p.noun)
                .map(|k| (distance(&objects[k]), k))
                .filter(|&(d, _)| d <= radius)
                .min_by(|a, b| a.0.total_cmp(&b.0))
                .map(|(_, k)| k)
        };
        // Another noun only when none of the placement's noun is seen (it was described
        // otherwise in this view).
        let seen_noun = objects
            .iter()
            .any(|o| !o.placed && o.movable && o.noun == p.noun);
        if let Some(k) = nearest(seen_noun) {
            objects[k].placed = true;
        }
    }
}

/// The object the next step places: the largest movable one not yet placed, among those
/// with a goal if any has one (a plate before the cutlery that is laid around it).
pub fn next_object(objects: &[Seen], has_goal: &[bool]) -> Option<usize> {
    let left = |with_goal: bool| {
        (0..objects.len())
            .filter(|&k| objects[k].movable && !objects[k].placed)
            .filter(|&k| !with_goal || has_goal[k])
            .max_by_key(|&k| (objects[k].mask.area(), std::cmp::Reverse(k)))
    };
    left(true).or_else(|| left(false))
}

/// How far a released object may slide: up to `distance` metres and `angle` radians.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Slip {
    pub distance: f64,
    pub angle: f64,
}

/// One object the arm moved: the movable scene object nearest the real object's centroid
/// (one of its noun if any), from where it was picked to where it ended (suction points in
/// the base frame).
pub struct Moved {
    pub noun: String,
    pub centroid: (f64, f64),
    pub pick: Pose3,
    pub ended: [f64; 4],
}

/// The scene after the arm's moves: each moved object's pose carried by the rigid motion
/// of its suction point, then slipped by up to `slip`. `truth` is the scene's view before
/// the moves (to find which scene object each real one is).
pub fn moved_scene(
    scene: &Scene,
    truth: &[Truth],
    camera_to_base: &Isometry3<f64>,
    moves: &[Moved],
    slip: Slip,
    rng: &mut impl Rng,
) -> Scene {
    let mut out = scene.clone();
    let table_to_base = camera_to_base * scene.camera.camera_to_table.inverse();
    for m in moves {
        let nearest = |same_noun: bool| {
            (0..truth.len())
                .filter(|&k| truth[k].movable && (!same_noun || truth[k].noun == m.noun))
                .min_by(|&a, &b| {
                    let d = |k: usize| {
                        let (u, v) = truth[k].centroid;
                        (u - m.centroid.0).hypot(v - m.centroid.1)
                    };
                    d(a).total_cmp(&d(b))
                })
        };
        let Some(j) = nearest(true).or_else(|| nearest(false)) else {
            continue;
        };
        let pose = &mut out.objects[j].pose;
        let at = table_to_base * Point3::new(pose.x, pose.y, 0.0);
        let turn = m.ended[3] - m.pick.yaw;
        let (s, c) = turn.sin_cos();
        let (dx, dy) = (at.x - m.pick.x, at.y - m.pick.y);
        let moved = Point3::new(
            m.ended[0] + c * dx - s * dy,
            m.ended[1] + s * dx + c * dy,
            at.z,
        );
        let back = table_to_base.inverse_transform_point(&moved);
        let (r, a) = (
            slip.distance * rng.random::<f64>().sqrt(),
            rng.random_range(-std::f64::consts::PI..std::f64::consts::PI),
        );
        pose.x = back.x + r * a.cos();
        pose.y = back.y + r * a.sin();
        pose.theta = dallebot_types::wrap_angle(
            pose.theta + turn + slip.angle * rng.random_range(-1.0..=1.0),
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use dallebot_scene::synth::{self, Options};
    use dallebot_types::Mask;
    use rand::SeedableRng;

    fn seen(noun: &str, x: u32, side: u32) -> Seen {
        Seen {
            mask: Mask::from_box(x, 10, side, side, |_, _| true),
            noun: noun.into(),
            movable: true,
            placed: false,
            embedding: Vec::new(),
        }
    }

    #[test]
    fn placements_mark_the_nearest_object_of_their_noun() {
        let mut objects = vec![
            seen("fork", 0, 10),
            seen("knife", 20, 10),
            seen("plate", 100, 40),
        ];
        let put = |noun: &str, x: f64| Placement {
            noun: noun.into(),
            x,
            y: 15.0,
        };
        // The knife lies nearer to where the fork was put, but the fork is the fork.
        mark_placed(
            &mut objects,
            &[put("fork", 22.0), put("plate", 300.0)],
            30.0,
        );
        let placed: Vec<bool> = objects.iter().map(|o| o.placed).collect();
        assert_eq!(
            placed,
            [true, false, false],
            "the plate is too far to be it"
        );
        assert_eq!(next_object(&objects, &[true, true, true]), Some(2));
        assert_eq!(next_object(&objects, &[true, true, false]), Some(1));
        objects[1].placed = true;
        objects[2].placed = true;
        assert_eq!(next_object(&objects, &[true; 3]), None);
    }

    /// An object moved by a known rigid motion of its suction point lands where that
    /// motion takes it, and without slip exactly there.
    #[test]
    fn the_scene_follows_the_arm() {
        let scene = synth::random_scene(3, &Options::default());
        let view = dallebot_scene::render(&scene);
        let camera_to_base = crate::project::default_camera_to_base(&scene.camera.camera_to_table);
        let table_to_base = camera_to_base * scene.camera.camera_to_table.inverse();
        let j = 0;
        let p = scene.objects[j].pose;
        let origin = table_to_base * Point3::new(p.x, p.y, 0.0);
        // Picked 2 cm off the object's origin, carried 10 cm along base x, turned 90°.
        let pick = Pose3 {
            x: origin.x + 0.02,
            y: origin.y,
            z: 0.0,
            yaw: 0.3,
        };
        let ended = [pick.x + 0.1, pick.y, 0.0, 0.3 + std::f64::consts::FRAC_PI_2];
        let moves = [Moved {
            noun: view.truth[j].noun.clone(),
            centroid: view.truth[j].centroid,
            pick,
            ended,
        }];
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let none = Slip {
            distance: 0.0,
            angle: 0.0,
        };
        let after = moved_scene(&scene, &view.truth, &camera_to_base, &moves, none, &mut rng);
        let q = after.objects[j].pose;
        let turned = dallebot_types::wrap_angle(q.theta - p.theta);
        assert!((turned - std::f64::consts::FRAC_PI_2).abs() < 1e-9);
        // Checked in the image the camera sees, not through the frames used above: the
        // origin was 2 cm behind the cup along the base's x; a quarter turn puts it 2 cm
        // along the base's -y.
        let expected = Point3::new(pick.x + 0.1, pick.y - 0.02, 0.0);
        let in_camera = camera_to_base.inverse_transform_point(&expected);
        let k = &scene.camera.intrinsics;
        let (u, v) = (
            k.fx * in_camera.x / in_camera.z + k.cx,
            k.fy * in_camera.y / in_camera.z + k.cy,
        );
        let drawn = dallebot_scene::render(&after).truth[j].pixel;
        assert!(
            (drawn.u - u).hypot(drawn.v - v) < 1e-6,
            "{drawn:?} vs ({u}, {v})"
        );
        for k in 1..scene.objects.len() {
            assert_eq!(
                after.objects[k], scene.objects[k],
                "only the moved one moves"
            );
        }
        let slip = Slip {
            distance: 0.005,
            angle: 0.05,
        };
        let slipped = moved_scene(&scene, &view.truth, &camera_to_base, &moves, slip, &mut rng);
        let s = slipped.objects[j].pose;
        let off = (s.x - q.x).hypot(s.y - q.y);
        assert!(
            off <= 0.005 + 1e-12
                && dallebot_types::wrap_angle(s.theta - q.theta).abs() <= 0.05 + 1e-12
        );
    }
}
