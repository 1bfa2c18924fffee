//! Pick-and-place planning [III-E]: an order in which no object is put down where another
//! still stands, blockers moved first to a free intermediate place when objects block each
//! other in a cycle, and a grasp point per object inside its mask, as far from its edges as
//! the mask allows (the suction cup's best seal).

use crate::layout::{Bounds, Footprint, penetration};
use dallebot_types::Mask;
use serde::{Deserialize, Serialize};

/// One step: move `object` from one footprint to another (pixels).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Move {
    pub object: usize,
    pub from: Footprint,
    pub to: Footprint,
    /// A stop on the way (the object blocked another's goal).
    pub intermediate: bool,
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum PlanError {
    #[error(
        "objects {objects:?} stand on each other's goals and none of them has a free place on the table to be set aside meanwhile"
    )]
    NoFreePlace { objects: Vec<usize> },
}

/// Moves smaller than this (pixels, radians) are not worth a pick.
const STILL_PX: f64 = 2.0;
const STILL_RAD: f64 = 0.02;

fn still(a: &Footprint, b: &Footprint) -> bool {
    let d = (a.angle - b.angle).rem_euclid(std::f64::consts::TAU);
    let d = d.min(std::f64::consts::TAU - d);
    (a.x - b.x).hypot(a.y - b.y) < STILL_PX && d < STILL_RAD
}

/// Orders the moves of objects from `initial` to `goal` footprints. Objects with
/// `fixed[k]` never move but stay in the way. Each goal is taken only once nothing stands
/// on it; when every remaining object waits for another, the first one that blocks goes to
/// the free place nearest to it (not on any goal, not touching anything), and the loop goes on.
pub fn order(
    initial: &[Footprint],
    goal: &[Footprint],
    fixed: &[bool],
    gap: f64,
    bounds: Bounds,
) -> Result<Vec<Move>, PlanError> {
    let n = initial.len();
    let mut current = initial.to_vec();
    let mut done: Vec<bool> = (0..n)
        .map(|k| fixed[k] || still(&initial[k], &goal[k]))
        .collect();
    let mut moves = Vec::new();
    // A goal is blocked while any other object stands on it (wherever that one now is).
    let blocked = |k: usize, current: &[Footprint]| -> bool {
        (0..n).any(|j| j != k && penetration(&goal[k], &current[j], gap).is_some())
    };
    let mut set_aside = vec![0usize; n];
    while let Some(k) = (0..n).find(|&k| !done[k]) {
        let free = (k..n)
            .chain(0..k)
            .find(|&j| !done[j] && !blocked(j, &current));
        if let Some(j) = free {
            moves.push(Move {
                object: j,
                from: current[j],
                to: goal[j],
                intermediate: false,
            });
            current[j] = goal[j];
            done[j] = true;
            continue;
        }
        // A cycle: set aside one of the remaining objects that stand on a remaining goal,
        // the smallest first (it most likely finds a free place), at most twice each.
        let mut blockers: Vec<usize> = (0..n)
            .filter(|&j| !done[j])
            .filter(|&j| {
                (0..n).any(|i| {
                    i != j && !done[i] && penetration(&goal[i], &current[j], gap).is_some()
                })
            })
            .collect();
        if blockers.is_empty() {
            blockers.push(k);
        }
        let area = |j: usize| current[j].half_length * current[j].half_width;
        blockers.sort_by(|&a, &b| area(a).total_cmp(&area(b)));
        let (blocker, spot) = blockers
            .iter()
            .filter(|&&j| set_aside[j] < 2)
            .find_map(|&j| free_place(j, &current, goal, &done, gap, bounds).map(|s| (j, s)))
            .ok_or_else(|| PlanError::NoFreePlace {
                objects: blockers.clone(),
            })?;
        set_aside[blocker] += 1;
        moves.push(Move {
            object: blocker,
            from: current[blocker],
            to: spot,
            intermediate: true,
        });
        current[blocker] = spot;
    }
    Ok(moves)
}

/// A free place for object `k` (as it stands, else turned square to the table): touching no
/// object where it now is, nor the goals of the objects it is in the way of; among those,
/// the one on the fewest other remaining goals (none, where the table allows), then the
/// nearest.
fn free_place(
    k: usize,
    current: &[Footprint],
    goal: &[Footprint],
    done: &[bool],
    gap: f64,
    bounds: Bounds,
) -> Option<Footprint> {
    let me = current[k];
    let remaining: Vec<usize> = (0..goal.len()).filter(|&j| !done[j] && j != k).collect();
    let freed: Vec<usize> = remaining
        .iter()
        .copied()
        .filter(|&j| penetration(&goal[j], &me, gap).is_some())
        .collect();
    let step = 8.0;
    let mut best: Option<((usize, f64), Footprint)> = None;
    for angle in [me.angle, 0.0, std::f64::consts::FRAC_PI_2] {
        let turned = Footprint { angle, ..me };
        let (ex, ey) = turned.extent();
        let mut y = bounds.1 + ey;
        while y <= bounds.3 - ey {
            let mut x = bounds.0 + ex;
            while x <= bounds.2 - ex {
                let cand = Footprint { x, y, ..turned };
                let apart = |f: &Footprint| penetration(&cand, f, gap).is_none();
                let clear = (0..current.len()).all(|j| j == k || apart(&current[j]))
                    && freed.iter().all(|&j| apart(&goal[j]));
                if clear {
                    let on_goals = remaining.iter().filter(|&&j| !apart(&goal[j])).count();
                    let cost = (on_goals, (x - me.x).hypot(y - me.y));
                    if best.is_none_or(|(b, _)| cost < b) {
                        best = Some((cost, cand));
                    }
                }
                x += step;
            }
            y += step;
        }
        if best.is_some_and(|((n, _), _)| n == 0) {
            break;
        }
    }
    best.map(|(_, f)| f)
}

