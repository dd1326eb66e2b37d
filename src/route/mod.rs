//! Routes (line/arc segments, lawnmower generator, route files), the sampled reference, terrain
//! slope maps and the tri-circular-arc re-planning around impassable slopes.
pub mod avoid;
pub mod lawnmower;
pub mod obstacle;
pub mod path;
pub mod replan;
pub mod terrain;
