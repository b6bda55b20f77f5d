//! Checkpoints: one safetensors file holding weights, optimiser moments, normaliser statistics and
//! the environment snapshot, with the JSON [`CheckpointMeta`] in its `__metadata__` under `"bppo"`
//! and also as a sidecar `.json` next to it. Every checkpoint is a complete training state, so the
//! run's `resume.safetensors` uses the same format.
//!
//! Tensors: `actor`, `critic` (flat parameter vectors in the run's precision, layer layout of
//! [`nn::mlp::Mlp`]), `log_std` (f64), `obs_rms.mean`, `obs_rms.var` (f64, when observations are
//! normalised: environment 0's statistics, the policy's), `obs_rms.env<i>.mean` and `.var` (the
//! other environments' statistics, for resuming), `adam.m`, `adam.v` (f64, over `[actor, critic, log_std]`), `env.obs` (the current
//! normalised observations), `env.actions.<i>` (executed actions of environment `i` since its last
//! reset; see [`envs::vec_env`]).
//!
//! Writes are atomic (`NAME.tmp` in the same directory, fsync, rename, fsync of the directory).
//! `checkpoints.sha256` in the run directory lists the SHA-256 of every checkpoint file
//! (`sha256sum` format, sorted by path).

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use crate::error::{PpoError, Result};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::config::{Precision, TrainConfig};
use crate::head::ActionHead;
use crate::normalize::{ObsNormalizer, RewardNormalizer, RunningMeanStd};
use crate::policy::{Policy, PolicyEval};
use nn::mlp::Mlp;
use nn::real::Real;

pub const FORMAT: &str = "bppo-checkpoint-1";

/// The revision of the code that wrote a file: `git rev-parse HEAD` at build time, or "unknown".
pub const CODE_REVISION: &str = env!("BPPO_CODE_REVISION");

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CheckpointKind {
    /// At a configured environment-step count (`checkpoint_steps`).
    Scheduled,
    /// Every `checkpoint_every` steps.
    Periodic,
    /// The end of the run.
    Final,
    /// The rolling resume state.
    Resume,
}

/// A ChaCha8 stream position, exactly restorable.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct RngState {
    pub seed_hex: String,
    pub stream: u64,
    /// 128-bit word position, decimal.
    pub word_pos: String,
}

impl RngState {
    pub fn of(rng: &ChaCha8Rng) -> Self {
        Self {
            seed_hex: hex::encode(rng.get_seed()),
            stream: rng.get_stream(),
            word_pos: rng.get_word_pos().to_string(),
        }
    }