/// The grasp point of a mask: the inside pixel farthest from the outside (ties: the first
/// in row order), as a pixel centre, and that distance in pixels.
pub fn grasp_point(mask: &Mask) -> ((f64, f64), f64) {
    let dist = crate::distance::inner_distance(mask);
    let w = mask.width + 2;
    let (mut best, mut at) = (-1.0f32, (0u32, 0u32));
    for (k, &d) in dist.iter().enumerate() {
        if d > best {
            best = d;
            at = (k as u32 % w, k as u32 / w);
        }
    }
    let u = mask.x as f64 + at.0 as f64 - 1.0 + 0.5;
    let v = mask.y as f64 + at.1 as f64 - 1.0 + 0.5;
    ((u, v), best.max(0.0) as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fp(x: f64, y: f64) -> Footprint {
        Footprint {
            x,
            y,
            angle: 0.0,
            half_length: 20.0,
            half_width: 10.0,
        }
    }

    const TABLE: Bounds = (0.0, 0.0, 700.0, 700.0);

    /// Replays the moves and checks that nothing is ever put down on another object.
    fn check(initial: &[Footprint], goal: &[Footprint], fixed: &[bool], moves: &[Move]) {
        let mut current = initial.to_vec();
        for m in moves {
            for (j, c) in current.iter().enumerate() {
                if j != m.object {
                    assert!(penetration(&m.to, c, 2.0).is_none(), "{m:?} lands on {j}");
                }
            }
            current[m.object] = m.to;
        }
        for k in 0..initial.len() {
            let want = if fixed[k] { initial[k] } else { goal[k] };
            assert!(still(&current[k], &want), "object {k} ends at its goal");
        }
    }

    #[test]
    fn a_chain_moves_the_last_blocker_first() {
        // 0 goes where 1 is, 1 goes where 2 is, 2 goes to free table.
        let initial = vec![fp(100.0, 100.0), fp(200.0, 100.0), fp(300.0, 100.0)];
        let goal = vec![fp(200.0, 100.0), fp(300.0, 100.0), fp(400.0, 300.0)];
        let fixed = vec![false; 3];
        let moves = order(&initial, &goal, &fixed, 2.0, TABLE).unwrap();
        assert_eq!(
            moves.iter().map(|m| m.object).collect::<Vec<_>>(),
            vec![2, 1, 0]
        );
        assert!(moves.iter().all(|m| !m.intermediate));
        check(&initial, &goal, &fixed, &moves);
    }

    #[test]
    fn a_swap_sets_one_object_aside() {
        let initial = vec![fp(100.0, 100.0), fp(300.0, 100.0)];
        let goal = vec![fp(300.0, 100.0), fp(100.0, 100.0)];
        let fixed = vec![false; 2];
        let moves = order(&initial, &goal, &fixed, 2.0, TABLE).unwrap();
        assert_eq!(moves.len(), 3);
        assert!(moves[0].intermediate);
        check(&initial, &goal, &fixed, &moves);
    }

    #[test]
    fn when_the_big_one_cannot_be_set_aside_the_small_one_is() {
        // A plate and a fork swap places on a table with room beside them only for a fork.
        let plate = |x| Footprint {
            half_length: 140.0,
            half_width: 140.0,
            ..fp(x, 150.0)
        };
        let initial = vec![plate(150.0), fp(450.0, 150.0)];
        let goal = vec![plate(450.0), fp(150.0, 150.0)];
        let fixed = vec![false; 2];
        let table = (0.0, 0.0, 640.0, 300.0);
        let moves = order(&initial, &goal, &fixed, 2.0, table).unwrap();
        assert_eq!((moves[0].object, moves[0].intermediate), (1, true));
        check(&initial, &goal, &fixed, &moves);
    }

    #[test]
    fn objects_already_in_place_and_fixed_ones_do_not_move() {
        let initial = vec![fp(100.0, 100.0), fp(300.0, 300.0)];
        let goal = vec![fp(100.5, 100.0), fp(500.0, 500.0)];
        let moves = order(&initial, &goal, &[false, true], 2.0, TABLE).unwrap();
        assert!(moves.is_empty());
    }

    #[test]
    fn the_grasp_point_of_a_spoon_is_in_its_bowl() {
        // A thin handle (10 px) into a round bowl of radius 20 at x = 150.
        let m = Mask::from_fn(200, 100, |u, v| {
            let (x, y) = (u as f64 + 0.5, v as f64 + 0.5);
            ((20.0..140.0).contains(&x) && (y - 50.0).abs() < 5.0)
                || (x - 150.0).hypot(y - 50.0) < 20.0
        })
        .unwrap();
        let ((u, v), d) = grasp_point(&m);
        assert!(
            (u - 150.0).abs() <= 1.0 && (v - 50.0).abs() <= 1.0,
            "({u}, {v})"
        );
        assert!(d > 18.0);
    }
}
