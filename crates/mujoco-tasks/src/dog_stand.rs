//! DeepMind Control Suite `dog`/`stand` (dm_control 1.0.50 `suite/dog.py`), run natively on the
//! MuJoCo C library and equal to dm_control observation for observation and reward for reward (the
//! parity test replays dm_control's own trajectories; see `tests/dm_control_parity.rs`).
//!
//! What is reproduced, with the Python it mirrors:
//! - **Model** (`make_model(floor_size=15, remove_ball=True)`): `dog.xml` from the installed wheel,
//!   floor size `15 15 .1`; body `ball`, geom `target`, cameras `ball` and `head`, geoms
//!   `wall_px|nx|py|ny` removed (done on the MjSpec here). Result: nq 80, nv 79, nu 38, na 38.
//!   bppo also drops the textures, which only colour a rendering (see [`build_dog_stand_model`]).
//! - **Time**: physics timestep 0.005 s (from the XML), control timestep 0.015 s = 3 substeps,
//!   15 s = 1000 control steps, then truncation (discount 1, never termination).
//! - **Step** (`control.Environment.step`, `Physics.step` with `legacy_step=True`): `ctrl = action`
//!   (unclipped; MuJoCo clamps to ctrlrange), `mj_step2`, `mj_step` x2, `mj_step1`.
//! - **Reset** (`Environment.reset` -> `reset_context` -> `Stand.initialize_episode` ->
//!   `after_reset`): `mj_resetData`; `mj_forward` with actuation disabled (twice, as dm_control
//!   resets twice); stand heights `0.9 * [z_torso, z_pelvis]` and body weight
//!   `-g_z * subtreemass(torso)` at that pose; root quaternion `(cos(a/2), 0, 0, sin(a/2))` with
//!   `a ~ U(0, 2 pi)`; `qvel[0], qvel[1], qvel[5] ~ 2 N(0, 1)`; `act[i] ~ U(ctrlrange[i])`;
//!   `mj_forward` with actuation disabled.
//! - **Observation**: the 223 values that Gymnasium's `FlattenObservation` produces after Shimmy's
//!   `DmControlCompatibilityV0`, i.e. dm_control's observation dict with keys sorted:
//!   actuator_state 38, foot_forces 12, inertial_sensors 9, joint_angles 73, joint_velocites 73,
//!   torso_com_velocity 3, torso_pelvis_height 2, touch_sensors 4, z_projection 9.
//! - **Reward**: product of tolerance factors (torso height, pelvis height, three uprights, touch).
//! - **Instability**: dm_control raises `PhysicsError` when any MuJoCo warning counter increases
//!   during a step; here the step ends the episode with `unstable` (and `terminated`) set, the
//!   reward is 0, and [`DogStand::unstable_episodes`] counts it. Non-finite observations are
//!   treated the same way. Nothing panics.
//!
//! **Reset RNG** (`reset(seed)` is a pure function of `seed`): a fresh
//! `ChaCha8Rng::seed_from_u64(seed)` per reset, drawn in dm_control's order: azimuth
//! `a = 2 pi u` (`u` = `rng.random::<f64>()`), then three `2 * StandardNormal`, then for each actuator
//! `lo + (hi - lo) u`. The stream differs from numpy's `RandomState`, so reset states are compared
//! with dm_control statistically, and trajectories are compared from a captured state
//! ([`DogStand::reset_to_state`]).

use std::sync::OnceLock;

use crate::error::{Result, TaskError};
use envs::{EnvSpec, StepOutcome};
use mujoco_rs::prelude::*;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use crate::physics::warning_total;
use crate::tolerance::{DEFAULT_VALUE_AT_MARGIN, Sigmoid, tolerance};

/// DeepMind Control dog-stand.
pub struct DogStand {
    spec: EnvSpec,
    /// Every instance steps its own data against the one compiled model of the process: the model
    /// (about 73 MB, most of it meshes) is read-only during simulation.
    data: MjData<&'static MjModel>,
    layout: Layout,
    /// `0.9 * [z_torso, z_pelvis]` at the default pose (dm_control `_stand_height`).
    stand_height: [f64; 2],
    /// `-g_z * subtreemass(torso)` (dm_control `_body_weight`).
    body_weight: f64,
    steps_taken: usize,
    needs_reset: bool,
    unstable_episodes: u64,
}

