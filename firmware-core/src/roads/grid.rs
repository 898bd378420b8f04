//! The road grid the target drives on (paper, "Urban Simulator": "a network
//! of roads"; its original simulator uses roads every 25 m).
//!
//! Roads run along x and y at every multiple of the spacing from 0 to the
//! side; junctions are their crossings, indexed `(i, j)` from the south-west
//! corner.

use crate::geometry::Vec2;

/// A direction of travel along a road.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Heading {
    /// +y.
    North,
    /// −y.
    South,
    /// −x.
    West,
    /// +x.
    East,
}

impl Heading {
    /// All four, in a fixed order.
    pub const ALL: [Heading; 4] = [Heading::North, Heading::South, Heading::West, Heading::East];

    /// The reverse direction.
    pub fn opposite(self) -> Self {
        match self {
            Heading::North => Heading::South,
            Heading::South => Heading::North,
            Heading::West => Heading::East,
            Heading::East => Heading::West,
        }
    }

    /// Junction index step `(di, dj)`.
    pub fn offset(self) -> (i32, i32) {
        match self {
            Heading::North => (0, 1),
            Heading::South => (0, -1),
            Heading::West => (-1, 0),
            Heading::East => (1, 0),
        }
    }

    /// Unit vector.
    pub fn unit(self) -> Vec2 {
        let (dx, dy) = self.offset();
        Vec2::new(dx as f32, dy as f32)
    }
}

/// A junction, by grid index.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct Junction {
    /// Index along x.
    pub i: i32,
    /// Index along y.
    pub j: i32,
}

/// Why a road grid was refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RoadGridError {
    /// The spacing is not in `[MIN_ROAD_SPACING_M, side]`, or the side is
    /// not finite.
    SpacingOutOfRange,
}

/// Shortest accepted distance between parallel roads, metres.
pub const MIN_ROAD_SPACING_M: f32 = 1.0;

/// The grid of roads.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RoadGrid {
    spacing: f32,
    /// Junctions per axis minus one: roads at `0, spacing, …, blocks·spacing`.
    blocks: i32,
}

impl RoadGrid {
    /// Roads every `spacing` metres across a square of `side` metres.
    pub fn new(side: f32, spacing: f32) -> Result<Self, RoadGridError> {
        if !(side.is_finite() && spacing >= MIN_ROAD_SPACING_M && spacing <= side) {
            return Err(RoadGridError::SpacingOutOfRange);
        }
        // side / spacing ≥ 1 and finite: the cast saturates, never wraps.
        let blocks = (libm::floorf(side / spacing) as i32).max(1);
        Ok(Self { spacing, blocks })
    }

    /// Distance between junctions, metres.
    pub fn spacing(&self) -> f32 {
        self.spacing
    }

    /// Blocks per axis.
    pub fn blocks(&self) -> i32 {
        self.blocks
    }

    /// Directed road segments (one per block and direction): the most
    /// states a belief over this grid holds.
    pub fn directed_segments(&self) -> usize {
        let b = self.blocks.unsigned_abs() as usize;
        4 * b * (b + 1)
    }

    /// Metres of road centre line: `b + 1` roads each way, `b` blocks long.
    pub fn road_length_m(&self) -> f32 {
        let b = self.blocks as f32;
        2.0 * (b + 1.0) * b * self.spacing
    }

    /// Coordinate of road `k`.
    pub fn road(&self, k: i32) -> f32 {
        k as f32 * self.spacing
    }

    /// Position of a junction.
    pub fn position(&self, junction: Junction) -> Vec2 {
        Vec2::new(self.road(junction.i), self.road(junction.j))
    }

    /// Whether a junction index lies on the grid.
    pub fn contains(&self, junction: Junction) -> bool {
        (0..=self.blocks).contains(&junction.i) && (0..=self.blocks).contains(&junction.j)
    }

    /// Every junction, row by row from the south-west corner.
    pub fn junctions(&self) -> impl Iterator<Item = Junction> {
        let blocks = self.blocks;
        (0..=blocks).flat_map(move |i| (0..=blocks).map(move |j| Junction { i, j }))
    }

    /// The junction one block away in `heading`, if it is on the grid.
    pub fn neighbour(&self, junction: Junction, heading: Heading) -> Option<Junction> {
        let (di, dj) = heading.offset();
        let next = Junction {
            i: junction.i.checked_add(di)?,
            j: junction.j.checked_add(dj)?,
        };
        self.contains(next).then_some(next)
    }

    /// Headings that lead somewhere from `junction`.
    pub fn leaving(&self, junction: Junction) -> heapless::Vec<Heading, 4> {
        self.headings(|h| self.neighbour(junction, h).is_some())
    }

