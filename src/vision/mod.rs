//! Images to pixel observations: laser stripe centres, the hole's blob and its top-rim
//! edgels. Pixels only: nothing here knows millimetres, calibrations or frames.

pub mod checkerboard;
pub mod hole;
pub mod image;
pub mod laser;
pub mod png;
pub mod rim;

pub use image::{Gray, ImageError, ImageRole, Rgb};
