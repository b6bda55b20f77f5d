//! The reference gait: MyoSuite's `sample_gait_cycle.csv` resampled to a stated cycle period.
//!
//! The paper tracks CMU clip 02_01 (133 frames at 120 Hz, one gait cycle of 1.108 s at about
//! 1.187 m/s), which cannot be fetched here. The CSV shipped with myosuite 3.0.0 holds one gait
//! cycle as 247 rows without a time column: hip flexion/adduction/rotation L/R, knee L/R, ankle L/R
//! (right-leg columns named `osl_*` after MyoSuite's prosthesis model), pelvis Euler angles and
//! velocity, and L/R foot positions relative to the pelvis.
//!
//! What bppo does with it (see `docs/myoleg.md`):
//! - rows are equally spaced samples of one periodic cycle: row `i` is phase `i / 247`; the
//!   cycle period defaults to 133 / 120 s (the paper's clip) and the phase is linearly
//!   interpolated between rows, wrapping from the last row to the first;
//! - subtalar and mtp angles (absent from the CSV) have target 0 (the standing keyframe has
//!   -0.0012 and -0.0001 rad there);
//! - the end-effector targets e* are *not* the CSV's foot columns, whose frame does not match this
//!   skeleton (forward kinematics of the CSV joint angles differs from them by up to 0.2 m and has
//!   the opposite lateral sign); e* is the forward kinematics of this skeleton posed at the
//!   reference joint angles and the CSV pelvis orientation, expressed in the pelvis heading frame
//!   exactly as the live end effectors are;
//! - reference joint velocities (only used by the optional velocity term) are periodic central
//!   differences of the rows at the stated period.

use std::path::Path;

use crate::error::{Result, TaskError};
use mujoco_rs::prelude::*;

use super::{END_EFFECTOR_BODIES, heading_frame_offset, impose_joint_couplings};

/// CSV column for each tracked joint, in [`TRACKED_JOINTS`] order; `None`: no column (target 0).
const CSV_COLUMN_OF_TRACKED: [Option<&str>; 14] = [
    Some("hip_flexion_l"),
    Some("hip_adduction_l"),
    Some("hip_rotation_l"),
    Some("knee_angle_l"),
    Some("ankle_angle_l"),
    None,
    None,
    Some("hip_flexion_r"),
    Some("hip_adduction_r"),
    Some("hip_rotation_r"),
    Some("osl_knee_angle_r"),
    Some("osl_ankle_angle_r"),
    None,
    None,
];

/// The paper's clip: 133 frames at 120 Hz.
pub const DEFAULT_CYCLE_PERIOD: f64 = 133.0 / 120.0;

/// One gait cycle sampled at `rows` equally spaced phases.
#[derive(Clone, Debug)]
pub struct ReferenceGait {
    /// Seconds per cycle.
    pub period: f64,
    /// `[row][joint]`, tracked joints in [`TRACKED_JOINTS`] order.
    q: Vec<[f64; 14]>,
    /// `[row][joint]`, rad/s at `period`.
    qdot: Vec<[f64; 14]>,
    /// `[row][ee * 3 + axis]`, metres in the pelvis heading frame.
    ee: Vec<[f64; 6]>,
    /// `[row]`: CSV pelvis roll, pitch, yaw (myosuite's `intrinsic_euler2quat` convention).
    pelvis_euler: Vec<[f64; 3]>,
    /// `[row]`: CSV pelvis velocity, heading frame (x forward), m/s.
    pelvis_vel: Vec<[f64; 3]>,
}

/// Reference values at one instant.
#[derive(Clone, Copy, Debug, Default)]
pub struct ReferenceFrame {
    pub phase: f64,
    pub q: [f64; 14],
    pub qdot: [f64; 14],
    pub ee: [f64; 6],
    pub pelvis_euler: [f64; 3],
    pub pelvis_vel: [f64; 3],
}

/// Parsed CSV: header and rows.
fn read_csv(path: &Path) -> Result<(Vec<String>, Vec<Vec<f64>>)> {
    let text = std::fs::read_to_string(path).map_err(|e| TaskError::io(path, e))?;
    let mut lines = text.lines().filter(|l| !l.trim().is_empty());
    let header: Vec<String> = lines
        .next()
        .ok_or_else(|| TaskError::Reference("empty gait CSV".into()))?
        .split(',')
        .map(|s| s.trim().to_string())
        .collect();
    let mut rows = Vec::new();
    for (i, line) in lines.enumerate() {
        let row: Vec<f64> = line
            .split(',')
            .map(|s| s.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|e| TaskError::Reference(format!("{} row {}: not a number ({e})", path.display(), i + 2)))?;
        if row.len() != header.len() {
            return Err(TaskError::Reference(format!(
                "{} row {} has {} columns, expected {}",
                path.display(),
                i + 2,
                row.len(),
                header.len()
            )));
        }
        rows.push(row);
    }
    if rows.len() < 3 {
        return Err(TaskError::Reference(format!("{}: {} rows, expected one gait cycle", path.display(), rows.len())));
    }
    Ok((header, rows))
}

/// MyoSuite's `intrinsic_euler2quat` (which is extrinsic x-y-z, scipy "xyz"), `[w, x, y, z]`.
pub fn myosuite_euler_to_quat(roll: f64, pitch: f64, yaw: f64) -> [f64; 4] {
    let (sr, cr) = (0.5 * roll).sin_cos();
    let (sp, cp) = (0.5 * pitch).sin_cos();
    let (sy, cy) = (0.5 * yaw).sin_cos();
    [cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy]
}

