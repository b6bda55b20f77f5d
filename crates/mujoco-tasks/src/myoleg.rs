//! `myoleg-walk`: the paper's hybrid MyoLeg task (Section "MyoLeg task and PPO training"), built
//! from the public MyoSuite 3.0.0 model `myolegs_with_torso.xml` (80 muscles) plus 14 joint
//! motors added here on the same skeleton. Every choice the paper leaves open is listed in
//! `docs/myoleg.md`.
//!
//! - Physics timestep 1 ms (the model's), frame skip 4, control period 4 ms (250 Hz), at most
//!   1000 control steps; early termination when the pelvis is below [`MIN_PELVIS_HEIGHT`] or the
//!   root's up axis has a world-z component below [`MIN_UPRIGHT`].
//! - `actuation = muscle` (default): an 80-D action in `[0, 1]` drives the muscles, the motors get
//!   0. `actuation = motor`: a 14-D action in `[-1, 1]` drives the motors, the muscles get 0
//!   (their activations stay exactly 0).
//! - `muscle-dynamics = filter` (default, MuJoCo's native activation filter, tau_act 10 ms,
//!   tau_deact 40 ms), `override` (the activation state is set to the command before every physics
//!   step, so it equals the command after one step), `symmetric-tau` (tau_deact := tau_act =
//!   [`SYMMETRIC_TAU`]).
//! - Reward `eq:myo_reward`; observation of 101 values (layout in [`obs_layout`]).

pub mod model;
mod options;
pub mod reference;
mod task_model;

use std::collections::{BTreeMap, HashMap};
use std::f64::consts::PI;
use std::path::PathBuf;
use std::sync::{Mutex, OnceLock};

use crate::error::{Result, TaskError};
use envs::{Env, EnvSpec, StepOutcome};
use mujoco_rs::prelude::*;
use mujoco_rs::wrappers::mj_editing::MjtLimited;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

pub use model::{MyoSuiteAssets, load_myosuite_model};
pub use options::{Actuation, MuscleDynamics, MuscleTimeConstants, MyoLegOptions, ResetPose};
pub use reference::{DEFAULT_CYCLE_PERIOD, ReferenceFrame, ReferenceGait};
pub(crate) use task_model::impose_joint_couplings;
pub use task_model::{build_task_model, shared_task_model};

use crate::physics::warning_total;

/// The 14 tracked joints of `eq:myo_reward`, which are also the joints the motors act on, in
/// action order (left leg, then right leg). Names as in myo_sim 0.2.3's `myolegs_chain.xml`; the
/// CSV's `osl_knee_angle_r` / `osl_ankle_angle_r` are `knee_angle_r` / `ankle_angle_r` here.
pub const TRACKED_JOINTS: [&str; 14] = [
    "hip_flexion_l",
    "hip_adduction_l",
    "hip_rotation_l",
    "knee_angle_l",
    "ankle_angle_l",
    "subtalar_angle_l",
    "mtp_angle_l",
    "hip_flexion_r",
    "hip_adduction_r",
    "hip_rotation_r",
    "knee_angle_r",
    "ankle_angle_r",
    "subtalar_angle_r",
    "mtp_angle_r",
];

/// End effectors of `r_ee`: the bodies myosuite's walk env calls the feet.
pub const END_EFFECTOR_BODIES: [&str; 2] = ["talus_l", "talus_r"];

/// Motor gear (N m per unit command) for every one of the 14 motors: peak human walking joint
/// moments are about 1-1.5 N m/kg at hip, knee and ankle, i.e. about 100 N m for this 80 kg model.
pub const MOTOR_GEAR: f64 = 100.0;

/// The value both muscle time constants take under `symmetric-tau` (seconds): tau_act.
pub const SYMMETRIC_TAU: f64 = 0.01;

