//! The roads the target drives on, and what a tracker assumes about it.
//!
//! - [`grid`]: the road grid (junctions, exits, no U-turns);
//! - [`state`]: a target's state on it, and how one step moves it.

pub mod grid;
pub mod state;

pub use grid::{Heading, Junction, RoadGrid, RoadGridError, MIN_ROAD_SPACING_M};
pub use state::{BranchError, JunctionPassage, RoadKey, RoadState, MAX_BRANCHES, MAX_PLACEMENTS};