impl ReferenceGait {
    /// Reads the CSV and computes e* by forward kinematics on `model` (any MyoLeg variant: only
    /// kinematics is used). `tracked_qpos` are the qpos addresses of [`TRACKED_JOINTS`](super::TRACKED_JOINTS).
    pub fn load(csv: &Path, model: &MjModel, tracked_qpos: &[usize; 14], period: f64) -> Result<Self> {
        if !(period.is_finite() && period > 0.0) {
            return Err(TaskError::Reference(format!("cycle-period {period} is not a positive number of seconds")));
        }
        let (header, rows) = read_csv(csv)?;
        let col = |name: &str| -> Result<usize> {
            header
                .iter()
                .position(|h| h == name)
                .ok_or_else(|| TaskError::Reference(format!("{} has no column {name}", csv.display())))
        };
        let tracked_cols: Vec<Option<usize>> =
            CSV_COLUMN_OF_TRACKED.iter().map(|c| c.map(col).transpose()).collect::<Result<_>>()?;
        let (roll, pitch, yaw) = (col("pelvis_euler_roll")?, col("pelvis_euler_pitch")?, col("pelvis_euler_yaw")?);
        let vel = [col("pelvis_vel_X")?, col("pelvis_vel_Y")?, col("pelvis_vel_Z")?];
        let pelvis_euler: Vec<[f64; 3]> = rows.iter().map(|r| [r[roll], r[pitch], r[yaw]]).collect();
        let pelvis_vel: Vec<[f64; 3]> = rows.iter().map(|r| vel.map(|c| r[c])).collect();

        let n = rows.len();
        let q: Vec<[f64; 14]> =
            rows.iter().map(|r| std::array::from_fn(|j| tracked_cols[j].map_or(0.0, |c| r[c]))).collect();
        let dt = period / n as f64;
        let qdot: Vec<[f64; 14]> = (0..n)
            .map(|i| {
                let (prev, next) = (&q[(i + n - 1) % n], &q[(i + 1) % n]);
                std::array::from_fn(|j| (next[j] - prev[j]) / (2.0 * dt))
            })
            .collect();

        let ee_ids: Vec<usize> = END_EFFECTOR_BODIES
            .iter()
            .map(|b| {
                model.name_to_id(MjtObjBase::mjOBJ_BODY, b).ok_or_else(|| TaskError::Reference(format!("no body {b}")))
            })
            .collect::<Result<_>>()?;
        let pelvis = model
            .name_to_id(MjtObjBase::mjOBJ_BODY, "pelvis")
            .ok_or_else(|| TaskError::Reference("no body pelvis".into()))?;
        let root = model
            .name_to_id(MjtObjBase::mjOBJ_BODY, "root")
            .ok_or_else(|| TaskError::Reference("no body root".into()))?;
        let mut data = MjData::new(model);
        let mut ee = Vec::with_capacity(n);
        for (i, r) in rows.iter().enumerate() {
            data.reset_keyframe(0).map_err(|e| TaskError::Reference(format!("keyframe 0: {e}")))?;
            {
                let qpos = data.qpos_mut();
                for (j, &adr) in tracked_qpos.iter().enumerate() {
                    qpos[adr] = q[i][j];
                }
                qpos[3..7].copy_from_slice(&myosuite_euler_to_quat(r[roll], r[pitch], r[yaw]));
            }
            impose_joint_couplings(model, data.qpos_mut());
            data.kinematics();
            let mut e = [0.0; 6];
            for (k, &b) in ee_ids.iter().enumerate() {
                let off = heading_frame_offset(&data.xmat()[root], &data.xpos()[pelvis], &data.xpos()[b]);
                e[3 * k..3 * k + 3].copy_from_slice(&off);
            }
            ee.push(e);
        }
        Ok(Self { period, q, qdot, ee, pelvis_euler, pelvis_vel })
    }

    pub fn rows(&self) -> usize {
        self.q.len()
    }

    /// Reference at time `t` seconds of the cycle (phase `t / period` modulo 1).
    pub fn at(&self, t: f64) -> ReferenceFrame {
        self.at_phase(t / self.period)
    }

    /// Reference at `phase` (modulo 1), linear between rows, wrapping from the last to the first.
    pub fn at_phase(&self, phase: f64) -> ReferenceFrame {
        let phase = phase.rem_euclid(1.0);
        let n = self.q.len();
        let x = phase * n as f64;
        let i0 = (x.floor() as usize).min(n - 1);
        let w = x - i0 as f64;
        let i1 = (i0 + 1) % n;
        let lerp = |a: f64, b: f64| a + w * (b - a);
        ReferenceFrame {
            phase,
            q: std::array::from_fn(|j| lerp(self.q[i0][j], self.q[i1][j])),
            qdot: std::array::from_fn(|j| lerp(self.qdot[i0][j], self.qdot[i1][j])),
            ee: std::array::from_fn(|j| lerp(self.ee[i0][j], self.ee[i1][j])),
            pelvis_euler: std::array::from_fn(|j| lerp(self.pelvis_euler[i0][j], self.pelvis_euler[i1][j])),
            pelvis_vel: std::array::from_fn(|j| lerp(self.pelvis_vel[i0][j], self.pelvis_vel[i1][j])),
        }
    }

    /// Row `i` of the e* table (for tests).
    pub fn ee_row(&self, i: usize) -> [f64; 6] {
        self.ee[i]
    }

    /// Row `i` of the q* table (for tests).
    pub fn q_row(&self, i: usize) -> [f64; 14] {
        self.q[i]
    }
}
