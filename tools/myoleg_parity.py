"""Steps MyoSuite's MyoLeg model, loaded exactly as myosuite 3.0.0's myoLegWalk-v0 loads it, under
given muscle commands, and saves the trajectory for bppo's physics parity test
(crates/mujoco-tasks/tests/myoleg_parity.rs).

Loading path (myosuite/envs/myo/tasks/basic/__init__.py and leg/walk.py):
resolve_leg_xml("myolegs_with_torso.xml") -> ModelBuilder.from_xml_file(...).build()
-> geom "terrain" moved to z = -10 with alpha 0.

usage: myoleg_parity.py CTRL.npy SUBSTEPS OUT_DIR
  CTRL.npy  float64 (T, 80) muscle commands, one row per control step
  writes OUT_DIR/{qpos,qvel,act}.npy, float64 (T * SUBSTEPS, nq|nv|na), state after every
  mj_step, and OUT_DIR/model.txt (sizes and muscle dynprm).
"""

import os
import sys

import mujoco
import numpy as np
from myosuite.core.model_builder import ModelBuilder
from myosuite.envs.myo.assets._resolve import resolve_leg_xml


def load_like_myosuite() -> mujoco.MjModel:
    model, _spec = ModelBuilder.from_xml_file(resolve_leg_xml("myolegs_with_torso.xml")).build()
    tid = model.geom("terrain").id
    model.geom_rgba[tid, 3] = 0.0
    model.geom_pos[tid] = np.array([0.0, 0.0, -10.0])
    return model


def main() -> None:
    ctrl_path, substeps, out_dir = sys.argv[1], int(sys.argv[2]), sys.argv[3]
    model = load_like_myosuite()
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, 0)
    ctrl = np.load(ctrl_path)
    assert ctrl.shape[1] == model.nu, (ctrl.shape, model.nu)
    n = ctrl.shape[0] * substeps
    qpos = np.empty((n, model.nq))
    qvel = np.empty((n, model.nv))
    act = np.empty((n, model.na))
    k = 0
    for row in ctrl:
        data.ctrl[:] = row
        for _ in range(substeps):
            mujoco.mj_step(model, data)
            qpos[k], qvel[k], act[k] = data.qpos, data.qvel, data.act
            k += 1
    os.makedirs(out_dir, exist_ok=True)
    np.save(os.path.join(out_dir, "qpos.npy"), qpos)
    np.save(os.path.join(out_dir, "qvel.npy"), qvel)
    np.save(os.path.join(out_dir, "act.npy"), act)
    dynprm = sorted({tuple(r[:3]) for r in model.actuator_dynprm})
    with open(os.path.join(out_dir, "model.txt"), "w") as f:
        f.write(
            f"nq {model.nq} nv {model.nv} nu {model.nu} na {model.na} nbody {model.nbody} "
            f"ngeom {model.ngeom} neq {model.neq} timestep {model.opt.timestep!r} dynprm {dynprm}\n"
        )


if __name__ == "__main__":
    main()