/// Indices into the model, resolved by name once per model.
#[derive(Clone, Debug)]
struct Layout {
    hinge_qpos: Vec<usize>,
    hinge_dof: Vec<usize>,
    torso: usize,
    pelvis: usize,
    skull: usize,
    /// Root free joint: qpos address of its quaternion.
    root_quat: usize,
    /// sensordata addresses of accelerometer, velocimeter, gyro (3 each).
    inertial: [usize; 3],
    /// sensordata addresses of foot_L, foot_R, hand_L, hand_R (force, 3 each).
    foot_forces: [usize; 4],
    /// sensordata addresses of palm_L, palm_R, sole_L, sole_R (touch, 1 each).
    touch: [usize; 4],
    /// sensordata address of torso_linvel (subtreelinvel, 3).
    torso_linvel: usize,
    nu: usize,
}

/// Observation layout (Gymnasium FlattenObservation order), as `(key, size)`.
pub const OBSERVATION_KEYS: [(&str, usize); 9] = [
    ("actuator_state", 38),
    ("foot_forces", 12),
    ("inertial_sensors", 9),
    ("joint_angles", 73),
    ("joint_velocites", 73),
    ("torso_com_velocity", 3),
    ("torso_pelvis_height", 2),
    ("touch_sensors", 4),
    ("z_projection", 9),
];

impl DogStand {
    pub const NAME: &'static str = "dog-stand";
    pub const DESCRIPTION: &'static str =
        "DeepMind Control dog-stand (dm_control 1.0.50), 223-D observation, 38 actuators in [-1,1], 1000 steps";
    pub const OBS_DIM: usize = 223;
    pub const ACTION_DIM: usize = 38;
    pub const PHYSICS_TIMESTEP: f64 = 0.005;
    pub const CONTROL_TIMESTEP: f64 = 0.015;
    pub const SUBSTEPS: usize = 3;
    pub const MAX_EPISODE_STEPS: usize = 1000;
    const STAND_HEIGHT_FRACTION: f64 = 0.9;
    /// cos(30 deg), dm_control's `_MIN_UPRIGHT_COSINE = np.cos(np.deg2rad(30))`.
    fn min_upright_cosine() -> f64 {
        (30.0f64 * (std::f64::consts::PI / 180.0)).cos()
    }

    /// A new instance (the model is compiled once per process and shared by every instance).
    pub fn new() -> Result<Self> {
        Self::from_model(dog_stand_model()?)
    }

    /// Builds the task from a task spec's options; dog-stand has none.
    pub fn from_options(options: &std::collections::BTreeMap<String, String>) -> Result<Self> {
        if let Some((key, value)) = options.iter().next() {
            return Err(TaskError::Input(format!("task {} takes no options, got {key:?} = {value:?}", Self::NAME)));
        }
        Self::new()
    }

    fn from_model(model: &'static MjModel) -> Result<Self> {
        let layout = Layout::resolve(model)?;
        let data = MjData::new(model);
        let spec = EnvSpec {
            name: Self::NAME.to_string(),
            obs_dim: Self::OBS_DIM,
            action_dim: Self::ACTION_DIM,
            action_low: vec![-1.0; Self::ACTION_DIM],
            action_high: vec![1.0; Self::ACTION_DIM],
            control_dt: Self::CONTROL_TIMESTEP,
            max_episode_steps: Self::MAX_EPISODE_STEPS,
        };
        let mut env = Self {
            spec,
            data,
            layout,
            stand_height: [0.0; 2],
            body_weight: 0.0,
            steps_taken: 0,
            needs_reset: true,
            unstable_episodes: 0,
        };
        env.reset_to_default_pose();
        Ok(env)
    }

    /// Episodes ended by physics instability since this instance was created.
    pub fn unstable_episodes(&self) -> u64 {
        self.unstable_episodes
    }

    pub fn stand_height(&self) -> [f64; 2] {
        self.stand_height
    }

    pub fn body_weight(&self) -> f64 {
        self.body_weight
    }