pub const NUM_MUSCLES: usize = 80;
pub const NUM_MOTORS: usize = 14;
pub const OBS_DIM: usize = 101;
pub const FRAME_SKIP: usize = 4;
pub const TIMESTEP: f64 = 0.001;
pub const MAX_EPISODE_STEPS: usize = 1000;
/// Termination: world z of body `pelvis` below this (metres; 0.92 at the standing keyframe).
pub const MIN_PELVIS_HEIGHT: f64 = 0.75;
/// Termination: world z component of the root body's z axis below this (cos 36.9 deg).
pub const MIN_UPRIGHT: f64 = 0.8;
/// Uniform reset noise (rad) added to each tracked joint of the standing keyframe.
pub const RESET_NOISE: f64 = 0.02;
/// Scale of the optional velocity term r_v = exp(-0.1 sum_j (qdot*_j - qdot_j)^2) (DeepMimic's).
pub const VELOCITY_SCALE: f64 = 0.1;

/// Named slices of the 101-value observation, in order.
pub fn obs_layout() -> [(&'static str, std::ops::Range<usize>); 9] {
    [
        ("qpos[2:35] (root z, root quaternion wxyz, 28 joint coordinates)", 0..33),
        ("qvel[0:34]", 33..67),
        ("whole-body centre-of-mass velocity (world, m/s)", 67..70),
        ("whole-body centre-of-mass height (m)", 70..71),
        ("foot heights: world z of talus_l, talus_r", 71..73),
        ("feet relative to pelvis in the heading frame e (l xyz, r xyz)", 73..79),
        ("reference feet e* at the current phase", 79..85),
        ("reference joint angles q* of the 14 tracked joints", 85..99),
        ("phase: sin(2 pi phi), cos(2 pi phi)", 99..101),
    ]
}

/// `p_b - p_pelvis` rotated into the heading frame of the root (yaw of the root's x axis removed).
pub(crate) fn heading_frame_offset(root_xmat: &[f64; 9], pelvis: &[f64; 3], body: &[f64; 3]) -> [f64; 3] {
    let yaw = root_xmat[3].atan2(root_xmat[0]);
    let (s, c) = yaw.sin_cos();
    let w = [body[0] - pelvis[0], body[1] - pelvis[1], body[2] - pelvis[2]];
    [c * w[0] + s * w[1], -s * w[0] + c * w[1], w[2]]
}

/// The `myoleg-walk` task.
pub struct MyoLegWalk {
    spec: EnvSpec,
    options: MyoLegOptions,
    data: MjData<&'static MjModel>,
    reference: ReferenceGait,
    tracked_qpos: [usize; 14],
    tracked_dof: [usize; 14],
    ee_bodies: [usize; 2],
    pelvis: usize,
    root: usize,
    floor: usize,
    /// Geoms that can touch the floor (contype != 0, not on the world body).
    collision_geoms: Vec<usize>,
    /// Reference phase at reset.
    phase0: f64,
    steps: usize,
}

impl MyoLegWalk {
    pub const NAME: &'static str = "myoleg-walk";
    pub const DESCRIPTION: &'static str = "MyoSuite MyoLeg (80 muscles + 14 motors, one skeleton) tracking MyoSuite's gait cycle, eq:myo_reward, 101-D observation, 250 Hz";
    pub const OPTIONS: &'static [(&'static str, &'static str)] = &[
        ("actuation", "muscle (default; 80-D in [0, 1], motors idle) | motor (14-D in [-1, 1], muscles unactivated)"),
        (
            "muscle-dynamics",
            "filter (default; native tau_act 10 ms, tau_deact 40 ms) | override (activation := command) | symmetric-tau (tau_deact := tau_act = 10 ms)",
        ),
        ("velocity-reward", "off (default; r_v = 1 as in the paper) | on (r_v = exp(-0.1 sum (qdot* - qdot)^2))"),
        ("cycle-period", "seconds per reference gait cycle (default 1.108333 = 133 frames at 120 Hz)"),
        (
            "reset-pose",
            "reference (default; reference pose and velocity at a seed-drawn phase) | standing (keyframe 0, phase 0)",
        ),
    ];

    pub fn from_options(options: &BTreeMap<String, String>) -> Result<Self> {
        Self::new(MyoLegOptions::from_options(options)?)
    }

    pub fn new(options: MyoLegOptions) -> Result<Self> {
        let assets = MyoSuiteAssets::locate()?;
        Self::with_assets(&assets, options)
    }

    pub fn with_assets(assets: &MyoSuiteAssets, options: MyoLegOptions) -> Result<Self> {
        let model = shared_task_model(assets, options.muscle_dynamics.time_constants())?;
        let id = |t: MjtObjBase, n: &str| {
            model.name_to_id(t, n).ok_or_else(|| TaskError::Model(format!("MyoLeg model has no {n}")))
        };
        let mut tracked_qpos = [0; 14];
        let mut tracked_dof = [0; 14];
        for (k, j) in TRACKED_JOINTS.iter().enumerate() {
            let jid = id(MjtObjBase::mjOBJ_JOINT, j)?;
            tracked_qpos[k] = model.jnt_qposadr()[jid] as usize;
            tracked_dof[k] = model.jnt_dofadr()[jid] as usize;
        }
        let ee_bodies =
            [id(MjtObjBase::mjOBJ_BODY, END_EFFECTOR_BODIES[0])?, id(MjtObjBase::mjOBJ_BODY, END_EFFECTOR_BODIES[1])?];
        let pelvis = id(MjtObjBase::mjOBJ_BODY, "pelvis")?;
        let root = id(MjtObjBase::mjOBJ_BODY, "root")?;
        let floor = id(MjtObjBase::mjOBJ_GEOM, "floor")?;
        let collision_geoms: Vec<usize> = (0..model.ffi().ngeom as usize)
            .filter(|&g| model.geom_contype()[g] != 0 && model.geom_bodyid()[g] != 0)
            .collect();
        let reference = ReferenceGait::load(&assets.gait_cycle_csv(), model, &tracked_qpos, options.cycle_period)?;
        let action_dim = options.action_dim();
        let (lo, hi) = match options.actuation {
            Actuation::Muscle => (0.0, 1.0),
            Actuation::Motor => (-1.0, 1.0),
        };
        let spec = EnvSpec {
            name: Self::NAME.to_string(),
            obs_dim: OBS_DIM,
            action_dim,
            action_low: vec![lo; action_dim],
            action_high: vec![hi; action_dim],
            control_dt: TIMESTEP * FRAME_SKIP as f64,
            max_episode_steps: MAX_EPISODE_STEPS,
        };
        let data = MjData::new(model);
        Ok(Self {
            spec,
            options,
            data,
            reference,
            tracked_qpos,
            tracked_dof,
            ee_bodies,
            pelvis,
            root,
            floor,
            collision_geoms,
            phase0: 0.0,
            steps: 0,
        })
    }

    pub fn options(&self) -> &MyoLegOptions {
        &self.options
    }

    pub fn model(&self) -> &MjModel {
        self.data.model()
    }

    /// Read access to the simulation state (tests, replay).
    pub fn data(&self) -> &MjData<&'static MjModel> {
        &self.data
    }

    pub fn reference(&self) -> &ReferenceGait {
        &self.reference
    }

    pub fn qpos(&self) -> &[f64] {
        self.data.qpos()
    }

    pub fn qvel(&self) -> &[f64] {
        self.data.qvel()
    }

    pub fn act(&self) -> &[f64] {
        self.data.act()
    }

    pub fn ctrl(&self) -> &[f64] {
        self.data.ctrl()
    }

    /// Control steps since the last reset.
    pub fn steps(&self) -> usize {
        self.steps
    }

    /// Reference phase at the last reset.
    pub fn initial_phase(&self) -> f64 {
        self.phase0
    }

    /// Time into the reference cycle (seconds): the reset phase plus the elapsed control time.
    fn time(&self) -> f64 {
        self.phase0 * self.reference.period + self.steps as f64 * self.spec.control_dt
    }

    /// Recomputes the position-dependent quantities the observation and reward read
    /// (after `mj_step` they describe the state before the last integration).
    fn refresh_derived(&mut self) {
        self.data.kinematics();
        self.data.com_pos();
        self.data.com_vel();
        self.data.subtree_vel();
    }

    /// The live end effectors e, in the heading frame.
    pub fn end_effectors(&self) -> [f64; 6] {
        let (xpos, xmat) = (self.data.xpos(), self.data.xmat());
        let mut e = [0.0; 6];
        for (k, &b) in self.ee_bodies.iter().enumerate() {
            e[3 * k..3 * k + 3].copy_from_slice(&heading_frame_offset(&xmat[self.root], &xpos[self.pelvis], &xpos[b]));
        }
        e
    }

    /// Angles of the 14 tracked joints.
    pub fn tracked_q(&self) -> [f64; 14] {
        let qpos = self.data.qpos();
        std::array::from_fn(|j| qpos[self.tracked_qpos[j]])
    }

    /// `eq:myo_reward`: r = 20 r_ee (0.75 r_q + 0.10 r_v); per-step ceiling 17.
    pub fn reward(&self, reference: &ReferenceFrame) -> f64 {
        let q = self.tracked_q();
        let sq_q: f64 = (0..14).map(|j| (reference.q[j] - q[j]).powi(2)).sum();
        let r_q = (-0.857 * sq_q).exp();
        let e = self.end_effectors();
        let sq_e: f64 = (0..6).map(|i| (reference.ee[i] - e[i]).powi(2)).sum();
        let r_ee = (-40.0 * sq_e).exp();
        let r_v = if self.options.velocity_reward {
            let qvel = self.data.qvel();
            let sq_v: f64 = (0..14).map(|j| (reference.qdot[j] - qvel[self.tracked_dof[j]]).powi(2)).sum();
            (-VELOCITY_SCALE * sq_v).exp()
        } else {
            // The paper's environment sets the velocity difference to zero, so r_v = 1.
            1.0
        };
        20.0 * r_ee * (0.75 * r_q + 0.10 * r_v)
    }

    /// Pelvis-height or orientation violation.
    pub fn fallen(&self) -> bool {
        let pelvis_z = self.data.xpos()[self.pelvis][2];
        let upright = self.data.xmat()[self.root][8];
        !(pelvis_z >= MIN_PELVIS_HEIGHT && upright >= MIN_UPRIGHT)
    }

    fn write_obs(&self, reference: &ReferenceFrame, obs: &mut [f64]) {
        assert_eq!(obs.len(), OBS_DIM, "myoleg-walk observation buffer has {} values, expected {OBS_DIM}", obs.len());
        let d = &self.data;
        obs[0..33].copy_from_slice(&d.qpos()[2..35]);
        obs[33..67].copy_from_slice(&d.qvel()[0..34]);
        obs[67..70].copy_from_slice(&d.subtree_linvel()[self.root]);
        obs[70] = d.subtree_com()[self.root][2];
        obs[71] = d.xpos()[self.ee_bodies[0]][2];
        obs[72] = d.xpos()[self.ee_bodies[1]][2];
        obs[73..79].copy_from_slice(&self.end_effectors());
        obs[79..85].copy_from_slice(&reference.ee);
        obs[85..99].copy_from_slice(&reference.q);
        let (s, c) = (2.0 * PI * reference.phase).sin_cos();
        obs[99] = s;
        obs[100] = c;
    }

    fn state_finite(&self) -> bool {
        let d = &self.data;
        d.qpos().iter().chain(d.qvel()).chain(d.act()).all(|x| x.is_finite())
    }
}

