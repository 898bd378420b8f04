//! What the README shows: pictures, the paper's evaluation, the device, the README's tables.
//!
//! - [`render`]: trajectories and curves as PNGs;
//! - [`figures`]: the paper's figures;
//! - [`paper`]: the paper's whole evaluation;
//! - [`device_report`]: the Cortex-M4 image under QEMU;
//! - [`device_tables`]: its markdown, beside CMSIS-NN;
//! - [`thumb_calls`]: the image's direct calls, to size what the controller needs;
//! - [`readme`]: pasting reports into the README;
//! - [`readme_tables`]: the README's comparison tables from the evaluations;
//! - [`training_speed`]: the gradient step and training time against their goals.

pub mod device_report;
pub mod device_tables;
pub mod figures;
pub mod paper;
pub mod readme;
pub mod readme_tables;
pub mod render;
pub mod thumb_calls;
pub mod training_speed;