    pub fn restore(&self) -> Result<ChaCha8Rng> {
        let bytes =
            hex::decode(&self.seed_hex).map_err(|e| PpoError::Checkpoint(format!("RNG seed is not hex: {e}")))?;
        let seed: [u8; 32] = bytes.try_into().map_err(|_| PpoError::Checkpoint("RNG seed must be 32 bytes".into()))?;
        let mut rng = ChaCha8Rng::from_seed(seed);
        rng.set_stream(self.stream);
        rng.set_word_pos(
            self.word_pos.parse::<u128>().map_err(|e| PpoError::Checkpoint(format!("RNG word position: {e}")))?,
        );
        Ok(rng)
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AdamMeta {
    pub t: u64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EnvMeta {
    pub base_seed: u64,
    pub episode: Vec<u64>,
    pub episode_return: Vec<f64>,
    pub episode_length: Vec<usize>,
}

/// The JSON metadata of a checkpoint.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CheckpointMeta {
    pub format: String,
    pub kind: CheckpointKind,
    /// Environment steps taken when the checkpoint was written (all environments together).
    pub step: u64,
    /// Rollout/update iterations completed.
    pub iteration: u64,
    pub precision: Precision,
    pub actor_sizes: Vec<usize>,
    pub critic_sizes: Vec<usize>,
    pub head: ActionHead,
    pub code_revision: String,
    /// Observation normaliser count of environment 0, the policy's (mean and var are the
    /// tensors `obs_rms.mean` and `obs_rms.var`).
    pub obs_rms_count: Option<f64>,
    /// Counts of environments 1, 2, ... (tensors `obs_rms.env{i}.mean` and `.var`), for resuming.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub obs_rms_env_counts: Vec<f64>,
    pub reward_normalizer: Option<RewardNormalizer>,
    pub adam: AdamMeta,
    pub rng_action: RngState,
    pub rng_update: RngState,
    pub env: EnvMeta,
    /// Data rows of `metrics.csv` written when this state was saved.
    pub metrics_rows: u64,
    pub config: TrainConfig,
}

/// Named tensors to write: f32 or f64 data as little-endian bytes.
pub struct TensorSet {
    items: Vec<(String, safetensors::Dtype, Vec<usize>, Vec<u8>)>,
}

impl Default for TensorSet {
    fn default() -> Self {
        Self::new()
    }
}

impl TensorSet {
    pub fn new() -> Self {
        Self { items: Vec::new() }
    }
    pub fn push<T: Real>(&mut self, name: &str, data: &[T]) {
        self.items.push((name.to_string(), T::safetensors_dtype(), vec![data.len()], T::to_le_bytes_vec(data)));
    }
    pub fn to_bytes(&self, meta: &CheckpointMeta) -> Result<Vec<u8>> {
        let views: Vec<(String, safetensors::tensor::TensorView<'_>)> = self
            .items
            .iter()
            .map(|(n, d, s, b)| Ok((n.clone(), safetensors::tensor::TensorView::new(*d, s.clone(), b)?)))
            .collect::<Result<_>>()?;
        let info = HashMap::from([("bppo".to_string(), serde_json::to_string(meta)?)]);
        canonical_header(safetensors::serialize(views, Some(info))?)
    }
}

/// Rewrites a safetensors header with its JSON keys sorted. `safetensors::serialize` takes the
/// metadata as a `HashMap`, whose iteration order varies between processes, so two runs of the same
/// training would otherwise write checkpoints that differ byte for byte. Tensor offsets are relative
/// to the data section and do not change.
pub fn canonical_header(bytes: Vec<u8>) -> Result<Vec<u8>> {
    if bytes.len() < 8 {
        return Err(PpoError::Checkpoint(format!("safetensors buffer of {} bytes has no header", bytes.len())));
    }
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    if bytes.len() < 8 + n {
        return Err(PpoError::Checkpoint(format!("safetensors header length {n} exceeds the buffer")));
    }
    // serde_json's Map is a BTreeMap (no `preserve_order`), so this sorts keys at every level.
    let header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n])?;
    let mut text = serde_json::to_vec(&header)?;
    // The format pads the header with spaces to a multiple of 8 bytes.
    while text.len() % 8 != 0 {
        text.push(b' ');
    }
    let mut out = Vec::with_capacity(8 + text.len() + bytes.len() - 8 - n);
    out.extend_from_slice(&(text.len() as u64).to_le_bytes());
    out.extend_from_slice(&text);
    out.extend_from_slice(&bytes[8 + n..]);
    Ok(out)
}

/// A parsed checkpoint file.
pub struct CheckpointFile {
    pub meta: CheckpointMeta,
    bytes: Vec<u8>,
}

impl CheckpointFile {
    pub fn read(path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(PpoError::io(format!("reading checkpoint {}", path.display())))?;
        let (_, md) = safetensors::SafeTensors::read_metadata(&bytes)
            .map_err(|e| PpoError::Checkpoint(format!("{} is not a safetensors file: {e}", path.display())))?;
        let json = md
            .metadata()
            .as_ref()
            .and_then(|m| m.get("bppo"))
            .ok_or_else(|| PpoError::Checkpoint(format!("{} has no bppo metadata", path.display())))?;
        let meta: CheckpointMeta = serde_json::from_str(json)
            .map_err(|e| PpoError::Checkpoint(format!("bppo metadata of {}: {e}", path.display())))?;
        if meta.format != FORMAT {
            return Err(PpoError::Checkpoint(format!(
                "{}: checkpoint format {:?}, expected {FORMAT:?}",
                path.display(),
                meta.format
            )));
        }
        Ok(Self { meta, bytes })
    }

