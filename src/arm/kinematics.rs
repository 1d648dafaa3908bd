//! Forward and inverse kinematics of the OWI arm.
//!
//! The arm is a base yaw followed by a planar three-link chain (shoulder,
//! elbow, wrist) in the vertical plane the base points into. Inverse
//! kinematics is analytic: base yaw from the target's direction, the wrist
//! point from the approach pitch, then the two-link problem for shoulder and
//! elbow; the wrist closes the pitch. When the preferred pitch (straight down)
//! cannot be reached, the pitch is relaxed step by step within the configured
//! range, and every solution is checked against the joint limits, the table
//! surface and the keep-out zones before it is returned.

use std::f64::consts::PI;

use nalgebra::{Point3, Vector3};
use serde::Serialize;

use super::Joints;
use crate::domain::{Geometry, JointLimits, Keepout, TableToBase};

/// Names of the rotary joints, in motor order.
pub const JOINT_NAMES: [&str; 4] = ["base", "shoulder", "elbow", "wrist"];

/// Why a tip position cannot be reached.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IkError {
    #[error(
        "out of reach: wrist point is {distance_cm:.2} cm from the shoulder, reach is {min_cm:.2} - {reach_cm:.2} cm"
    )]
    OutOfReach {
        distance_cm: f64,
        min_cm: f64,
        reach_cm: f64,
    },
    #[error(
        "joint limit: {joint} would be {angle_deg:.1} deg, limit [{min_deg:.1}, {max_deg:.1}] deg"
    )]
    JointLimit {
        joint: &'static str,
        angle_deg: f64,
        min_deg: f64,
        max_deg: f64,
    },
    #[error("the {link} would be {z_cm:.2} cm below the table surface")]
    BelowTable { link: &'static str, z_cm: f64 },
    #[error("target lies in keep-out zone `{zone}`")]
    Keepout { zone: String },
    #[error("target is not a finite position")]
    NotFinite,
}

/// A tip target may lie this far below the table surface (cm): a grasp
/// aims a little into the table so that the table, not dead reckoning,
/// decides how low the fingers end (the joints stall there, the gear
/// clutch slips).
pub const MAX_PRESS_CM: f64 = 0.5;

/// Radius of a finger of the body model (cm).
pub const FINGER_RADIUS_CM: f64 = 0.45;

/// Gripper tip position and approach pitch.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TipPose {
    /// tip position (cm)
    pub tip_cm: [f64; 3],
    /// approach pitch (rad), straight down = -pi/2
    pub pitch_rad: f64,
}

/// A solution of the inverse kinematics.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct IkSolution {
    pub joints: Joints,
    /// pitch actually used (rad)
    pub pitch_rad: f64,
    /// true when the preferred pitch had to be relaxed
    pub relaxed: bool,
    pub elbow_up: bool,
}

/// The arm's geometry, limits and placement on the table: everything the
/// kinematics needs, copied out of the cell config.
#[derive(Debug, Clone, PartialEq)]
pub struct ArmModel {
    pub geometry: Geometry,
    pub limits: JointLimits,
    pub table: TableToBase,
    pub keepout: Vec<Keepout>,
    /// pitch relaxation range (rad) either side of the preferred pitch
    pub pitch_relax_rad: f64,
}

/// Step of the pitch search (rad).
const PITCH_STEP_RAD: f64 = 0.25 * PI / 180.0;

impl ArmModel {
    /// Table frame (cm) -> arm base frame (cm).
    pub fn table_to_base(&self, p: Point3<f64>) -> Point3<f64> {
        let (s, c) = self.table.base_yaw_rad.sin_cos();
        let dx = p.x - self.table.base_x_cm;
        let dy = p.y - self.table.base_y_cm;
        Point3::new(c * dx + s * dy, -s * dx + c * dy, p.z)
    }

