//! The drive model: what the joints' motors and gears add to the URDF's rigid bodies.
//!
//! A URDF holds link inertias only; a geared joint also has the reflected inertia of its rotor
//! (`armature`, added to the mass matrix diagonal), viscous friction (`damping`) and dry
//! friction (`friction`, MuJoCo's `frictionloss`). Without the armature the gram-scale Allegro
//! links (~1e-6 kg m^2) would be far stiffer than any sampled 1 kHz PD loop can hold
//! (`Kd * period / inertia` must stay below 2), which is not how the real geared hand behaves.
//!
//! Stated once here and used by both simulations: [`crate::SimulatedPlant`] and the MuJoCo
//! scene of `ngf_rt.sim` (through the bindings), so the two plants are the same robot.

use crate::model::Model;

/// Per-joint drive parameters, in the model's joint order.
#[derive(Clone, Debug, PartialEq)]
pub struct DriveModel {
    /// Reflected rotor inertia added to the mass matrix diagonal, kg m^2.
    pub armature: Vec<f64>,
    /// Viscous friction, N m s / rad.
    pub damping: Vec<f64>,
    /// Dry (Coulomb) friction, N m (MuJoCo's `frictionloss`).
    pub friction: Vec<f64>,
}

/// Arm joints of the 23-DOF reference robot: a harmonic drive's reflected rotor inertia
/// (kg m^2) and viscous friction (N m s / rad).
pub const REFERENCE_ARM: (f64, f64) = (0.5, 1.0);
/// Hand joints of the reference robot (the Allegro's geared servos).
pub const REFERENCE_HAND: (f64, f64) = (1e-3, 0.01);
/// Any other robot, every joint, until its profile says otherwise.
pub const GENERIC_JOINT: (f64, f64) = (0.01, 0.1);

impl DriveModel {
    /// The documented defaults: on the 23-DOF reference robot (iiwa7 + Allegro) armature
    /// 0.5 / 1e-3 kg m^2 and damping 1 / 0.01 N m s/rad on arm / hand joints; on any other robot
    /// 0.01 and 0.1 on every joint. Dry friction 0 everywhere.
    pub fn default_for(model: &Model) -> Self {
        let n = model.dof();
        let reference = n == 23 && model.joint_names[0] == "iiwa_joint_1";
        let per_joint = |i: usize| match (reference, i < 7) {
            (true, true) => REFERENCE_ARM,
            (true, false) => REFERENCE_HAND,
            (false, _) => GENERIC_JOINT,
        };
        DriveModel {
            armature: (0..n).map(|i| per_joint(i).0).collect(),
            damping: (0..n).map(|i| per_joint(i).1).collect(),
            friction: vec![0.0; n],
        }
    }

    /// Checks the lengths against `dof` and that every value is finite and >= 0; the message
    /// names the field and the joint index.
    pub fn validate(&self, dof: usize) -> Result<(), String> {
        for (name, v) in [
            ("armature", &self.armature),
            ("damping", &self.damping),
            ("friction", &self.friction),
        ] {
            if v.len() != dof {
                return Err(format!(
                    "drive {name} has {} values for {dof} joints",
                    v.len()
                ));
            }
            if let Some(i) = v.iter().position(|x| !(x.is_finite() && *x >= 0.0)) {
                return Err(format!(
                    "drive {name}[{i}] = {} must be finite and >= 0",
                    v[i]
                ));
            }
        }
        Ok(())
    }
}
