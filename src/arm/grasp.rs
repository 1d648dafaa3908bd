//! Grasp planning: from an object's pose on the table to the joint targets of
//! a pick (approach above, grasp, lift) and a place (approach, release, lift).
//!
//! The OWI has no wrist roll: with the gripper pointing down the fingers close
//! across the arm's radial direction, so an elongated object can only be
//! gripped across its width when its long axis is close to radial. The
//! deviation is taken modulo the class's symmetry (at most 180 degrees, since
//! an axis is an axis) and must be within the configured tolerance.

use std::f64::consts::PI;

use nalgebra::Point3;
use serde::Serialize;

use super::Joints;
use super::kinematics::{ArmModel, IkError, IkSolution};
use crate::domain::{GraspConfig, ObjectClass, Range, Workspace};

/// An object's pose on the table.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ObjectPose {
    /// centre (table frame, cm)
    pub x_cm: f64,
    pub y_cm: f64,
    /// direction of the long axis in the table frame (rad, CCW from table +x)
    pub angle_rad: f64,
}

/// Why a pick or place cannot be planned.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GraspError {
    #[error(
        "grasp angle infeasible: long axis is {deviation_deg:.1} deg from radial, tolerance {tolerance_deg:.1} deg (no wrist roll)"
    )]
    AngleInfeasible {
        deviation_deg: f64,
        tolerance_deg: f64,
    },
    #[error(
        "grasp infeasible: turned {deviation_deg:.1} deg off radial the object is {across_cm:.2} cm across the fingers, more than the {max_open_cm:.1} cm opening allows with the margin"
    )]
    TooWide {
        across_cm: f64,
        deviation_deg: f64,
        max_open_cm: f64,
    },
    #[error("object at ({x_cm:.1}, {y_cm:.1}) cm is outside the workspace")]
    OutsideWorkspace { x_cm: f64, y_cm: f64 },
    #[error("{stage}: {source}")]
    Unreachable {
        stage: &'static str,
        #[source]
        source: IkError,
    },
}

/// Joint targets of one pick or place, in the order they are visited.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct GraspPlan {
    /// above the grip point, gripper open
    pub approach: Joints,
    /// at the grip point, gripper open
    pub at: Joints,
    /// at the grip point, gripper closed (pick) or opened (place)
    pub actuated: Joints,
    /// lifted back to the approach height, gripper as actuated
    pub lift: Joints,
    /// tip target of the grip point (table frame, cm)
    pub grip_point_cm: [f64; 3],
    /// long axis deviation from radial (rad), after symmetry
    pub deviation_rad: f64,
    /// whether any of the poses needed a relaxed pitch
    pub relaxed: bool,
}

/// Deviation of an axis direction from the radial direction, folded by the
/// class symmetry: result in [0, fold/2], fold = min(symmetry, 180 deg).
pub fn axis_deviation(axis_rad: f64, radial_rad: f64, symmetry_rad: f64) -> f64 {
    let fold = symmetry_rad.min(PI);
    let d = (axis_rad - radial_rad).rem_euclid(fold);
    d.min(fold - d)
}

/// How wide an object of `class` is across the fingers when its long axis
/// is `deviation_rad` off radial (cm): the grip width grows with the
/// deviation as the long side turns across the fingers.
pub fn across_cm(class: &ObjectClass, deviation_rad: f64) -> f64 {
    let d = deviation_rad.abs();
    class.grip_width_cm * d.cos() + class.length_cm * d.sin()
}

/// Check a grasp's angle feasibility; returns the deviation (rad).
pub fn check_angle(
    model: &ArmModel,
    grasp: &GraspConfig,
    class: &ObjectClass,
    pose: &ObjectPose,
) -> Result<f64, GraspError> {
    let radial = model.radial_dir_table(pose.x_cm, pose.y_cm);
    let dev = axis_deviation(pose.angle_rad, radial, class.symmetry_rad);
    if dev > grasp.angle_tolerance_rad {
        return Err(GraspError::AngleInfeasible {
            deviation_deg: dev.to_degrees(),
            tolerance_deg: grasp.angle_tolerance_rad.to_degrees(),
        });
    }
    Ok(dev)
}

