//! Loading MyoSuite's `myolegs_with_torso.xml` the way myosuite 3.0.0 loads it, and the bppo edits
//! on top of it (14 joint motors, the muscle-dynamics variants).
//!
//! myosuite (`envs/myo/assets/_resolve.py::resolve_leg_xml`, then
//! `utils/asset_path_resolver.py::resolve_model_xml_path`, then `core/model_builder.py`) does three
//! things before `MjSpec.compile()`:
//! 1. every `../myo_sim/<tail>` path of the host file resolves to the pip `myo_sim/models/<tail>`
//!    when that file exists, otherwise to myosuite's bundled fallback
//!    `myosuite/envs/myo/assets/<tail>` (the rigid torso fragments);
//! 2. the scene include `myosuite_scene.xml` is replaced by myo_sim's `myosuite_scene_noPedestal.xml`
//!    (floor at z = 0, no pedestal cylinder);
//! 3. mesh files that the bundled torso fragment names relative to itself (`torso_lowpoly.stl`)
//!    are made absolute.
//!
//! After compiling, the walk environment moves geom `terrain` (an all-zero height field) to
//! z = -10 and makes it transparent. We do the same with absolute include paths in an in-memory
//! copy of the host XML (no file is written) and an `MjSpec` edit for the torso mesh.

use std::path::{Path, PathBuf};

use crate::error::{Result, TaskError};
use mujoco_rs::prelude::*;

/// Where the installed Python packages live (the pinned `.venv` made by `cargo xtask setup`).
#[derive(Clone, Debug)]
pub struct MyoSuiteAssets {
    /// `.../site-packages/myo_sim/models`.
    pub myo_sim_models: PathBuf,
    /// `.../site-packages/myosuite/envs/myo/assets`.
    pub myosuite_assets: PathBuf,
}

impl MyoSuiteAssets {
    /// Finds `myosuite` and `myo_sim` in the Python environment ([`crate::assets::package_dir`]).
    pub fn locate() -> Result<Self> {
        let myo_sim_models = crate::assets::package_dir("myo_sim")?.join("models");
        let myosuite_assets = crate::assets::package_dir("myosuite")?.join("envs").join("myo").join("assets");
        Self::from_dirs(myo_sim_models, myosuite_assets)
    }

    fn from_dirs(myo_sim_models: PathBuf, myosuite_assets: PathBuf) -> Result<Self> {
        for p in [&myo_sim_models, &myosuite_assets] {
            if !p.is_dir() {
                return Err(TaskError::Assets(format!(
                    "{} does not exist; bppo needs myosuite==3.0.0 with myo-sim 0.2.3 (`pip install \"bppo[myoleg]\"`)",
                    p.display()
                )));
            }
        }
        Ok(Self { myo_sim_models, myosuite_assets })
    }

    /// The host model file.
    pub fn host_xml(&self) -> PathBuf {
        self.myosuite_assets.join("leg").join("myolegs_with_torso.xml")
    }

    /// MyoSuite's shipped reference gait cycle.
    pub fn gait_cycle_csv(&self) -> PathBuf {
        self.myosuite_assets.join("leg").join("sample_gait_cycle.csv")
    }

    /// Resolution rule 1 of the module docs for the tail after `../myo_sim/`.
    fn resolve_myo_sim(&self, tail: &str) -> Result<PathBuf> {
        // Rule 2: leg hosts use the pedestal-free scene variant.
        let tail = if tail == "scene/myosuite_scene.xml" { "scene/myosuite_scene_noPedestal.xml" } else { tail };
        let pip = self.myo_sim_models.join(tail);
        if pip.is_file() {
            return Ok(pip);
        }
        let bundled = self.myosuite_assets.join(tail);
        if bundled.is_file() {
            return Ok(bundled);
        }
        Err(TaskError::Assets(format!(
            "../myo_sim/{tail} resolves neither to {} nor to {}",
            pip.display(),
            bundled.display()
        )))
    }

