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
    let segmenter = dallebot_operators::segmenter::Classical(Default::default());
    let setup = eval::SelectionSetup {
        perception: dallebot_operators::select::Perception {
            segmenter: &segmenter,
            describer: &dallebot_operators::describe::Classical,
        },
        weights: Default::default(),
    };
    let r = eval::evaluate_selection(1000..1100, &setup, &mut |_| {}).unwrap();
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
    let r = eval::evaluate_pose(2024, 60, None);
    assert!(r.median_position_px <= 2.0, "{r:?}");
    assert!(r.median_rotation_deg <= 1.0, "{r:?}");
    assert!(r.cutlery_flips as f64 <= 0.02 * r.cutlery as f64, "{r:?}");
}

/// Twins recoloured with their light and dark parts swapped (a dark keyboard imagined
/// white): the photometric loss flips many; the feature maps of the crops' edges do not.
#[test]
fn feature_maps_keep_inverted_twins_the_right_way_round() {
    let judge = match dallebot_operators::nodes::flip_judge_for("features", "") {
        Ok(j) => j,
        Err(e) if std::env::var_os("DALLEBOT_REQUIRE_ONNX").is_none() => {
            eprintln!("skipped: {e}");
            return;
        }
        Err(e) => panic!("{e}"),
    };
    let features = eval::evaluate_pose(2024, 100, judge.as_deref());
    assert!(
        features.inverted_flips as f64 <= 0.02 * features.pairs as f64,
        "{features:?}"
    );
    assert_eq!(features.cutlery_flips, 0, "{features:?}");
    assert!(features.median_rotation_deg <= 1.0, "{features:?}");
    let photometric = eval::evaluate_pose(2024, 100, None);
    assert!(
        photometric.inverted_flips > 5 * features.inverted_flips.max(1),
        "{photometric:?}"
    );
}
