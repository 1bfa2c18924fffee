//! The plan: what moves where and in which order, as plan.json and as the `plan` message.
//!
//! One schema for the pipeline that writes it, `dallebot plan`, and the arm bridge that
//! validates and executes it. Everything but the steps may be left out of a hand-written
//! plan.json (the bridge needs only the steps; the labels make its reports readable).

use crate::pose::{Pose3, WorldPose};
use serde::{Deserialize, Serialize};

/// A point of the image, pixels (centre convention).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PixelPoint {
    pub x: f64,
    pub y: f64,
}

/// One object of the plan: where it is and where it goes, in the image and in the robot's
/// base frame, and how sure selection was of its match. Only `id` is required in plan.json.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlanObject {
    pub id: usize,
    #[serde(default)]
    pub label: String,
    #[serde(default = "movable")]
    pub movable: bool,
    #[serde(default)]
    pub initial_px: PixelPoint,
    #[serde(default)]
    pub goal_px: PixelPoint,
    /// Radians in (-pi, pi], counter-clockwise as displayed.
    #[serde(default)]
    pub rotation: f64,
    #[serde(default)]
    pub similarity: f32,
    #[serde(default)]
    pub initial_world: WorldPose,
    #[serde(default)]
    pub goal_world: WorldPose,
}

fn movable() -> bool {
    true
}

impl Default for PlanObject {
    /// An object known only by its id: movable, nothing measured.
    fn default() -> Self {
        PlanObject {
            id: 0,
            label: String::new(),
            movable: movable(),
            initial_px: PixelPoint::default(),
            goal_px: PixelPoint::default(),
            rotation: 0.0,
            similarity: 0.0,
            initial_world: WorldPose::default(),
            goal_world: WorldPose::default(),
        }
    }
}

/// One pick-and-place: the object's suction point where it lies and where it goes.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlanStep {
    pub object: usize,
    pub pick: Pose3,
    pub place: Pose3,
    /// Whether the place is a set-aside spot, not the object's goal.
    #[serde(default)]
    pub intermediate: bool,
}

/// The plan (plan.json).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Plan {
    #[serde(default)]
    pub objects: Vec<PlanObject>,
    pub steps: Vec<PlanStep>,
    /// True when the world poses come from the documented default camera.
    #[serde(default)]
    pub assumed_camera: bool,
}

impl Plan {
    /// The label of `object`, empty when the plan does not name it.
    pub fn label(&self, object: usize) -> &str {
        self.objects
            .iter()
            .find(|o| o.id == object)
            .map_or("", |o| o.label.as_str())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_hand_written_plan_needs_only_its_steps() {
        let json = r#"{"objects": [{"id": 3, "label": "mug"}],
            "steps": [{"object": 3, "pick": {"x": 0.4, "y": 0.1, "z": 0.02, "yaw": 0.0},
                       "place": {"x": 0.5, "y": 0.0, "z": 0.02, "yaw": 1.0}}]}"#;
        let plan: Plan = serde_json::from_str(json).unwrap();
        assert_eq!(plan.label(3), "mug");
        assert_eq!(plan.label(4), "");
        assert!(plan.objects[0].movable && !plan.steps[0].intermediate);
        assert!(!plan.assumed_camera);
        // What the pipeline writes reads back the same.
        let again: Plan = serde_json::from_str(&serde_json::to_string(&plan).unwrap()).unwrap();
        assert_eq!(again, plan);
    }

    #[test]
    fn a_plan_without_steps_or_an_object_without_id_is_not_a_plan() {
        assert!(serde_json::from_str::<Plan>(r#"{"objects": []}"#).is_err());
        let no_id = r#"{"objects": [{"label": "mug"}], "steps": []}"#;
        let err = serde_json::from_str::<Plan>(no_id).unwrap_err();
        assert!(err.to_string().contains("missing field `id`"), "{err}");
    }
}
