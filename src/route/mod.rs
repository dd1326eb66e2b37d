//! Routes (line/arc segments, lawnmower generator, route files), the sampled reference, terrain
//! slope maps, the tri-circular-arc re-planning around impassable slopes and the join path onto
//! the route from a pose beside it.
pub mod avoid;
pub mod join;
pub mod lawnmower;
pub mod obstacle;
pub mod path;
pub mod replan;
pub mod search;
pub mod terrain;