impl MyoLegWalk {
    /// A fresh `ChaCha8Rng::seed_from_u64(seed)` per reset. MyoSuite's keyframe 0 (standing, zero
    /// velocity, zero activation) is the base. `reset-pose = reference` (default): draw the phase
    /// `phi0 ~ U[0, 1)`, pose the 14 tracked joints at q*(phi0) and the root at the CSV pelvis
    /// orientation, set the tracked joint velocities to qdot*(phi0) and the root linear velocity to
    /// the CSV pelvis velocity (heading frame to world, as myosuite's run-track reset does).
    /// `standing`: phase 0, keyframe pose. Then, in both, 14 draws U(-0.02, 0.02) rad added to the
    /// tracked joints in [`TRACKED_JOINTS`] order and the knee couplings re-imposed; for
    /// `reference`, the root is lifted or lowered so the lowest collision geom is 1 mm above the
    /// floor (exact geom distances, `mj_geomDistance`).
    pub fn reset(&mut self, seed: u64, obs: &mut [f64]) {
        self.data.reset_keyframe(0).expect("the MyoLeg model has keyframe 0");
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let reference_start = self.options.reset_pose == ResetPose::Reference;
        self.phase0 = if reference_start { rng.random::<f64>() } else { 0.0 };
        let frame = self.reference.at_phase(self.phase0);
        let (tracked, tracked_dof) = (self.tracked_qpos, self.tracked_dof);
        {
            let qpos = self.data.qpos_mut();
            if reference_start {
                for (j, &adr) in tracked.iter().enumerate() {
                    qpos[adr] = frame.q[j];
                }
                let [roll, pitch, yaw] = frame.pelvis_euler;
                qpos[3..7].copy_from_slice(&reference::myosuite_euler_to_quat(roll, pitch, yaw));
            }
            for adr in tracked {
                qpos[adr] += rng.random_range(-RESET_NOISE..RESET_NOISE);
            }
        }
        // The borrow checker cannot see that model and qpos are disjoint; copy qpos out and in.
        let mut qpos = self.data.qpos().to_vec();
        impose_joint_couplings(self.data.model(), &mut qpos);
        self.data.qpos_mut().copy_from_slice(&qpos);
        if reference_start {
            self.data.kinematics();
            let x_axis = [self.data.xmat()[self.root][0], self.data.xmat()[self.root][3]];
            let yaw = x_axis[1].atan2(x_axis[0]);
            let (s, c) = yaw.sin_cos();
            let v = frame.pelvis_vel;
            let qvel = self.data.qvel_mut();
            qvel[0] = c * v[0] - s * v[1];
            qvel[1] = s * v[0] + c * v[1];
            qvel[2] = v[2];
            for (j, &dof) in tracked_dof.iter().enumerate() {
                qvel[dof] = frame.qdot[j];
            }
            let floor = self.floor;
            let geoms = self.collision_geoms.clone();
            let lowest =
                geoms.into_iter().map(|g| self.data.geom_distance(floor, g, 2.0, None)).fold(f64::INFINITY, f64::min);
            if lowest.is_finite() {
                self.data.qpos_mut()[2] += 0.001 - lowest;
            }
        }
        self.steps = 0;
        self.data.forward();
        self.refresh_derived();
        let reference = self.reference.at(self.time());
        self.write_obs(&reference, obs);
    }