    /// The MuJoCo model and data (read-only), for diagnostics and benchmarks.
    pub fn data(&self) -> &MjData<&'static MjModel> {
        &self.data
    }

    pub fn model(&self) -> &MjModel {
        self.data.model()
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

    /// `mj_resetData` followed by dm_control's actuation-disabled `mj_forward`, then the stand
    /// heights and body weight measured at that pose.
    fn reset_to_default_pose(&mut self) {
        // dm_control: reset_context() calls physics.reset(), then initialize_episode() calls it again.
        for _ in 0..2 {
            self.data.reset();
            self.forward_without_actuation();
        }
        let xpos = self.data.xpos();
        self.stand_height = [
            xpos[self.layout.torso][2] * Self::STAND_HEIGHT_FRACTION,
            xpos[self.layout.pelvis][2] * Self::STAND_HEIGHT_FRACTION,
        ];
        let model = self.data.model();
        self.body_weight = -model.opt().gravity[2] * model.body_subtreemass()[self.layout.torso];
        self.steps_taken = 0;
        self.needs_reset = false;
    }

    /// `with physics.model.disable('actuation'): physics.forward()`.
    ///
    /// The shared model cannot be toggled while other instances step it, so the forward pass runs
    /// against a by-value copy of the model's C struct with the flag set: the same arrays, other
    /// options. `mj_forward` only reads the model.
    fn forward_without_actuation(&mut self) {
        let model: &MjModel = self.data.model();
        // SAFETY: `view` is a bitwise copy of a live `mjModel` (plain data, no destructor), used
        // only for this call while `model` (the owner of every array it points to) is borrowed.
        let mut view: mujoco_rs::mujoco_c::mjModel = unsafe { std::ptr::read(model.ffi()) };
        view.opt.disableflags |= MjtDisableBit::mjDSBL_ACTUATION as i32;
        unsafe { mujoco_rs::mujoco_c::mj_forward(&view, self.data.ffi_mut()) }
    }

    /// Resets to the default pose, then sets `qpos`, `qvel`, `act` (e.g. a state captured from
    /// dm_control right after its reset) and recomputes derived quantities exactly as dm_control's
    /// `after_reset` does. Writes the first observation.
    pub fn reset_to_state(&mut self, qpos: &[f64], qvel: &[f64], act: &[f64], obs: &mut [f64]) -> Result<()> {
        let (nq, nv, na) = (self.data.qpos().len(), self.data.qvel().len(), self.data.act().len());
        if qpos.len() != nq || qvel.len() != nv || act.len() != na {
            return Err(TaskError::Input(format!(
                "initial state has qpos {}, qvel {}, act {} values; dog-stand expects {nq}, {nv}, {na}",
                qpos.len(),
                qvel.len(),
                act.len()
            )));
        }
        if let Some(bad) = qpos.iter().chain(qvel).chain(act).find(|v| !v.is_finite()) {
            return Err(TaskError::Input(format!(
                "initial state contains a non-finite value ({bad}); expected finite qpos, qvel, act"
            )));
        }
        self.reset_to_default_pose();
        self.data.qpos_mut().copy_from_slice(qpos);
        self.data.qvel_mut().copy_from_slice(qvel);
        self.data.act_mut().copy_from_slice(act);
        self.forward_without_actuation();
        self.write_observation(obs);
        Ok(())
    }

    /// The six reward factors `[torso, pelvis, upright_skull, upright_torso, upright_pelvis, touch]`.
    pub fn reward_factors(&self) -> [f64; 6] {
        let xpos = self.data.xpos();
        let xmat = self.data.xmat();
        let l = &self.layout;
        let [h_torso, h_pelvis] = self.stand_height;
        let torso =
            tolerance(xpos[l.torso][2], h_torso, f64::INFINITY, h_torso, Sigmoid::Gaussian, DEFAULT_VALUE_AT_MARGIN);
        let pelvis =
            tolerance(xpos[l.pelvis][2], h_pelvis, f64::INFINITY, h_pelvis, Sigmoid::Gaussian, DEFAULT_VALUE_AT_MARGIN);
        let cos = Self::min_upright_cosine();
        let upright = |body: usize| tolerance(xmat[body][8], cos, f64::INFINITY, cos + 1.0, Sigmoid::Linear, 0.0);
        let sensordata = self.data.sensordata();
        // np.sum over 4 values: sequential left-to-right.
        let touch_sum = l.touch.iter().fold(0.0, |acc, &adr| acc + sensordata[adr]);
        let w = self.body_weight;
        let touch = tolerance(touch_sum, w, f64::INFINITY, w, Sigmoid::Linear, 0.9);
        [torso, pelvis, upright(l.skull), upright(l.torso), upright(l.pelvis), touch]
    }

    /// `np.prod` of the reward factors (sequential product).
    pub fn reward(&self) -> f64 {
        self.reward_factors().iter().product()
    }

    fn write_observation(&self, obs: &mut [f64]) {
        assert_eq!(obs.len(), Self::OBS_DIM, "dog-stand observation buffer must hold 223 values");
        let d = &self.data;
        let l = &self.layout;
        let (qpos, qvel, act, sensordata) = (d.qpos(), d.qvel(), d.act(), d.sensordata());
        let (xpos, xmat) = (d.xpos(), d.xmat());
        let mut i = 0;
        let mut push = |v: f64| {
            obs[i] = v;
            i += 1;
        };
        act.iter().for_each(|&v| push(v));
        for adr in l.foot_forces {
            sensordata[adr..adr + 3].iter().for_each(|&v| push(v));
        }
        for adr in l.inertial {
            sensordata[adr..adr + 3].iter().for_each(|&v| push(v));
        }
        l.hinge_qpos.iter().for_each(|&a| push(qpos[a]));
        l.hinge_dof.iter().for_each(|&a| push(qvel[a]));
        // center_of_mass_velocity().dot(torso_frame): row vector times the 3x3 body rotation.
        // numpy hands this to OpenBLAS dgemv, whose kernel on FMA hardware accumulates
        // fma(v2, r2j, fma(v1, r1j, v0 r0j)); the same chain here makes the values bitwise equal.
        let v = &sensordata[l.torso_linvel..l.torso_linvel + 3];
        let r = &xmat[l.torso];
        for j in 0..3 {
            push(v[2].mul_add(r[6 + j], v[1].mul_add(r[3 + j], v[0] * r[j])));
        }
        push(xpos[l.torso][2]);
        push(xpos[l.pelvis][2]);
        l.touch.iter().for_each(|&adr| push(sensordata[adr]));
        for body in [l.skull, l.torso, l.pelvis] {
            xmat[body][6..9].iter().for_each(|&v| push(v));
        }
        debug_assert_eq!(i, Self::OBS_DIM);
    }
}

