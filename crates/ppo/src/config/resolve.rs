//! Resolving a configuration in layers: preset -> TOML file -> `key=value` overrides -> flags.

use super::*;

/// Settings given as typed values (the command line's flags); they override every other layer.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Flags {
    pub condition: Option<Condition>,
    pub head: Option<HeadKind>,
    pub seed: Option<u64>,
    pub total_steps: Option<u64>,
    pub num_envs: Option<usize>,
    pub precision: Option<Precision>,
}

impl Flags {
    fn apply(&self, cfg: &mut TrainConfig) {
        if let Some(c) = self.condition {
            cfg.condition = c;
        }
        if let Some(h) = self.head {
            cfg.head = h;
        }
        if let Some(s) = self.seed {
            cfg.seed = s;
        }
        if let Some(s) = self.total_steps {
            cfg.total_steps = s;
        }
        if let Some(n) = self.num_envs {
            cfg.num_envs = n;
        }
        if let Some(p) = self.precision {
            cfg.precision = p;
        }
    }
}

/// Builds a configuration from a preset, an optional TOML file (a partial table over the preset),
/// `key=value` overrides with dotted keys and TOML values (`learning_rate=1e-3`,
/// `network.activation="relu"`, `task.options.action-dim="8"`), then the typed `flags`. Unknown
/// keys are errors.
pub fn resolve(preset: Preset, file: Option<&str>, overrides: &[String], flags: &Flags) -> Result<TrainConfig> {
    let base = TrainConfig::preset(preset);
    let mut value = toml::Value::try_from(&base)?;
    if let Some(text) = file {
        let patch: toml::Value =
            toml::from_str(text).map_err(|e| PpoError::Config(format!("config file is not valid TOML: {e}")))?;
        merge(&mut value, patch);
    }
    for o in overrides {
        let (key, raw) =
            o.split_once('=').ok_or_else(|| PpoError::Config(format!("override {o:?}: expected KEY=VALUE")))?;
        let parsed: toml::Value = match toml::from_str::<toml::Table>(&format!("v = {raw}")) {
            Ok(mut t) => t.remove("v").unwrap(),
            // Bare words (relu, latent) are taken as strings.
            Err(_) => toml::Value::String(raw.to_string()),
        };
        set_path(&mut value, key.trim(), parsed).map_err(|e| PpoError::Config(format!("override {o:?}: {e}")))?;
    }
    let mut cfg: TrainConfig = value
        .try_into()
        .map_err(|e: toml::de::Error| PpoError::Config(format!("invalid configuration: {}", e.message())))?;
    flags.apply(&mut cfg);
    // SB3's latent interface box belongs to the Gaussian heads: a Beta head samples inside the
    // action box and has no latent sample to clip. A box that comes from the preset is therefore
    // dropped for Beta (the resolved config.toml records it as absent); asking for a box and a Beta
    // head explicitly stays an error (`validate`).
    let explicit_box = overrides.iter().any(|o| o.split_once('=').is_some_and(|(k, _)| k.trim() == "latent_box"))
        || file.is_some_and(|t| toml::from_str::<toml::Table>(t).is_ok_and(|t| t.contains_key("latent_box")));
    if !cfg.head.has_latent_gaussian() && !explicit_box {
        cfg.latent_box = None;
    }
    cfg.validate()?;
    Ok(cfg)
}

fn merge(base: &mut toml::Value, patch: toml::Value) {
    match (base, patch) {
        (toml::Value::Table(b), toml::Value::Table(p)) => {
            for (k, v) in p {
                match b.get_mut(&k) {
                    Some(slot) if slot.is_table() && v.is_table() && k != "options" => merge(slot, v),
                    _ => {
                        b.insert(k, v);
                    }
                }
            }
        }
        (b, p) => *b = p,
    }
}

fn set_path(root: &mut toml::Value, key: &str, v: toml::Value) -> Result<()> {
    let parts: Vec<&str> = key.split('.').collect();
    let mut cur = root;
    for (i, p) in parts.iter().enumerate() {
        let table =
            cur.as_table_mut().ok_or_else(|| PpoError::Config(format!("{} is not a table", parts[..i].join("."))))?;
        if i + 1 == parts.len() {
            // task.options values are strings.
            let v = if i > 0 && parts[i - 1] == "options" && !v.is_str() {
                toml::Value::String(v.to_string().trim_matches('"').to_string())
            } else {
                v
            };
            table.insert(p.to_string(), v);
            return Ok(());
        }
        if !table.contains_key(*p) {
            // Tables that a default configuration leaves out of its TOML.
            if *p == "options" || (i == 0 && *p == "gsde") {
                table.insert(p.to_string(), toml::Value::Table(Default::default()));
            } else {
                return Err(PpoError::Config(format!("unknown configuration key {key:?}")));
            }
        }
        cur = table.get_mut(*p).unwrap();
    }
    Ok(())
}