    /// [`Env::step`] of this task, which cannot fail.
    pub fn step(&mut self, action: &[f64], obs: &mut [f64]) -> StepOutcome {
        assert_eq!(
            action.len(),
            self.spec.action_dim,
            "myoleg-walk action has {} values, expected {}",
            action.len(),
            self.spec.action_dim
        );
        let muscle = self.options.actuation == Actuation::Muscle;
        {
            let ctrl = self.data.ctrl_mut();
            ctrl.fill(0.0);
            if muscle {
                for (c, &a) in ctrl[..NUM_MUSCLES].iter_mut().zip(action) {
                    *c = a.clamp(0.0, 1.0);
                }
            } else {
                for (c, &a) in ctrl[NUM_MUSCLES..].iter_mut().zip(action) {
                    *c = a.clamp(-1.0, 1.0);
                }
            }
        }
        let override_act = muscle && self.options.muscle_dynamics == MuscleDynamics::Override;
        let warnings_before = warning_total(self.data.warning());
        for _ in 0..FRAME_SKIP {
            if override_act {
                let cmd: [f64; NUM_MUSCLES] = std::array::from_fn(|i| self.data.ctrl()[i]);
                self.data.act_mut()[..NUM_MUSCLES].copy_from_slice(&cmd);
            }
            self.data.step();
        }
        self.steps += 1;
        let unstable = warning_total(self.data.warning()) != warnings_before || !self.state_finite();
        self.refresh_derived();
        let reference = self.reference.at(self.time());
        self.write_obs(&reference, obs);
        if unstable {
            for x in obs.iter_mut().filter(|x| !x.is_finite()) {
                *x = 0.0;
            }
            return StepOutcome { reward: 0.0, terminated: true, truncated: false, unstable: true };
        }
        let reward = self.reward(&reference);
        let terminated = self.fallen();
        let truncated = !terminated && self.steps >= MAX_EPISODE_STEPS;
        StepOutcome { reward, terminated, truncated, unstable: false }
    }
}

