//! holesight: measures screw and punch holes with a robot-carried laser + LED sensor.
//!
//! The pipeline, one module per stage (see `ARCHITECTURE.md`): [`vision`] turns pixels into
//! observations, [`geometry`] turns them into millimetres in the sensor frame, [`measure`]
//! joins them into a hole; [`numeric`] is the bottom layer of small statistics every layer
//! may use.
#![warn(missing_docs)]
// `!(x > 0.0)` is deliberate throughout: it is true for NaN, where `x <= 0.0` is not.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod api;
pub mod app;
pub mod calib;
pub mod calib_dataset;
pub mod calibrate;
pub mod dataset;
pub mod geometry;
pub mod inspect;
pub mod measure;
pub mod memory;
pub mod numeric;
pub mod plan;
pub mod replay;
pub mod robot;
pub mod settings;
pub mod spc;
pub mod store;
pub mod synth;
pub mod time;
pub mod vision;
pub mod wire;