    /// Headings a vehicle arriving at `junction` while driving `arriving` may
    /// leave by: every road that exists, never a U-turn (unless it is the
    /// only way, which a grid of at least one block never needs).
    pub fn exits(&self, junction: Junction, arriving: Heading) -> heapless::Vec<Heading, 4> {
        let mut exits =
            self.headings(|h| h != arriving.opposite() && self.neighbour(junction, h).is_some());
        if exits.is_empty() {
            // Capacity 4 holds the one U-turn.
            let _ = exits.push(arriving.opposite());
        }
        exits
    }

    /// The headings `keep` accepts, in [`Heading::ALL`] order. Pushed one
    /// by one, not collected: heapless's `collect` panics on overflow, and
    /// four of four always fit.
    fn headings(&self, keep: impl Fn(Heading) -> bool) -> heapless::Vec<Heading, 4> {
        let mut out = heapless::Vec::new();
        for h in Heading::ALL {
            if keep(h) {
                let _ = out.push(h);
            }
        }
        out
    }

    /// The point of the road centre lines nearest to `p` (a noisy report
    /// put back on its road).
    pub fn nearest_on_road(&self, p: Vec2) -> Vec2 {
        let extent = self.road(self.blocks);
        let inside = |v: f32| v.max(0.0).min(extent);
        let line = |v: f32| {
            libm::roundf(v / self.spacing)
                .max(0.0)
                .min(self.blocks as f32)
                * self.spacing
        };
        // On a north-south road (x on a line) or an east-west one.
        let along_y = Vec2::new(line(p.x), inside(p.y));
        let along_x = Vec2::new(inside(p.x), line(p.y));
        if (along_y - p).norm() <= (along_x - p).norm() {
            along_y
        } else {
            along_x
        }
    }

    /// Horizontal distance from `p` to the nearest road centre line.
    pub fn distance_to_road(&self, p: Vec2) -> f32 {
        // `max`/`min`, not `f32::clamp`: clamp asserts its bounds, and this
        // crate keeps no panic path (the bounds here are 0 and a positive
        // extent, so the results are the same).
        let to_line = |v: f32| {
            let k = libm::roundf(v / self.spacing)
                .max(0.0)
                .min(self.blocks as f32);
            (v - k * self.spacing).abs()
        };
        let extent = self.road(self.blocks);
        let inside = |v: f32| v.max(0.0).min(extent);
        // Distance to the segment of each family of lines.
        let dx = to_line(p.x) + (p.y - inside(p.y)).abs();
        let dy = to_line(p.y) + (p.x - inside(p.x)).abs();
        dx.min(dy)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper() -> RoadGrid {
        RoadGrid::new(100.0, 25.0).unwrap()
    }

    #[test]
    fn paper_grid_has_five_roads_each_way() {
        let grid = paper();
        assert_eq!(grid.blocks(), 4);
        assert_eq!(grid.road(4), 100.0);
        assert!(grid.contains(Junction { i: 4, j: 0 }));
        assert!(!grid.contains(Junction { i: 5, j: 0 }));
        assert_eq!(grid.junctions().count(), 25);
        assert_eq!(grid.directed_segments(), 80);
        assert_eq!(grid.road_length_m(), 1000.0);
    }

    #[test]
    fn refuses_spacings_that_make_no_grid() {
        for (side, spacing) in [
            (100.0, 0.5),
            (100.0, 101.0),
            (f32::NAN, 25.0),
            (100.0, f32::NAN),
        ] {
            assert_eq!(
                RoadGrid::new(side, spacing),
                Err(RoadGridError::SpacingOutOfRange)
            );
        }
    }

    #[test]
    fn exits_exclude_u_turns_and_the_map_edge() {
        let grid = paper();
        let corner = Junction { i: 0, j: 0 };
        assert_eq!(
            grid.exits(corner, Heading::South).as_slice(),
            &[Heading::East]
        );
        let edge = Junction { i: 2, j: 0 };
        assert_eq!(
            grid.exits(edge, Heading::East).as_slice(),
            &[Heading::North, Heading::East]
        );
        let inner = Junction { i: 2, j: 2 };
        assert_eq!(grid.exits(inner, Heading::North).len(), 3);
    }

    #[test]
    fn distance_to_road() {
        let grid = paper();
        assert_eq!(grid.distance_to_road(Vec2::new(12.5, 12.5)), 12.5);
        assert_eq!(grid.distance_to_road(Vec2::new(25.0, 3.0)), 0.0);
        assert_eq!(grid.distance_to_road(Vec2::new(110.0, 50.0)), 10.0);
    }

    #[test]
    fn nearest_on_road_puts_a_point_back_on_its_road() {
        let grid = paper();
        assert_eq!(
            grid.nearest_on_road(Vec2::new(26.0, 40.0)),
            Vec2::new(25.0, 40.0)
        );
        assert_eq!(
            grid.nearest_on_road(Vec2::new(60.0, 48.5)),
            Vec2::new(60.0, 50.0)
        );
        assert_eq!(
            grid.nearest_on_road(Vec2::new(-3.0, 120.0)),
            Vec2::new(0.0, 100.0)
        );
    }
}
