//! The task's model: the MyoSuite model with the joint motors added, checked, shared across
//! environments of a process, and the knee couplings imposed on a posed skeleton.

use super::*;

/// Sets the joints driven by joint equality constraints (the knee's coupled translations and
/// rotations) to the values their polynomials give, so a posed skeleton satisfies them exactly.
/// MuJoCo's joint equality: y - y0 = a0 + a1 (x - x0) + ... + a4 (x - x0)^4, with y0, x0 from qpos0.
pub(crate) fn impose_joint_couplings(model: &MjModel, qpos: &mut [f64]) {
    let qpos0 = model.qpos0();
    let adr = model.jnt_qposadr();
    for e in 0..model.ffi().neq as usize {
        if model.eq_type()[e] != MjtEq::mjEQ_JOINT {
            continue;
        }
        let (j1, j2) = (model.eq_obj1id()[e], model.eq_obj2id()[e]);
        if j1 < 0 || j2 < 0 {
            continue;
        }
        let (y, x) = (adr[j1 as usize] as usize, adr[j2 as usize] as usize);
        let a = &model.eq_data()[e];
        let d = qpos[x] - qpos0[x];
        qpos[y] = qpos0[y] + a[0] + d * (a[1] + d * (a[2] + d * (a[3] + d * a[4])));
    }
}

/// The compiled model of a task variant, built on first use and shared, read-only, by every
/// instance in the process (as dog-stand's is): twelve instances would otherwise compile twelve
/// times and hold twelve copies of a model of about 27 MB (mostly meshes). The key is every
/// argument of [`build_task_model`].
pub fn shared_task_model(assets: &MyoSuiteAssets, tau: MuscleTimeConstants) -> Result<&'static MjModel> {
    type Key = (PathBuf, PathBuf, MuscleTimeConstants);
    static MODELS: OnceLock<Mutex<HashMap<Key, &'static MjModel>>> = OnceLock::new();
    let key = (assets.myo_sim_models.clone(), assets.myosuite_assets.clone(), tau);
    // Held while compiling: a second caller wants the same model and waits for it.
    let mut models = MODELS.get_or_init(Mutex::default).lock().unwrap_or_else(|poisoned| poisoned.into_inner());
    if let Some(&model) = models.get(&key) {
        return Ok(model);
    }
    let model: &'static MjModel = Box::leak(Box::new(build_task_model(assets, tau)?));
    models.insert(key, model);
    Ok(model)
}

/// The model of one task variant: myosuite's spec plus 14 motors, compiled, terrain hidden, with
/// the variant's muscle time constants.
pub fn build_task_model(assets: &MyoSuiteAssets, tau: MuscleTimeConstants) -> Result<MjModel> {
    let mut spec = assets.myosuite_spec()?;
    for joint in TRACKED_JOINTS {
        let act = spec.add_actuator().with_trntype(MjtTrn::mjTRN_JOINT);
        act.set_name(&format!("motor_{joint}")).map_err(|e| TaskError::Model(format!("naming motor_{joint}: {e}")))?;
        act.set_target(joint);
        act.set_to_motor();
        act.gear_mut()[0] = MOTOR_GEAR;
        act.set_ctrllimited(MjtLimited::mjLIMITED_TRUE);
        *act.ctrlrange_mut() = [-1.0, 1.0];
    }
    if tau == MuscleTimeConstants::Symmetric {
        for act in spec.actuator_iter_mut() {
            if act.dyntype() == MjtDyn::mjDYN_MUSCLE {
                let prm = act.dynprm_mut();
                prm[1] = SYMMETRIC_TAU;
                prm[0] = SYMMETRIC_TAU;
            }
        }
    }
    let mut model = spec.compile().map_err(|e| TaskError::Model(format!("compiling the MyoLeg task model: {e}")))?;
    model::hide_terrain(&mut model)?;
    check_model(&model)?;
    Ok(model)
}

/// The structural facts the task relies on.
fn check_model(model: &MjModel) -> Result<()> {
    let m = model.ffi();
    let (nq, nv, nu, na) = (m.nq, m.nv, m.nu, m.na);
    if (nq, nv, nu, na) != (35, 34, 94, 80) {
        return Err(TaskError::Model(format!(
            "MyoLeg task model has nq {nq}, nv {nv}, nu {nu}, na {na}; expected 35, 34, 94, 80"
        )));
    }
    if (m.opt.timestep - TIMESTEP).abs() > 1e-15 {
        return Err(TaskError::Model(format!("MyoLeg model timestep {} s; expected {TIMESTEP}", m.opt.timestep)));
    }
    for i in 0..NUM_MUSCLES {
        if model.actuator_dyntype()[i] != MjtDyn::mjDYN_MUSCLE || model.actuator_ctrlrange()[i] != [0.0, 1.0] {
            return Err(TaskError::Model(format!("actuator {i} is not a muscle with ctrlrange [0, 1]")));
        }
    }
    Ok(())
}