    /// Arm base frame (cm) -> table frame (cm).
    pub fn base_to_table(&self, p: Point3<f64>) -> Point3<f64> {
        let (s, c) = self.table.base_yaw_rad.sin_cos();
        Point3::new(
            self.table.base_x_cm + c * p.x - s * p.y,
            self.table.base_y_cm + s * p.x + c * p.y,
            p.z,
        )
    }

    /// Points of the chain in the arm's vertical plane: (radial cm, z cm) of
    /// shoulder, elbow, wrist and tip.
    pub fn planar_chain(&self, j: &Joints) -> [(f64, f64); 4] {
        let g = &self.geometry;
        let s = (g.shoulder_offset_cm, g.shoulder_height_cm);
        let a1 = j.shoulder_rad;
        let a2 = a1 + j.elbow_rad;
        let a3 = a2 + j.wrist_rad;
        let e = (
            s.0 + g.upper_arm_cm * a1.cos(),
            s.1 + g.upper_arm_cm * a1.sin(),
        );
        let w = (e.0 + g.forearm_cm * a2.cos(), e.1 + g.forearm_cm * a2.sin());
        let t = (w.0 + g.gripper_cm * a3.cos(), w.1 + g.gripper_cm * a3.sin());
        [s, e, w, t]
    }

    /// Centre of the gripper marker (table frame, cm): `offset_cm` from the
    /// wrist axis along the gripper axis, on the side away from the fingers
    /// (straight above the tip when the gripper points down).
    pub fn marker_table(&self, j: &Joints, offset_cm: f64) -> [f64; 3] {
        let [_, _, w, t] = self.planar_chain(j);
        let (dr, dz) = (w.0 - t.0, w.1 - t.1);
        let len = dr.hypot(dz).max(1e-9);
        let r = w.0 + dr / len * offset_cm;
        let z = w.1 + dz / len * offset_cm;
        let (sb, cb) = j.base_rad.sin_cos();
        let p = self.base_to_table(Point3::new(r * cb, r * sb, z));
        [p.x, p.y, p.z]
    }

    /// The arm's body as capsules (ends in the table frame, radius cm):
    /// base column, upper arm, forearm and the two fingers either side of
    /// the wrist-tip line, opened `j.gripper_cm`. The simulated camera draws
    /// these; the marker calibration checks its line of sight against them.
    pub fn body_capsules(&self, j: &Joints) -> Vec<(Vector3<f64>, Vector3<f64>, f64)> {
        let (pts, left) = self.chain_table(j);
        let side = left * self.finger_spread_cm(j);
        vec![
            (self.table_point(j, (0.0, 0.0)), pts[0], 3.5),
            (pts[0], pts[1], 1.6),
            (pts[1], pts[2], 1.4),
            (pts[2], pts[3] + side, FINGER_RADIUS_CM),
            (pts[2], pts[3] - side, FINGER_RADIUS_CM),
        ]
    }

    /// Centre of the finger marker (table frame, cm): a ball of `radius_cm`
    /// on the outside of the left finger (looking out along the arm),
    /// [`crate::domain::FINGER_MARKER_AT`] of the way from the wrist to the
    /// fingertip. It moves sideways by that fraction of half the gripper's
    /// opening.
    pub fn finger_marker_table(&self, j: &Joints, radius_cm: f64) -> [f64; 3] {
        let (pts, left) = self.chain_table(j);
        let tip = pts[3] + left * self.finger_spread_cm(j);
        let at = crate::domain::FINGER_MARKER_AT;
        let p = pts[2] + (tip - pts[2]) * at + left * (FINGER_RADIUS_CM + radius_cm);
        [p.x, p.y, p.z]
    }

    /// How far each fingertip stands from the wrist-tip line (cm).
    fn finger_spread_cm(&self, j: &Joints) -> f64 {
        (j.gripper_cm / 2.0 + 0.3).max(0.3)
    }

