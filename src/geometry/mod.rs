//! Camera model, undistortion, rays, triangulation, the plane, circle and conic fits, and the
//! placement of a rigid part from datum points (`rigid`).
//!
//! Pure functions over plain data, in millimetres and the sensor frame; no I/O.

pub mod bore;
pub mod camera;
pub mod circle;
pub mod conic;
pub mod plane;
pub mod rigid;

pub use camera::Camera;
pub use plane::Plane;
