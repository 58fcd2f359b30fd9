//! The preallocated workspace that evaluations write into.

use nalgebra::{Matrix3, Vector3};

use crate::model::Model;

/// Per-link results of the last evaluation, all in world axes. Allocated once by
/// [`Data::new`]; evaluations only overwrite it.
#[derive(Debug, Clone)]
pub struct Data {
    /// Link orientations (world from link).
    pub rot: Vec<Matrix3<f64>>,
    /// Link origin positions.
    pub pos: Vec<Vector3<f64>>,
    /// World axis of each link's parent joint (unused for fixed joints).
    pub axis: Vec<Vector3<f64>>,
    /// Angular velocities.
    pub omega: Vec<Vector3<f64>>,
    /// Linear velocities of the link origins.
    pub vel: Vec<Vector3<f64>>,
    /// Angular accelerations.
    pub alpha: Vec<Vector3<f64>>,
    /// Classical linear accelerations of the link origins (after [`crate::forward_velocities`]:
    /// at qdd = 0 and without gravity, i.e. Jd*qd).
    pub acc: Vec<Vector3<f64>>,
    pub(crate) force: Vec<Vector3<f64>>,
    pub(crate) moment: Vec<Vector3<f64>>,
}

impl Data {
    /// A workspace sized for `model`.
    pub fn new(model: &Model) -> Self {
        let n = model.nframes();
        let v = vec![Vector3::zeros(); n];
        Data {
            rot: vec![Matrix3::identity(); n],
            pos: v.clone(),
            axis: v.clone(),
            omega: v.clone(),
            vel: v.clone(),
            alpha: v.clone(),
            acc: v.clone(),
            force: v.clone(),
            moment: v,
        }
    }
}