    /// A point of the arm's vertical plane (radial cm, z cm) in the table
    /// frame.
    fn table_point(&self, j: &Joints, (r, z): (f64, f64)) -> Vector3<f64> {
        let (sb, cb) = j.base_rad.sin_cos();
        let p = self.base_to_table(Point3::new(r * cb, r * sb, z));
        Vector3::new(p.x, p.y, p.z)
    }

    /// Shoulder, elbow, wrist and tip in the table frame, and the table's
    /// horizontal unit vector to the arm's left.
    fn chain_table(&self, j: &Joints) -> ([Vector3<f64>; 4], Vector3<f64>) {
        let (sb, cb) = j.base_rad.sin_cos();
        let pts = self.planar_chain(j).map(|q| self.table_point(j, q));
        let o = self.base_to_table(Point3::origin());
        let q = self.base_to_table(Point3::new(-sb, cb, 0.0));
        (pts, Vector3::new(q.x - o.x, q.y - o.y, 0.0))
    }

    /// Forward kinematics in the arm base frame.
    pub fn fk_base(&self, j: &Joints) -> TipPose {
        let [_, _, _, (r, z)] = self.planar_chain(j);
        let (sb, cb) = j.base_rad.sin_cos();
        TipPose {
            tip_cm: [r * cb, r * sb, z],
            pitch_rad: j.pitch_rad(),
        }
    }

    /// Forward kinematics in the table frame.
    pub fn fk_table(&self, j: &Joints) -> TipPose {
        let b = self.fk_base(j);
        let p = self.base_to_table(Point3::new(b.tip_cm[0], b.tip_cm[1], b.tip_cm[2]));
        TipPose {
            tip_cm: [p.x, p.y, p.z],
            pitch_rad: b.pitch_rad,
        }
    }

    /// The keep-out zone containing a table-frame point, if any.
    pub fn keepout_at(&self, p: Point3<f64>) -> Option<&Keepout> {
        self.keepout
            .iter()
            .find(|k| k.x_cm.contains(p.x) && k.y_cm.contains(p.y) && k.z_cm.contains(p.z))
    }

    /// Check joint limits of the rotary joints.
    pub fn check_limits(&self, j: &Joints) -> Result<(), IkError> {
        let a = [j.base_rad, j.shoulder_rad, j.elbow_rad, j.wrist_rad];
        for (i, &v) in a.iter().enumerate() {
            let r = self.limits.rotary_rad[i];
            // a hair of tolerance for values that were computed at the limit
            if v < r.min - 1e-9 || v > r.max + 1e-9 {
                return Err(IkError::JointLimit {
                    joint: JOINT_NAMES[i],
                    angle_deg: v.to_degrees(),
                    min_deg: r.min.to_degrees(),
                    max_deg: r.max.to_degrees(),
                });
            }
        }
        Ok(())
    }

    /// Solve for one pitch and one elbow branch, in the arm base frame.
    fn solve_planar(
        &self,
        base_rad: f64,
        r: f64,
        z: f64,
        pitch: f64,
        elbow_up: bool,
    ) -> Result<Joints, IkError> {
        let g = &self.geometry;
        let rw = r - g.gripper_cm * pitch.cos();
        let zw = z - g.gripper_cm * pitch.sin();
        let dx = rw - g.shoulder_offset_cm;
        let dz = zw - g.shoulder_height_cm;
        let d2 = dx * dx + dz * dz;
        let d = d2.sqrt();
        let (l1, l2) = (g.upper_arm_cm, g.forearm_cm);
        let reach = l1 + l2;
        let min = (l1 - l2).abs();
        if d > reach + 1e-12 || d < min - 1e-12 {
            return Err(IkError::OutOfReach {
                distance_cm: d,
                min_cm: min,
                reach_cm: reach,
            });
        }
        let c2 = ((d2 - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)).clamp(-1.0, 1.0);
        let mut e = c2.acos();
        if elbow_up {
            e = -e;
        }
        let shoulder = dz.atan2(dx) - (l2 * e.sin()).atan2(l1 + l2 * e.cos());
        let shoulder = wrap_pi(shoulder);
        let wrist = wrap_pi(pitch - shoulder - e);
        let j = Joints {
            base_rad,
            shoulder_rad: shoulder,
            elbow_rad: e,
            wrist_rad: wrist,
            gripper_cm: 0.0,
        };
        self.check_limits(&j)?;
        let chain = self.planar_chain(&j);
        for (name, (_, zc)) in ["elbow", "wrist"].iter().zip([chain[1], chain[2]]) {
            if zc < 0.0 {
                return Err(IkError::BelowTable {
                    link: name,
                    z_cm: -zc,
                });
            }
        }
        Ok(j)
    }

