//! The rearrangement operators of DALL-E-Bot (paper Section III) as plain functions:
//! segmentation, description, prompting, imagination, selection, pose estimation, layout,
//! projection and planning. Node glue for the dataflow lives beside them and stays thin.
//!
//! It depends on the domain types (`dallebot-types`: camera, poses, masks, the plan), the
//! node API and the message plane, on the arm bridge (the `arm` node runs plans on the
//! simulated Panda) and on the scene synthesiser (the offline camera and generator draw its
//! scenes). It must not depend on the runtime (`dallebot`) or choose a transport: nodes see
//! only their context.

// Pixel and channel loops index several parallel buffers at once; indices read clearer.
#![allow(clippy::needless_range_loop)]

pub mod autoregress;
pub mod boxmask;
pub mod caption;
pub mod complete;
pub mod describe;
pub mod detect;
pub mod distance;
pub mod embed;
pub mod eval;
pub mod image_file;
pub mod imagine;
pub mod instance;
pub mod labels;
pub mod layout;
pub mod learned;
pub mod messages;
pub mod models;
pub mod nodes;
pub mod onnx;
pub mod photos;
pub mod plan;
pub mod pose;
pub mod project;
pub mod prompt;
pub mod report;
pub mod segment;
pub mod segmenter;
pub mod select;
pub mod variant;
pub mod vocabulary;