impl DogStand {
    /// [`Env::reset`](envs::Env::reset) of this task, which cannot fail.
    pub fn reset(&mut self, seed: u64, obs: &mut [f64]) {
        self.reset_to_default_pose();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let azimuth = rng.random::<f64>() * (2.0 * std::f64::consts::PI);
        let q = self.layout.root_quat;
        let quat = [(azimuth / 2.0).cos(), 0.0, 0.0, (azimuth / 2.0).sin()];
        self.data.qpos_mut()[q..q + 4].copy_from_slice(&quat);
        for dof in [0, 1, 5] {
            let z: f64 = rng.sample(StandardNormal);
            self.data.qvel_mut()[dof] = 2.0 * z;
        }
        for a in 0..self.layout.nu {
            let [lo, hi] = self.data.model().actuator_ctrlrange()[a];
            let u = rng.random::<f64>();
            self.data.act_mut()[a] = lo + (hi - lo) * u;
        }
        self.forward_without_actuation();
        self.write_observation(obs);
    }

    /// [`Env::step`](envs::Env::step) of this task, which cannot fail.
    pub fn step(&mut self, action: &[f64], obs: &mut [f64]) -> StepOutcome {
        assert_eq!(action.len(), Self::ACTION_DIM, "dog-stand takes 38 actions");
        assert!(!self.needs_reset, "dog-stand stepped after the episode ended; call reset first");
        self.data.ctrl_mut().copy_from_slice(action);
        let warnings_before = warning_total(self.data.warning());
        self.data.step2();
        for _ in 1..Self::SUBSTEPS {
            self.data.step();
        }
        self.data.step1();
        self.steps_taken += 1;
        self.write_observation(obs);
        let warned = warning_total(self.data.warning()) != warnings_before;
        let unstable = warned || obs.iter().any(|v| !v.is_finite());
        let truncated = self.steps_taken >= Self::MAX_EPISODE_STEPS;
        if unstable {
            self.unstable_episodes += 1;
            self.needs_reset = true;
            if obs.iter().any(|v| !v.is_finite()) {
                obs.fill(0.0);
            }
            return StepOutcome { reward: 0.0, terminated: true, truncated, unstable: true };
        }
        if truncated {
            self.needs_reset = true;
        }
        StepOutcome { reward: self.reward(), terminated: false, truncated, unstable: false }
    }
}

