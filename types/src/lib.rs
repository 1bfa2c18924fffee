//! The domain's nouns, as data the domain crates share: the pinhole camera above the table
//! ([`camera`]), poses on the table and in the robot's base frame and the one way angles are
//! wrapped ([`pose`]), binary instance masks ([`mask`]), a synthetic scene's ground truth
//! ([`truth`]) and the plan.json schema the pipeline writes and the arm bridge reads
//! ([`plan`]). Object nouns are open strings: a real photo or a generator may name anything.
//!
//! It owns no algorithm beyond the geometry of its types and depends on no other dallebot
//! crate; it must not depend on the runtime, the transports, the operators, the bridge or the
//! scene synthesiser (the crates of the domain depend on it).

pub mod camera;
pub mod mask;
pub mod plan;
pub mod pose;
pub mod truth;
pub use camera::{Camera, Intrinsics};
pub use mask::Mask;
pub use plan::{PixelPoint, Plan, PlanObject, PlanStep};
pub use pose::{PixelPose, Pose2, Pose3, WorldPose, wrap_angle};
pub use truth::Truth;
