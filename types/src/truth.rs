//! What a synthetic scene knows about each object it drew: the camera node passes it on so
//! that evaluations can score the pipeline against it.

use crate::pose::{PixelPose, Pose2};
use serde::{Deserialize, Serialize};

/// An object's ground truth in a rendered view.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Truth {
    /// The noun a caption would use ("fork").
    pub noun: String,
    pub movable: bool,
    /// The object frame's pose in the table frame.
    pub pose: Pose2,
    /// The object frame's origin in pixels and its angle.
    pub pixel: PixelPose,
    /// Centroid and area of the visible mask, pixels.
    pub centroid: (f64, f64),
    pub area: u64,
}
