//! MuJoCo helpers shared by the tasks.

use mujoco_rs::wrappers::mj_statistic::MjWarningStat;

/// Sum of MuJoCo's warning counters. The counters only grow between resets, so an increase of the
/// sum across a control step means some warning (bad qpos/qvel/qacc/ctrl, where MuJoCo resets or
/// zeroes part of the state) fired during it: the tasks' instability signal, after dm_control's
/// `PhysicsError`.
pub(crate) fn warning_total(warnings: &[MjWarningStat]) -> i64 {
    warnings.iter().map(|w| w.number as i64).sum()
}