    pub fn tensor<T: Real>(&self, name: &str) -> Result<Vec<T>> {
        let st =
            safetensors::SafeTensors::deserialize(&self.bytes).map_err(|e| PpoError::Checkpoint(format!("{e}")))?;
        let v = st.tensor(name).map_err(|e| PpoError::Checkpoint(format!("checkpoint tensor {name}: {e}")))?;
        if v.dtype() != T::safetensors_dtype() {
            return Err(PpoError::Checkpoint(format!(
                "checkpoint tensor {name} has dtype {:?}, expected {}",
                v.dtype(),
                T::NAME
            )));
        }
        Ok(T::from_le_bytes_slice(v.data()))
    }

    /// A raw `__metadata__` entry other than `"bppo"`.
    pub fn raw_metadata(&self, key: &str) -> Option<String> {
        let (_, md) = safetensors::SafeTensors::read_metadata(&self.bytes).ok()?;
        md.metadata().as_ref()?.get(key).cloned()
    }

    pub fn has_tensor(&self, name: &str) -> bool {
        safetensors::SafeTensors::deserialize(&self.bytes).map(|st| st.tensor(name).is_ok()).unwrap_or(false)
    }

    /// The policy with its frozen observation normaliser, in the checkpoint's precision.
    pub fn policy<T: Real>(&self) -> Result<Policy<T>> {
        let m = &self.meta;
        let mut actor = Mlp::<T>::new(&m.actor_sizes, m.config.network.activation);
        let mut critic = Mlp::<T>::new(&m.critic_sizes, m.config.network.activation);
        let a = self.tensor::<T>("actor")?;
        let c = self.tensor::<T>("critic")?;
        if a.len() != actor.num_params() || c.len() != critic.num_params() {
            return Err(PpoError::Checkpoint(format!(
                "checkpoint networks have {} / {} parameters; sizes {:?} / {:?} need {} / {}",
                a.len(),
                c.len(),
                m.actor_sizes,
                m.critic_sizes,
                actor.num_params(),
                critic.num_params()
            )));
        }
        actor.params = a;
        critic.params = c;
        let log_std = self.tensor::<f64>("log_std")?;
        let obs_normalizer = match m.obs_rms_count {
            Some(count) => Some(ObsNormalizer {
                rms: RunningMeanStd { mean: self.tensor("obs_rms.mean")?, var: self.tensor("obs_rms.var")?, count },
                clip: m.config.obs_clip,
            }),
            None => None,
        };
        Ok(Policy { actor, critic, log_std, head: m.head.clone(), obs_normalizer })
    }
}

/// A checkpoint loaded for evaluation: the policy (frozen normaliser included) and its metadata.
pub struct LoadedPolicy {
    pub policy: Box<dyn PolicyEval>,
    pub meta: CheckpointMeta,
}

/// Loads a checkpoint file for evaluation (any precision).
pub fn load_policy(path: &Path) -> Result<LoadedPolicy> {
    let file = CheckpointFile::read(path)?;
    let policy: Box<dyn PolicyEval> = match file.meta.precision {
        Precision::F32 => Box::new(file.policy::<f32>()?),
        Precision::F64 => Box::new(file.policy::<f64>()?),
    };
    Ok(LoadedPolicy { policy, meta: file.meta })
}

/// Checkpoint file name for a step: `step-000003000320` (+ `.safetensors` / `.json`), zero-padded
/// so that lexical and numeric order agree; the step itself is also in the metadata.
pub fn checkpoint_stem(step: u64) -> String {
    format!("step-{step:012}")
}

/// Checkpoints of a run directory, sorted by step, parsed from `checkpoints/*.json` sidecars.
pub fn list_checkpoints(run_dir: &Path) -> Result<Vec<(u64, PathBuf)>> {
    let dir = run_dir.join("checkpoints");
    let mut out = Vec::new();
    for e in std::fs::read_dir(&dir).map_err(PpoError::io(format!("reading {}", dir.display())))? {
        let p = e.map_err(PpoError::io(format!("reading {}", dir.display())))?.path();
        if p.extension().and_then(|x| x.to_str()) == Some("safetensors") {
            let stem = p.file_stem().and_then(|s| s.to_str()).unwrap_or("");
            if let Some(step) = stem.strip_prefix("step-").and_then(|s| s.parse::<u64>().ok()) {
                out.push((step, p));
            }
        }
    }
    out.sort();
    Ok(out)
}
