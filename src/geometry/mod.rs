//! Camera model, undistortion, rays, triangulation, and the plane, circle and conic fits.
//!
//! Pure functions over plain data, in millimetres and the sensor frame; no I/O.

pub mod bore;
pub mod camera;
pub mod circle;
pub mod conic;
pub mod plane;

pub use camera::Camera;
pub use plane::Plane;