    /// Inverse kinematics for a tip position in the arm base frame with a
    /// preferred approach pitch (rad). The gripper field of the result is 0;
    /// the caller sets the opening.
    pub fn ik_base(&self, p: Point3<f64>, pitch_pref: f64) -> Result<IkSolution, IkError> {
        if !(p.x.is_finite() && p.y.is_finite() && p.z.is_finite() && pitch_pref.is_finite()) {
            return Err(IkError::NotFinite);
        }
        if p.z < -MAX_PRESS_CM {
            return Err(IkError::BelowTable {
                link: "tip",
                z_cm: -p.z,
            });
        }
        let r = (p.x * p.x + p.y * p.y).sqrt();
        let base = if r < 1e-9 { 0.0 } else { p.y.atan2(p.x) };
        {
            let lim = self.limits.rotary_rad[0];
            if !lim.contains(base) {
                return Err(IkError::JointLimit {
                    joint: "base",
                    angle_deg: base.to_degrees(),
                    min_deg: lim.min.to_degrees(),
                    max_deg: lim.max.to_degrees(),
                });
            }
        }
        let steps = (self.pitch_relax_rad / PITCH_STEP_RAD).round() as i64;
        let mut first_err: Option<IkError> = None;
        let mut limit_err: Option<IkError> = None;
        for elbow_up in [true, false] {
            for k in 0..=(2 * steps) {
                // 0, +1, -1, +2, -2 ... steps away from the preferred pitch
                let off = if k == 0 {
                    0.0
                } else if k % 2 == 1 {
                    ((k + 1) / 2) as f64 * PITCH_STEP_RAD
                } else {
                    -((k / 2) as f64) * PITCH_STEP_RAD
                };
                let off = off.clamp(-self.pitch_relax_rad, self.pitch_relax_rad);
                let pitch = pitch_pref + off;
                match self.solve_planar(base, r, p.z, pitch, elbow_up) {
                    Ok(joints) => {
                        return Ok(IkSolution {
                            joints,
                            pitch_rad: pitch,
                            relaxed: k != 0,
                            elbow_up,
                        });
                    }
                    Err(e) => {
                        if first_err.is_none() {
                            first_err = Some(e.clone());
                        }
                        if limit_err.is_none() && !matches!(e, IkError::OutOfReach { .. }) {
                            limit_err = Some(e);
                        }
                    }
                }
            }
        }
        // Prefer telling the user about a limit when some pitch was in reach.
        Err(limit_err.or(first_err).unwrap_or(IkError::NotFinite))
    }

    /// Inverse kinematics for a tip position in the table frame (cm) with a
    /// preferred approach pitch (rad); checks the keep-out zones first.
    pub fn ik_table(&self, p: Point3<f64>, pitch_pref: f64) -> Result<IkSolution, IkError> {
        if let Some(k) = self.keepout_at(p) {
            return Err(IkError::Keepout {
                zone: k.name.clone(),
            });
        }
        self.ik_base(self.table_to_base(p), pitch_pref)
    }

    /// Radial direction (table frame, rad) from the base axis to a table point.
    pub fn radial_dir_table(&self, x_cm: f64, y_cm: f64) -> f64 {
        (y_cm - self.table.base_y_cm).atan2(x_cm - self.table.base_x_cm)
    }