envs::impl_infallible_env!(MyoLegWalk);

impl crate::task::MujocoTask for MyoLegWalk {
    fn describe(&self) -> Vec<(String, String)> {
        let m = self.model().ffi();
        let o = self.options();
        let dynprm = self.model().actuator_dynprm()[0];
        let mut lines: Vec<(String, String)> = vec![
            (
                "physics timestep".into(),
                format!("{} s, frame skip {FRAME_SKIP} ({} Hz control)", m.opt.timestep, 1.0 / self.spec().control_dt),
            ),
            (
                "model".into(),
                format!(
                    "nq {} nv {} nu {} ({NUM_MUSCLES} muscles + {NUM_MOTORS} motors) na {} nbody {} njnt {} ngeom {}",
                    m.nq, m.nv, m.nu, m.na, m.nbody, m.njnt, m.ngeom
                ),
            ),
            ("actuation".into(), format!("{:?}; muscle dynamics {:?}", o.actuation, o.muscle_dynamics)),
            (
                "muscle dynprm".into(),
                format!("tau_act {} s, tau_deact {} s (muscle 0; all 80 equal)", dynprm[0], dynprm[1]),
            ),
            ("motors".into(), format!("{NUM_MOTORS} on {} (gear {MOTOR_GEAR} N m)", TRACKED_JOINTS.join(", "))),
            (
                "reference".into(),
                format!(
                    "{} rows of sample_gait_cycle.csv, cycle period {} s; reset {:?}",
                    self.reference().rows(),
                    self.reference().period,
                    o.reset_pose
                ),
            ),
            (
                "reward".into(),
                format!(
                    "eq:myo_reward, r_v {} (ceiling 17)",
                    if o.velocity_reward { "= exp(-0.1 sum (qdot* - qdot)^2)" } else { "= 1 (paper)" }
                ),
            ),
            ("termination".into(), format!("pelvis z < {MIN_PELVIS_HEIGHT} m or root up-axis z < {MIN_UPRIGHT}")),
        ];
        for (name, range) in obs_layout() {
            lines.push((format!("observation {:>3}..{:<3}", range.start, range.end), name.to_string()));
        }
        lines
    }
    fn qpos(&self) -> &[f64] {
        MyoLegWalk::qpos(self)
    }
    fn qvel(&self) -> &[f64] {
        MyoLegWalk::qvel(self)
    }
    fn act(&self) -> &[f64] {
        MyoLegWalk::act(self)
    }
    fn reset_to_state(&mut self, _: &[f64], _: &[f64], _: &[f64], _: &mut [f64]) -> Result<()> {
        Err(TaskError::Input(format!(
            "a captured start state is not supported for {}; use a seed (its reset also sets the reference phase)",
            Self::NAME
        )))
    }
    fn check_actions(&self, actions: &[f64]) -> Result<()> {
        let (lo, hi) = (self.spec().action_low[0], self.spec().action_high[0]);
        if let Some(v) = actions.iter().find(|v| !(lo..=hi).contains(*v)) {
            return Err(TaskError::Input(format!(
                "action value {v} is outside the executed action box [{lo}, {hi}] of this actuation"
            )));
        }
        Ok(())
    }
}
