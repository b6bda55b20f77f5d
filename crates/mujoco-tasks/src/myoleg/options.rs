//! The options of `myoleg-walk`: actuation, muscle dynamics and time constants, the reset pose.

use super::*;

/// Which actuators the policy drives.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Actuation {
    Muscle,
    Motor,
}

/// Muscle-activation variants of the isolation battery (Table `tab:isolation`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MuscleDynamics {
    Filter,
    Override,
    SymmetricTau,
}

impl MuscleDynamics {
    /// The muscle time constants the variant's model has (`override` acts on the data each step).
    pub fn time_constants(self) -> MuscleTimeConstants {
        match self {
            Self::Filter | Self::Override => MuscleTimeConstants::Native,
            Self::SymmetricTau => MuscleTimeConstants::Symmetric,
        }
    }
}

/// The muscles' activation and deactivation time constants in the compiled model.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum MuscleTimeConstants {
    /// MyoSuite's: 10 ms activation, 40 ms deactivation.
    Native,
    /// Both [`SYMMETRIC_TAU`].
    Symmetric,
}

/// Where episodes start.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ResetPose {
    /// Reference-state initialisation: the skeleton posed and moving as the reference at a
    /// seed-drawn phase, feet on the floor.
    Reference,
    /// MyoSuite's standing keyframe 0 at rest, reference phase 0.
    Standing,
}

#[derive(Clone, Debug, PartialEq)]
pub struct MyoLegOptions {
    pub actuation: Actuation,
    pub muscle_dynamics: MuscleDynamics,
    /// `false` (default) reproduces the paper's r_v = 1.
    pub velocity_reward: bool,
    /// Seconds per reference gait cycle.
    pub cycle_period: f64,
    pub reset_pose: ResetPose,
}

impl Default for MyoLegOptions {
    fn default() -> Self {
        Self {
            actuation: Actuation::Muscle,
            muscle_dynamics: MuscleDynamics::Filter,
            velocity_reward: false,
            cycle_period: DEFAULT_CYCLE_PERIOD,
            reset_pose: ResetPose::Reference,
        }
    }
}

impl MyoLegOptions {
    pub const KEYS: [&str; 5] = ["actuation", "muscle-dynamics", "velocity-reward", "cycle-period", "reset-pose"];

    /// Parses task options (`actuation = "motor"`, ...); an unknown key or value is an error that
    /// names it and what was expected.
    pub fn from_options(options: &BTreeMap<String, String>) -> Result<Self> {
        let mut out = Self::default();
        for (key, value) in options {
            match key.as_str() {
                "actuation" => {
                    out.actuation = match value.as_str() {
                        "muscle" => Actuation::Muscle,
                        "motor" => Actuation::Motor,
                        v => {
                            return Err(TaskError::Input(format!(
                                "myoleg-walk option actuation = {v:?}; expected muscle or motor"
                            )));
                        }
                    }
                }
                "muscle-dynamics" => {
                    out.muscle_dynamics = match value.as_str() {
                        "filter" => MuscleDynamics::Filter,
                        "override" => MuscleDynamics::Override,
                        "symmetric-tau" => MuscleDynamics::SymmetricTau,
                        v => {
                            return Err(TaskError::Input(format!(
                                "myoleg-walk option muscle-dynamics = {v:?}; expected filter, override or symmetric-tau"
                            )));
                        }
                    }
                }
                "velocity-reward" => {
                    out.velocity_reward = match value.as_str() {
                        "off" | "false" => false,
                        "on" | "true" => true,
                        v => {
                            return Err(TaskError::Input(format!(
                                "myoleg-walk option velocity-reward = {v:?}; expected off or on"
                            )));
                        }
                    }
                }
                "cycle-period" => {
                    let p: f64 = value.parse().ok().filter(|p: &f64| p.is_finite() && *p > 0.0).ok_or_else(|| {
                        TaskError::Input({
                            format!(
                                "myoleg-walk option cycle-period = {value:?}; expected a positive number of seconds"
                            )
                        })
                    })?;
                    out.cycle_period = p;
                }
                "reset-pose" => {
                    out.reset_pose = match value.as_str() {
                        "reference" => ResetPose::Reference,
                        "standing" => ResetPose::Standing,
                        v => {
                            return Err(TaskError::Input(format!(
                                "myoleg-walk option reset-pose = {v:?}; expected reference or standing"
                            )));
                        }
                    }
                }
                k => {
                    return Err(TaskError::Input(format!(
                        "unknown myoleg-walk option {k:?}; expected one of {}",
                        Self::KEYS.join(", ")
                    )));
                }
            }
        }
        Ok(out)
    }

    pub fn action_dim(&self) -> usize {
        match self.actuation {
            Actuation::Muscle => NUM_MUSCLES,
            Actuation::Motor => NUM_MOTORS,
        }
    }
}
