//! Online re-planning: obstacles from the slope map are taken into the route as they come within the
//! look-ahead distance of the vehicle, and the route is re-planned around them with the tri-arc detour.
//!
//! Detours only change the route ahead of where they start, and an obstacle is taken in while its
//! detour still lies beyond the MPC horizon, so swapping the route never moves the reference the
//! vehicle is already tracking.

use crate::model::Pose;
use crate::route::avoid::{AvoidError, AvoidParams, plan_within};
use crate::route::obstacle::Obstacle;
use crate::route::path::Path;
use serde::Deserialize;
use thiserror::Error;

#[derive(Debug, Error, PartialEq)]
pub enum ReplanError {
    #[error("replan.{field} = {value} is out of range; allowed {allowed}")]
    OutOfRange {
        field: &'static str,
        value: f64,
        allowed: &'static str,
    },
    #[error(transparent)]
    Avoid(#[from] AvoidError),
}

/// Settings of online re-planning.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ReplanConfig {
    /// An obstacle is taken into the route when its boundary comes this close to the vehicle
    /// (the range of the forward-looking sonar / the extent of the trusted slope map). Must exceed
    /// the MPC horizon's reach (Np·v·T) plus the detour's run-up.
    pub look_ahead_m: f64,
    /// Vehicle width, margin and minimum turning radius of the detour.
    pub avoid: AvoidParams,
    /// Where a detour may go: the terrain's extent (set from the scenario's terrain file, not
    /// configured), widened to hold the route.
    #[serde(skip)]
    pub bounds: Option<crate::route::search::Region>,
}

impl Default for ReplanConfig {
    fn default() -> Self {
        Self {
            look_ahead_m: 40.0,
            avoid: AvoidParams::default(),
            bounds: None,
        }
    }
}

impl ReplanConfig {
    pub fn validate(&self) -> Result<(), ReplanError> {
        if !(self.look_ahead_m.is_finite() && (1.0..=10_000.0).contains(&self.look_ahead_m)) {
            return Err(ReplanError::OutOfRange {
                field: "look_ahead_m",
                value: self.look_ahead_m,
                allowed: "1..=10000 m",
            });
        }
        self.avoid.validate()?;
        Ok(())
    }
}

/// What one update did.
#[derive(Debug, PartialEq)]
pub enum ReplanOutcome {
    /// No new obstacle in range.
    Unchanged,
    /// New obstacles were taken in; the route changed.
    Replanned { obstacles_in_route: usize },
    /// New obstacles were taken in but no detour could be planned; the route is unchanged and the
    /// caller must not drive on into them.
    Refused(AvoidError),
}

/// Online re-planner over a known obstacle map.
#[derive(Debug, Clone)]
pub struct Replanner {
    cfg: ReplanConfig,
    original: Path,
    obstacles: Vec<Obstacle>,
    taken: Vec<bool>,
    current: Path,
    replans: usize,
}

impl Replanner {
    pub fn new(
        original: Path,
        obstacles: Vec<Obstacle>,
        cfg: ReplanConfig,
    ) -> Result<Self, ReplanError> {
        cfg.validate()?;
        let taken = vec![false; obstacles.len()];
        Ok(Self {
            cfg,
            current: original.clone(),
            original,
            obstacles,
            taken,
            replans: 0,
        })
    }

    /// Starts over on `path` (the route as joined from a start beside it): the same obstacles,
    /// none taken yet.
    pub fn restart_on(&mut self, path: Path) {
        self.taken.iter_mut().for_each(|t| *t = false);
        self.current = path.clone();
        self.original = path;
    }

    /// The route to follow now.
    pub fn path(&self) -> &Path {
        &self.current
    }

    pub fn obstacles(&self) -> &[Obstacle] {
        &self.obstacles
    }

    /// Number of times the route changed.
    pub fn replans(&self) -> usize {
        self.replans
    }