envs::impl_infallible_env!(DogStand);

impl Layout {
    fn resolve(model: &MjModel) -> Result<Self> {
        let id = |kind: MjtObjBase, name: &str| {
            model
                .name_to_id(kind, name)
                .ok_or_else(|| TaskError::Model(format!("dog model has no {kind:?} named {name:?}")))
        };
        let body = |name: &str| id(MjtObjBase::mjOBJ_BODY, name);
        let sensor = |name: &str, dim: i32| -> Result<usize> {
            let s = id(MjtObjBase::mjOBJ_SENSOR, name)?;
            if model.sensor_dim()[s] != dim {
                return Err(TaskError::Model(format!(
                    "dog sensor {name:?} has dimension {}, expected {dim}",
                    model.sensor_dim()[s]
                )));
            }
            Ok(model.sensor_adr()[s] as usize)
        };
        let mut hinge_qpos = Vec::new();
        let mut hinge_dof = Vec::new();
        for (j, ty) in model.jnt_type().iter().enumerate() {
            if *ty == MjtJoint::mjJNT_HINGE {
                hinge_qpos.push(model.jnt_qposadr()[j] as usize);
                hinge_dof.push(model.jnt_dofadr()[j] as usize);
            }
        }
        let root = id(MjtObjBase::mjOBJ_JOINT, "root")?;
        if model.jnt_type()[root] != MjtJoint::mjJNT_FREE {
            return Err(TaskError::Model("dog joint \"root\" is not a free joint".into()));
        }
        let layout = Layout {
            hinge_qpos,
            hinge_dof,
            torso: body("torso")?,
            pelvis: body("pelvis")?,
            skull: body("skull")?,
            root_quat: model.jnt_qposadr()[root] as usize + 3,
            inertial: [sensor("accelerometer", 3)?, sensor("velocimeter", 3)?, sensor("gyro", 3)?],
            foot_forces: [sensor("foot_L", 3)?, sensor("foot_R", 3)?, sensor("hand_L", 3)?, sensor("hand_R", 3)?],
            touch: [sensor("palm_L", 1)?, sensor("palm_R", 1)?, sensor("sole_L", 1)?, sensor("sole_R", 1)?],
            torso_linvel: sensor("torso_linvel", 3)?,
            nu: model.ffi().nu as usize,
        };
        let f = model.ffi();
        let sizes = (f.nq, f.nv, f.nu, f.na, layout.hinge_qpos.len());
        if sizes != (80, 79, 38, 38, 73) {
            return Err(TaskError::Model(format!(
                "dog-stand model has (nq, nv, nu, na, hinges) = {sizes:?}, expected (80, 79, 38, 38, 73)"
            )));
        }
        if f.opt.timestep != DogStand::PHYSICS_TIMESTEP {
            return Err(TaskError::Model(format!(
                "dog-stand timestep is {}, expected {}",
                f.opt.timestep,
                DogStand::PHYSICS_TIMESTEP
            )));
        }
        Ok(layout)
    }
}

/// The edited, compiled dog-stand model, built once per process from the installed dm_control wheel.
pub fn dog_stand_model() -> Result<&'static MjModel> {
    static MODEL: OnceLock<Result<MjModel, String>> = OnceLock::new();
    MODEL
        .get_or_init(|| cached_dog_stand_model().map_err(|e| format!("{e:#}")))
        .as_ref()
        .map_err(|e| TaskError::Model(e.to_string()))
}

/// [`build_dog_stand_model`] through the model cache ([`crate::model_cache`]): the inputs are
/// `dog.xml`, the suite's shared `common/` XML and `dog_assets/`. Bump `recipe` when
/// [`build_dog_stand_model`] edits the model differently.
fn cached_dog_stand_model() -> Result<MjModel> {
    let xml = crate::assets::package_file("dm_control", "suite/dog.xml")?;
    let suite = xml.parent().expect("a file has a parent").to_path_buf();
    let inputs = crate::model_cache::ModelInputs {
        name: "dog-stand",
        recipe: 2,
        paths: vec![xml, suite.join("common"), suite.join("dog_assets")],
    };
    crate::model_cache::load_or_build(crate::model_cache::cache_dir().as_deref(), &inputs, build_dog_stand_model)
}

