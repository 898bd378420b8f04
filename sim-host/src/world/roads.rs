//! The road grid the target drives on (paper, "Urban Simulator": "a network
//! of roads"; its original simulator uses roads every 25 m).
//!
//! Roads run along x and y at every multiple of the spacing from 0 to the
//! side; junctions are their crossings, indexed `(i, j)` from the south-west
//! corner.

use firmware_core::geometry::Vec2;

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

/// The grid of roads.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RoadGrid {
    spacing: f32,
    /// Junctions per axis minus one: roads at `0, spacing, …, blocks·spacing`.
    blocks: i32,
}

impl RoadGrid {
    /// Roads every `spacing` metres across a square of `side` metres
    /// (`spacing ≤ side`, checked by the settings).
    pub fn new(side: f32, spacing: f32) -> Self {
        let blocks = ((side / spacing).floor() as i32).max(1);
        Self { spacing, blocks }
    }

    /// Distance between junctions, metres.
    pub fn spacing(&self) -> f32 {
        self.spacing
    }

    /// Blocks per axis.
    pub fn blocks(&self) -> i32 {
        self.blocks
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

    /// The junction one block away in `heading`, if it is on the grid.
    pub fn neighbour(&self, junction: Junction, heading: Heading) -> Option<Junction> {
        let (di, dj) = heading.offset();
        let next = Junction {
            i: junction.i + di,
            j: junction.j + dj,
        };
        self.contains(next).then_some(next)
    }

    /// Headings a vehicle arriving at `junction` while driving `arriving` may
    /// leave by: every road that exists, never a U-turn (unless it is the
    /// only way, which a grid of at least one block never needs).
    pub fn exits(&self, junction: Junction, arriving: Heading) -> heapless::Vec<Heading, 4> {
        let mut exits: heapless::Vec<Heading, 4> = Heading::ALL
            .into_iter()
            .filter(|h| *h != arriving.opposite() && self.neighbour(junction, *h).is_some())
            .collect();
        if exits.is_empty() {
            // Capacity 4 holds the one U-turn.
            let _ = exits.push(arriving.opposite());
        }
        exits
    }

    /// Horizontal distance from `p` to the nearest road centre line.
    pub fn distance_to_road(&self, p: Vec2) -> f32 {
        let to_line = |v: f32| {
            let k = (v / self.spacing).round().clamp(0.0, self.blocks as f32);
            (v - k * self.spacing).abs()
        };
        let extent = self.road(self.blocks);
        // Distance to the segment of each family of lines.
        let dx = to_line(p.x) + (p.y - p.y.clamp(0.0, extent)).abs();
        let dy = to_line(p.y) + (p.x - p.x.clamp(0.0, extent)).abs();
        dx.min(dy)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_grid_has_five_roads_each_way() {
        let grid = RoadGrid::new(100.0, 25.0);
        assert_eq!(grid.blocks(), 4);
        assert_eq!(grid.road(4), 100.0);
        assert!(grid.contains(Junction { i: 4, j: 0 }));
        assert!(!grid.contains(Junction { i: 5, j: 0 }));
    }

    #[test]
    fn exits_exclude_u_turns_and_the_map_edge() {
        let grid = RoadGrid::new(100.0, 25.0);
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
        let grid = RoadGrid::new(100.0, 25.0);
        assert_eq!(grid.distance_to_road(Vec2::new(12.5, 12.5)), 12.5);
        assert_eq!(grid.distance_to_road(Vec2::new(25.0, 3.0)), 0.0);
        assert_eq!(grid.distance_to_road(Vec2::new(110.0, 50.0)), 10.0);
    }
}
