//! Contours, poses and contour-following metrics: the geometry every other crate shares.
//!
//! No physics and no learning live here. Everything is in millimetres and degrees at the API
//! surface, in `f64`. A [`Contour`] is a closed, simple 2D boundary of an object region; the
//! simulator asks it "how deep is this point inside?", the servo loop asks it "how far along
//! the edge am I?", and the metrics ask it "how far is this trajectory from the edge?".

mod contour;
mod disk;
mod error;
mod pose;

pub use contour::{Aabb, BoundaryPoint, Contour};
pub use disk::Disk;
pub use error::ShapeError;
pub use pose::{wrap_deg, EdgePose, Pose2};

/// Re-exported so that users of this crate name the same nalgebra types.
pub use nalgebra::{Point2, Vector2};