/// The model bppo steps: [`dog_stand_spec`] without its textures, compiled.
pub fn build_dog_stand_model() -> Result<MjModel> {
    let mut spec = dog_stand_spec()?;
    discard_textures(&mut spec)?;
    spec.compile().map_err(|e| TaskError::Model(format!("cannot compile the dog-stand model: {e}")))
}

/// dm_control `dog.make_model(floor_size=15, remove_ball=True)`, on an MjSpec.
pub fn dog_stand_spec() -> Result<MjSpec> {
    let xml = crate::assets::package_file("dm_control", "suite/dog.xml")?;
    let mut spec =
        MjSpec::from_xml(&xml).map_err(|e| TaskError::Model(format!("cannot parse {}: {e}", xml.display())))?;
    // floor_size = _WALK_SPEED * _DEFAULT_TIME_LIMIT = 1 * 15.
    spec.geom_mut("floor")
        .ok_or_else(|| TaskError::Model("dog.xml has no geom \"floor\"".into()))?
        .with_size([15.0, 15.0, 0.1]);
    // SAFETY: each element is looked up afresh and deleted once; no handle outlives its deletion.
    unsafe {
        spec.body_mut("ball").ok_or_else(|| TaskError::Model("dog.xml has no body \"ball\"".into()))?.delete()?;
        for geom in ["target", "wall_px", "wall_nx", "wall_py", "wall_ny"] {
            spec.geom_mut(geom).ok_or_else(|| TaskError::Model(format!("dog.xml has no geom {geom:?}")))?.delete()?;
        }
        for camera in ["ball", "head"] {
            spec.camera_mut(camera)
                .ok_or_else(|| TaskError::Model(format!("dog.xml has no camera {camera:?}")))?
                .delete()?;
        }
    }
    Ok(spec)
}

/// Removes every texture (and every material's reference to one). Textures only colour a
/// rendering, which no part of bppo does, and they are 15.6 MB of the 73 MB dog model: every
/// process that loads the model holds the file and the model at once for a moment, so this is 31 MB
/// off the peak memory of each evaluation. No physics array changes (a test compares them).
fn discard_textures(spec: &mut MjSpec) -> Result<()> {
    for material in spec.material_iter_mut() {
        material.set_textures("");
    }
    while let Some(texture) = spec.texture_iter_mut().next() {
        // SAFETY: the handle is fetched afresh each time and not used after its deletion.
        unsafe { texture.delete()? };
    }
    Ok(())
}

impl crate::task::MujocoTask for DogStand {
    fn describe(&self) -> Vec<(String, String)> {
        let m = self.model().ffi();
        let keys: Vec<String> = OBSERVATION_KEYS.iter().map(|(k, n)| format!("{k} {n}")).collect();
        vec![
            (
                "physics timestep".into(),
                format!("{} s ({} substeps, dm_control legacy step order)", m.opt.timestep, Self::SUBSTEPS),
            ),
            (
                "model".into(),
                format!(
                    "nq {} nv {} nu {} na {} nbody {} njnt {} ngeom {} nsensor {}",
                    m.nq, m.nv, m.nu, m.na, m.nbody, m.njnt, m.ngeom, m.nsensor
                ),
            ),
            ("observation order".into(), keys.join(", ")),
            ("stand heights".into(), format!("{:?} (0.9 x torso, pelvis z at the default pose)", self.stand_height())),
            ("body weight".into(), format!("{} N", self.body_weight())),
        ]
    }
    fn qpos(&self) -> &[f64] {
        DogStand::qpos(self)
    }
    fn qvel(&self) -> &[f64] {
        DogStand::qvel(self)
    }
    fn act(&self) -> &[f64] {
        DogStand::act(self)
    }
    fn reset_to_state(&mut self, qpos: &[f64], qvel: &[f64], act: &[f64], obs: &mut [f64]) -> Result<()> {
        DogStand::reset_to_state(self, qpos, qvel, act, obs)
    }
}
