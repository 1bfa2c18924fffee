//! The rating study of the paper's Section IV-B, where people rated each method's final
//! arrangement from 1 to 10: the images to rate (a folder per scene, an image per method),
//! the ratings in SQLite, the web server and its pages, and Table I with its plot.
//!
//! It depends on no other crate of the project: a study needs only the images.

pub mod items;
pub mod page;
pub mod server;
pub mod store;
pub mod table;