    /// The host XML with every `../myo_sim/` path made absolute (rules 1 and 2), plus the
    /// directories of bundled fragments, where their relative mesh files live (rule 3).
    fn rewritten_host(&self) -> Result<(String, Vec<PathBuf>)> {
        let host = self.host_xml();
        let text = std::fs::read_to_string(&host).map_err(|e| TaskError::io(&host, e))?;
        let mut out = String::with_capacity(text.len() + 4096);
        let mut bundled_dirs = Vec::new();
        let mut rest = text.as_str();
        // Attribute values are quoted with ' or "; a `../myo_sim/` path always starts a value.
        while let Some(pos) = rest.find("../myo_sim/") {
            let quote = rest[..pos].chars().last();
            if !matches!(quote, Some('"') | Some('\'')) {
                return Err(TaskError::Assets(format!("{}: unexpected unquoted ../myo_sim/ path", host.display())));
            }
            let quote = quote.unwrap();
            out.push_str(&rest[..pos]);
            let after = &rest[pos + "../myo_sim/".len()..];
            let end = after
                .find(quote)
                .ok_or_else(|| TaskError::Assets(format!("{}: unterminated attribute", host.display())))?;
            let tail = &after[..end];
            let resolved = if tail.is_empty() {
                // compiler meshdir / texturedir = '../myo_sim/' -> the myo_sim models root.
                self.myo_sim_models.clone()
            } else {
                let p = self.resolve_myo_sim(tail)?;
                if p.starts_with(&self.myosuite_assets) {
                    bundled_dirs.push(p.parent().unwrap().to_path_buf());
                }
                p
            };
            let s =
                resolved.to_str().ok_or_else(|| TaskError::Assets(format!("non-UTF-8 path {}", resolved.display())))?;
            if s.contains(quote) {
                return Err(TaskError::Assets(format!("path {s} contains a quote character")));
            }
            out.push_str(s);
            rest = &after[end..];
        }
        out.push_str(rest);
        Ok((out, bundled_dirs))
    }

    /// The spec myosuite compiles, before any bppo edit.
    pub fn myosuite_spec(&self) -> Result<MjSpec> {
        let (xml, bundled_dirs) = self.rewritten_host()?;
        let mut spec = MjSpec::from_xml_string(&xml)
            .map_err(|e| TaskError::Assets(format!("parsing {} (rewritten): {e}", self.host_xml().display())))?;
        for mesh in spec.mesh_iter_mut() {
            let file = mesh.file().to_string();
            if file.is_empty() || Path::new(&file).is_absolute() || self.myo_sim_models.join(&file).is_file() {
                continue;
            }
            if let Some(dir) = bundled_dirs.iter().find(|d| d.join(&file).is_file()) {
                let abs = dir.join(&file);
                mesh.set_file(abs.to_str().ok_or_else(|| TaskError::Assets("non-UTF-8 mesh path".into()))?);
            }
        }
        Ok(spec)
    }
}

/// The post-compile edit of myosuite's walk environment: geom `terrain` to z = -10, alpha 0.
pub fn hide_terrain(model: &mut MjModel) -> Result<()> {
    let id = model
        .name_to_id(MjtObjBase::mjOBJ_GEOM, "terrain")
        .ok_or_else(|| TaskError::Assets("the MyoLeg model has no geom named terrain".into()))?;
    model.geom_pos_mut()[id] = [0.0, 0.0, -10.0];
    model.geom_rgba_mut()[id][3] = 0.0;
    Ok(())
}

/// The unmodified 80-muscle model exactly as myosuite's `myoLegWalk-v0` holds it after its
/// constructor (compiled spec, terrain moved). Used by the physics parity test.
pub fn load_myosuite_model(assets: &MyoSuiteAssets) -> Result<MjModel> {
    let mut spec = assets.myosuite_spec()?;
    let mut model = spec.compile().map_err(|e| TaskError::Assets(format!("compiling the MyoLeg model: {e}")))?;
    hide_terrain(&mut model)?;
    Ok(model)
}