    /// Tip position of a joint set as a table-frame vector (for error sums).
    pub fn tip_table(&self, j: &Joints) -> Vector3<f64> {
        let t = self.fk_table(j).tip_cm;
        Vector3::new(t[0], t[1], t[2])
    }
}

/// Wrap an angle to (-pi, pi].
pub fn wrap_pi(a: f64) -> f64 {
    let mut a = a % (2.0 * PI);
    if a <= -PI {
        a += 2.0 * PI
    } else if a > PI {
        a -= 2.0 * PI
    }
    a
}

/// Closest distance between segments `p0-p1` and `q0-q1`.
pub fn segment_distance(
    p0: Vector3<f64>,
    p1: Vector3<f64>,
    q0: Vector3<f64>,
    q1: Vector3<f64>,
) -> f64 {
    segment_closest(p0, p1, q0, q1).0
}

/// Closest distance between segments `p0-p1` and `q0-q1`, and where along
/// each (0 at its first end, 1 at its second) the closest points lie.
pub fn segment_closest(
    p0: Vector3<f64>,
    p1: Vector3<f64>,
    q0: Vector3<f64>,
    q1: Vector3<f64>,
) -> (f64, f64, f64) {
    let d1 = p1 - p0;
    let d2 = q1 - q0;
    let r = p0 - q0;
    let (a, e, f) = (d1.dot(&d1), d2.dot(&d2), d2.dot(&r));
    let eps = 1e-12;
    let (s, t) = if a <= eps && e <= eps {
        (0.0, 0.0)
    } else if a <= eps {
        (0.0, (f / e).clamp(0.0, 1.0))
    } else {
        let c = d1.dot(&r);
        if e <= eps {
            ((-c / a).clamp(0.0, 1.0), 0.0)
        } else {
            let b = d1.dot(&d2);
            let denom = a * e - b * b;
            let mut s = if denom > eps {
                ((b * f - c * e) / denom).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let mut t = (b * s + f) / e;
            if t < 0.0 {
                t = 0.0;
                s = (-c / a).clamp(0.0, 1.0);
            } else if t > 1.0 {
                t = 1.0;
                s = ((b - c) / a).clamp(0.0, 1.0);
            }
            (s, t)
        }
    };
    (((p0 + d1 * s) - (q0 + d2 * t)).norm(), s, t)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn v(x: f64, y: f64, z: f64) -> Vector3<f64> {
        Vector3::new(x, y, z)
    }

    #[test]
    fn segment_distance_cases() {
        // crossing at right angles, 2 apart
        let d = segment_distance(
            v(-1.0, 0.0, 0.0),
            v(1.0, 0.0, 0.0),
            v(0.0, -1.0, 2.0),
            v(0.0, 1.0, 2.0),
        );
        assert!((d - 2.0).abs() < 1e-12, "{d}");
        // parallel, offset along their length: end to end
        let d = segment_distance(
            v(0.0, 0.0, 0.0),
            v(1.0, 0.0, 0.0),
            v(3.0, 1.0, 0.0),
            v(4.0, 1.0, 0.0),
        );
        assert!((d - 5f64.sqrt()).abs() < 1e-12, "{d}");
        // a point and a segment
        let d = segment_distance(
            v(0.5, 3.0, 0.0),
            v(0.5, 3.0, 0.0),
            v(0.0, 0.0, 0.0),
            v(1.0, 0.0, 0.0),
        );
        assert!((d - 3.0).abs() < 1e-12, "{d}");
        // touching
        let d = segment_distance(
            v(0.0, 0.0, 0.0),
            v(2.0, 2.0, 0.0),
            v(2.0, 0.0, 0.0),
            v(0.0, 2.0, 0.0),
        );
        assert!(d < 1e-12, "{d}");
    }
}