    /// Takes in the obstacles within look-ahead of `vehicle` and re-plans if any are new.
    pub fn update(&mut self, vehicle: &Pose) -> ReplanOutcome {
        let mut new = false;
        for (o, taken) in self.obstacles.iter().zip(self.taken.iter_mut()) {
            let gap = (o.centre_x_m - vehicle.x_m).hypot(o.centre_y_m - vehicle.y_m) - o.radius_m;
            if !*taken && gap <= self.cfg.look_ahead_m {
                *taken = true;
                new = true;
            }
        }
        if !new {
            return ReplanOutcome::Unchanged;
        }
        let known: Vec<Obstacle> = self
            .obstacles
            .iter()
            .zip(&self.taken)
            .filter(|(_, t)| **t)
            .map(|(o, _)| o.clone())
            .collect();
        match plan_within(&self.original, &known, &self.cfg.avoid, self.cfg.bounds) {
            Ok(r) => {
                tracing::info!(
                    obstacles = known.len(),
                    detours = r.detours.len(),
                    length_m = r.path.length_m(),
                    "route re-planned around obstacles"
                );
                self.current = r.path;
                self.replans += 1;
                ReplanOutcome::Replanned {
                    obstacles_in_route: known.len(),
                }
            }
            Err(e) => {
                tracing::error!(error = %e, "no detour possible");
                ReplanOutcome::Refused(e)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::route::path::Segment;

    fn case1() -> Path {
        Path::new(
            Pose::default(),
            vec![
                Segment::Line { length_m: 34.0 },
                Segment::Arc {
                    radius_m: 10.0,
                    angle_deg: 180.0,
                },
                Segment::Line { length_m: 34.0 },
            ],
        )
        .unwrap()
    }

    #[test]
    fn obstacle_is_taken_in_only_within_look_ahead() {
        let mound = Obstacle::circle(17.0, 0.5, 3.9);
        let cfg = ReplanConfig {
            look_ahead_m: 10.0,
            ..ReplanConfig::default()
        };
        let mut r = Replanner::new(case1(), vec![mound], cfg).unwrap();
        assert_eq!(
            r.update(&Pose::new(0.0, 0.0, 0.0)),
            ReplanOutcome::Unchanged
        );
        assert_eq!(r.path(), &case1());
        match r.update(&Pose::new(4.0, 0.0, 0.0)) {
            ReplanOutcome::Replanned { obstacles_in_route } => assert_eq!(obstacles_in_route, 1),
            other => panic!("{other:?}"),
        }
        assert!(r.path().length_m() > case1().length_m() + 1.0);
        // The prefix before the detour is untouched.
        for s in [0.0, 2.0, 5.0] {
            assert!(r.path().pose_at(s).distance_to(&case1().pose_at(s)) < 1e-9);
        }
        assert_eq!(
            r.update(&Pose::new(5.0, 0.0, 0.0)),
            ReplanOutcome::Unchanged
        );
        assert_eq!(r.replans(), 1);
    }

    #[test]
    fn obstacle_on_the_turn_is_searched_around() {
        let on_turn = Obstacle::circle(44.0, 10.0, 2.0);
        let mut r = Replanner::new(case1(), vec![on_turn], ReplanConfig::default()).unwrap();
        assert!(matches!(
            r.update(&Pose::new(20.0, 0.0, 0.0)),
            ReplanOutcome::Replanned { .. }
        ));
        let c = crate::route::obstacle::Circle {
            x_m: 44.0,
            y_m: 10.0,
            radius_m: 2.0 + ReplanConfig::default().avoid.inflation_m(),
        };
        let (cl, _, _) = crate::route::avoid::sampled_clearance(r.path(), &[c], 0.05).unwrap();
        assert!(cl >= -1e-6, "{cl}");
    }

    #[test]
    fn bad_look_ahead_names_the_field() {
        let cfg = ReplanConfig {
            look_ahead_m: 0.0,
            ..ReplanConfig::default()
        };
        let e = Replanner::new(case1(), vec![], cfg)
            .unwrap_err()
            .to_string();
        assert!(e.contains("look_ahead_m") && e.contains("1..=10000"), "{e}");
    }
}
