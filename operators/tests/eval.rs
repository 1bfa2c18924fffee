//! Acceptance figures on synthetic scenes whose seeds were not used while tuning
//! (development used seeds below 100; these are 1000..1100).

use dallebot_operators::eval;

#[test]
fn segmentation_finds_the_objects_of_a_hundred_unseen_scenes() {
    let classical = dallebot_operators::segmenter::Classical(Default::default());
    let r = eval::evaluate_segmentation(1000..1100, &classical, &mut |_| {}).unwrap();
    assert_eq!(r.scenes, 100);
    assert!(r.found_rate() >= 0.98, "{r:?}");
    assert!(r.false_scene_rate() <= 0.02, "{r:?}");
}

#[test]
fn selection_matches_real_to_generated_objects_and_rejects_every_broken_candidate() {
    let r = eval::evaluate_selection(1000..1100, &mut |_| {});
    assert_eq!(r.scenes, 100);
    assert!(r.accuracy() >= 0.99, "{r:?}");
    assert!(
        r.broken > 0,
        "the generator made no broken candidates: {r:?}"
    );
    assert_eq!(r.broken_rejected, r.broken, "{r:?}");
}

#[test]
fn pose_recovers_known_moves() {
    let r = eval::evaluate_pose(2024, 60);
    assert!(r.median_position_px <= 2.0, "{r:?}");
    assert!(r.median_rotation_deg <= 1.0, "{r:?}");
    assert!(r.cutlery_flips as f64 <= 0.02 * r.cutlery as f64, "{r:?}");
}