/// Check that the object, turned `dev` off radial, fits the open gripper
/// with the margin.
/// Whether a part of `class` turned `dev` from radial fits the opening with
/// the grip margin.
pub fn check_fits(
    grasp: &GraspConfig,
    gripper_cm: Range,
    class: &ObjectClass,
    dev: f64,
) -> Result<(), GraspError> {
    let across = across_cm(class, dev);
    if across + grasp.grip_margin_cm > gripper_cm.max {
        return Err(GraspError::TooWide {
            across_cm: across,
            deviation_deg: dev.to_degrees(),
            max_open_cm: gripper_cm.max,
        });
    }
    Ok(())
}

/// Plans picks and places for one cell.
#[derive(Debug, Clone)]
pub struct GraspPlanner {
    pub model: ArmModel,
    pub grasp: GraspConfig,
    pub workspace: Workspace,
    pub gripper_cm: Range,
    pub place_cm: [f64; 2],
}

impl GraspPlanner {
    fn ik(&self, stage: &'static str, p: Point3<f64>) -> Result<IkSolution, GraspError> {
        self.model
            .ik_table(p, self.grasp.pitch_preferred_rad)
            .map_err(|source| GraspError::Unreachable { stage, source })
    }

    /// Opening for a class lying `deviation_rad` off radial: its extent
    /// across the fingers plus the margin and the extra, within the gripper's range.
    pub fn open_cm(&self, class: &ObjectClass, deviation_rad: f64) -> f64 {
        (across_cm(class, deviation_rad) + self.grasp.grip_margin_cm + self.grasp.open_extra_cm)
            .clamp(self.gripper_cm.min, self.gripper_cm.max)
    }

    /// Closing target for a class: a little narrower than the object so the
    /// fingers press on it (the motor stalls against the part, as on the arm).
    pub fn closed_cm(&self, class: &ObjectClass) -> f64 {
        (class.grip_width_cm - 0.3).max(self.gripper_cm.min)
    }

    fn plan_at(
        &self,
        grip: [f64; 3],
        open: f64,
        actuated_cm: f64,
        deviation_rad: f64,
        stages: [&'static str; 2],
    ) -> Result<GraspPlan, GraspError> {
        let [x, y, z_grip] = grip;
        let up = self.ik(
            stages[0],
            Point3::new(x, y, z_grip + self.grasp.approach_height_cm),
        )?;
        let at = self.ik(stages[1], Point3::new(x, y, z_grip))?;
        let with = |s: &IkSolution, g: f64| Joints {
            gripper_cm: g,
            ..s.joints
        };
        Ok(GraspPlan {
            approach: with(&up, open),
            at: with(&at, open),
            actuated: with(&at, actuated_cm),
            lift: with(&up, actuated_cm),
            grip_point_cm: [x, y, z_grip],
            deviation_rad,
            relaxed: up.relaxed || at.relaxed,
        })
    }

    /// Plan the pick of an object of `class` at `pose`.
    pub fn plan_pick(
        &self,
        class: &ObjectClass,
        pose: &ObjectPose,
    ) -> Result<GraspPlan, GraspError> {
        if !(self.workspace.x_cm.contains(pose.x_cm) && self.workspace.y_cm.contains(pose.y_cm)) {
            return Err(GraspError::OutsideWorkspace {
                x_cm: pose.x_cm,
                y_cm: pose.y_cm,
            });
        }
        let dev = check_angle(&self.model, &self.grasp, class, pose)?;
        check_fits(&self.grasp, self.gripper_cm, class, dev)?;
        let z = self.grasp.grip_height_cm.min(class.height_cm * 0.5);
        self.plan_at(
            [pose.x_cm, pose.y_cm, z],
            self.open_cm(class, dev),
            self.closed_cm(class),
            dev,
            ["pick approach", "pick grasp"],
        )
    }

    /// Plan the place of an object of `class` at the configured place spot.
    pub fn plan_place(&self, class: &ObjectClass) -> Result<GraspPlan, GraspError> {
        let [x, y] = self.place_cm;
        let z = class.height_cm * 0.5 + 0.2;
        self.plan_at(
            [x, y, z],
            self.closed_cm(class),
            self.open_cm(class, 0.0),
            0.0,
            ["place approach", "place release"],
        )
    }
}
