//! Study specifications: which runs (conditions x seeds), how long, which checkpoints, and which
//! analyses. A spec is a TOML file or the name of a built-in (`quick`, `paper-dog`, `paper-myoleg`).

use std::collections::BTreeMap;
use std::path::Path;

use crate::error::{Result, StudyError};
use envs::TaskSpec;
use ppo::config::Preset;
use ppo::head::HeadKind;
use ppo::objective::{Condition, Objective};
use serde::{Deserialize, Serialize};

/// Built-in specs, selectable by name.
pub const BUILTIN: &[(&str, &str)] = &[
    ("quick", include_str!("builtin/quick.toml")),
    ("paper-dog", include_str!("builtin/paper-dog.toml")),
    ("paper-myoleg", include_str!("builtin/paper-myoleg.toml")),
    ("dims", include_str!("builtin/dims.toml")),
    ("dims-controlled", include_str!("builtin/dims-controlled.toml")),
    ("ent-sweep", include_str!("builtin/ent-sweep.toml")),
    ("dispersion", include_str!("builtin/dispersion.toml")),
    ("myoleg-10m", include_str!("builtin/myoleg-10m.toml")),
];

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StudySpec {
    pub name: String,
    /// What the study's budget can and cannot show, printed under the report's title.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub note: Option<String>,
    pub task: TaskSpec,
    /// A task axis: when given, every condition runs on every one of these tasks (run labels
    /// `TASK-CONDITION`), and the report compares the tasks (the action-dimension table and figure)
    /// instead of the single-task tables. `task` is then unused.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub tasks: Vec<TaskAxis>,
    /// Trainer preset.
    pub preset: Preset,
    pub seeds: Vec<u64>,
    /// Environment steps per run (a condition may override).
    pub steps: u64,
    /// Step-matched checkpoints the trainer writes (a condition may override).
    pub checkpoints: Vec<u64>,
    /// Checkpoints that are evaluated and audited; a subset of `checkpoints`.
    pub evaluate_at: Vec<u64>,
    pub conditions: Vec<ConditionSpec>,
    #[serde(default)]
    pub analyses: Analyses,
    /// Extra trainer overrides (`key = value`, passed as `--set key=value`) applied to every run.
    #[serde(default)]
    pub overrides: BTreeMap<String, toml::Value>,
}

/// One task of a study's task axis.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaskAxis {
    /// Short label used in run labels (`hopper`, `dog`).
    pub label: String,
    pub task: TaskSpec,
}

/// One row of the study: an entropy condition (or mean penalty) with its policy head and task options.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConditionSpec {
    /// Unique label used in run names and tables (`latent`, `filter`, ...).
    pub label: String,
    /// Trainer condition.
    pub condition: Condition,
    /// Policy head (default `tanh`).
    #[serde(default)]
    pub head: Option<HeadKind>,
    #[serde(default)]
    pub task_options: BTreeMap<String, String>,
    #[serde(default)]
    pub steps: Option<u64>,
    #[serde(default)]
    pub checkpoints: Option<Vec<u64>>,
    #[serde(default)]
    pub evaluate_at: Option<Vec<u64>>,
    #[serde(default)]
    pub overrides: BTreeMap<String, toml::Value>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Analyses {
    /// Stochastic and deterministic episodes per canonical evaluation (the paper: 30 + 30).
    #[serde(default = "default_episodes")]
    pub episodes: u32,
    #[serde(default = "yes")]
    pub eval: bool,
    #[serde(default = "yes")]
    pub margins: bool,
    #[serde(default)]
    pub common_states: bool,
    /// Episodes each policy donates to the common-state audit (the paper: 10).
    #[serde(default = "default_donor_episodes")]
    pub common_state_episodes: u32,
    /// Independent frozen buffers for the gradient audit; 0 disables it.
    #[serde(default)]
    pub gradient_buffers: u32,
    /// Seeds whose checkpoints get the gradient audit (default: all).
    #[serde(default)]
    pub gradient_seeds: Option<Vec<u64>>,
    /// Condition labels that get the gradient audit (default: every condition whose head has a
    /// Gaussian mean and log sigma, the heads the audit decomposes).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gradient_conditions: Option<Vec<String>>,
    /// Checkpoints that get the gradient audit (default: every checkpoint in `evaluate_at`); each
    /// must be evaluated.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gradient_at: Option<Vec<u64>>,
}

fn default_episodes() -> u32 {
    30
}
fn default_donor_episodes() -> u32 {
    10
}
fn yes() -> bool {
    true
}

impl Default for Analyses {
    fn default() -> Self {
        Self {
            episodes: default_episodes(),
            eval: true,
            margins: true,
            common_states: false,
            common_state_episodes: default_donor_episodes(),
            gradient_buffers: 0,
            gradient_seeds: None,
            gradient_conditions: None,
            gradient_at: None,
        }
    }
}

/// A condition with every per-condition default resolved.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ResolvedCondition {
    pub label: String,
    /// The task-axis label this run belongs to, and the condition's own label (studies with a task
    /// axis; `None` otherwise).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub axis: Option<(String, String)>,
    pub condition: Condition,
    pub head: HeadKind,
    pub task: TaskSpec,
    pub steps: u64,
    pub checkpoints: Vec<u64>,
    pub evaluate_at: Vec<u64>,
    pub overrides: BTreeMap<String, toml::Value>,
}

impl StudySpec {
    /// `arg` is a path to a TOML file or the name of a built-in spec.
    pub fn load(arg: &str) -> Result<Self> {
        if let Some((_, text)) = BUILTIN.iter().find(|(name, _)| *name == arg) {
            return Self::parse(text, &format!("built-in spec {arg:?}"));
        }
        let path = Path::new(arg);
        if !path.exists() {
            let names: Vec<_> = BUILTIN.iter().map(|(n, _)| *n).collect();
            return Err(StudyError::Spec(format!(
                "study spec {arg:?} is neither a file nor a built-in spec (built-ins: {})",
                names.join(", ")
            )));
        }
        let text =
            std::fs::read_to_string(path).map_err(StudyError::io(format!("reading study spec {}", path.display())))?;
        Self::parse(&text, &path.display().to_string())
    }

    pub fn parse(text: &str, origin: &str) -> Result<Self> {
        let spec: StudySpec =
            toml::from_str(text).map_err(|e| StudyError::Spec(format!("parsing study spec {origin}: {e}")))?;
        spec.validate().map_err(|e| StudyError::Spec(format!("invalid study spec {origin}: {e}")))?;
        Ok(spec)
    }

    pub fn validate(&self) -> Result<()> {
        if self.name.is_empty() || !self.name.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_') {
            return Err(StudyError::Spec(format!(
                "name {:?} must be non-empty and use only letters, digits, '-' and '_'",
                self.name
            )));
        }
        if self.seeds.is_empty() {
            return Err(StudyError::Spec("seeds is empty; expected at least one training seed".into()));
        }
        let mut seen = std::collections::BTreeSet::new();
        for s in &self.seeds {
            if !seen.insert(s) {
                return Err(StudyError::Spec(format!("seed {s} is listed twice in seeds")));
            }
        }
        if self.conditions.is_empty() {
            return Err(StudyError::Spec("conditions is empty; expected at least one [[conditions]] table".into()));
        }
        let mut labels = std::collections::BTreeSet::new();
        for c in self.resolved_conditions() {
            if !labels.insert(c.label.clone()) {
                return Err(StudyError::Spec(format!("condition label {:?} is used twice", c.label)));
            }
            if c.label.is_empty() || !c.label.chars().all(|ch| ch.is_ascii_alphanumeric() || ch == '-' || ch == '_') {
                return Err(StudyError::Spec(format!(
                    "condition label {:?} must use only letters, digits, '-' and '_'",
                    c.label
                )));
            }
            Objective::check(c.condition, c.head)
                .map_err(|e| StudyError::Spec(format!("condition {:?}: {e}", c.label)))?;
            if c.steps == 0 {
                return Err(StudyError::Spec(format!("steps of {:?} is 0; expected a positive step budget", c.label)));
            }
            for &ck in &c.checkpoints {
                if ck == 0 || ck > c.steps {
                    return Err(StudyError::Spec(format!(
                        "checkpoint {ck} of {:?} is outside 1..={} (the step budget)",
                        c.label, c.steps
                    )));
                }
            }
            for &e in &c.evaluate_at {
                if !c.checkpoints.contains(&e) {
                    return Err(StudyError::Spec(format!(
                        "evaluate_at step {e} of {:?} is not one of its checkpoints {:?}",
                        c.label, c.checkpoints
                    )));
                }
            }
        }
        if self.analyses.episodes == 0 {
            return Err(StudyError::Spec("analyses.episodes is 0; expected at least one evaluation episode".into()));
        }
        if self.analyses.common_states && self.analyses.common_state_episodes == 0 {
            return Err(StudyError::Spec("analyses.common_state_episodes is 0 while common_states is enabled".into()));
        }
        if let Some(labels) = &self.analyses.gradient_conditions {
            let conditions = self.resolved_conditions();
            for l in labels {
                match conditions.iter().find(|c| &c.label == l) {
                    None => {
                        return Err(StudyError::Spec(format!(
                            "gradient condition {l:?} is not one of the condition labels"
                        )));
                    }
                    Some(c) if !c.head.has_latent_gaussian() => {
                        return Err(StudyError::Spec(format!(
                            "gradient condition {l:?} has a {} head; the gradient audit decomposes a Gaussian mean and log sigma",
                            c.head
                        )));
                    }
                    Some(_) => {}
                }
            }
        }
        for c in self.resolved_conditions() {
            self.check_reachable(&c)?;
        }
        if let Some(gs) = &self.analyses.gradient_seeds {
            for s in gs {
                if !self.seeds.contains(s) {
                    return Err(StudyError::Spec(format!(
                        "gradient seed {s} is not one of the study seeds {:?}",
                        self.seeds
                    )));
                }
            }
        }
        if let Some(steps) = &self.analyses.gradient_at {
            for s in steps {
                if !self.resolved_conditions().iter().any(|c| c.evaluate_at.contains(s)) {
                    return Err(StudyError::Spec(format!(
                        "gradient_at step {s} is not an evaluate_at step of any condition"
                    )));
                }
            }
        }
        Ok(())
    }

    /// Environment steps per rollout of a condition's training runs (the preset with the overrides).
    pub fn rollout_steps(&self, c: &ResolvedCondition) -> Result<u64> {
        let sets: Vec<String> = c.overrides.iter().map(|(k, v)| format!("{k}={v}")).collect();
        let cfg = ppo::config::resolve(self.preset, None, &sets, &ppo::config::Flags::default())
            .map_err(|e| StudyError::Spec(format!("the trainer configuration of {:?}: {e}", c.label)))?;
        Ok(cfg.batch_size() as u64)
    }

    /// The step rule: a run trains `steps` rounded down to whole rollouts, and writes a checkpoint at
    /// the end of the rollout that reaches each checkpoint step, named by that rollout's step. So
    /// the step budget, every checkpoint and every evaluated step must be whole rollouts, or the
    /// analysis jobs would ask for checkpoints that are never written.
    fn check_reachable(&self, c: &ResolvedCondition) -> Result<()> {
        let batch = self.rollout_steps(c)?;
        let check = |what: &str, step: u64| -> Result<()> {
            if !step.is_multiple_of(batch) {
                let below = step / batch * batch;
                let nearest = if below == 0 {
                    format!("the nearest reachable step is {batch}")
                } else {
                    format!("the nearest reachable steps are {below} and {}", below + batch)
                };
                return Err(StudyError::Spec(format!(
                    "{what} {step} of {:?} is not a whole number of rollouts ({batch} steps each under preset {}); {nearest}",
                    c.label, self.preset
                )));
            }
            Ok(())
        };
        check("steps", c.steps)?;
        for &k in &c.checkpoints {
            check("checkpoint", k)?;
        }
        Ok(())
    }

    pub fn resolved_conditions(&self) -> Vec<ResolvedCondition> {
        if self.tasks.is_empty() {
            return self.conditions.iter().map(|c| self.resolve_on(c, &self.task, None)).collect();
        }
        self.tasks
            .iter()
            .flat_map(|t| self.conditions.iter().map(move |c| self.resolve_on(c, &t.task, Some(&t.label))))
            .collect()
    }

    /// The same plan at `factor` of its step budgets and evaluation episodes, for a small machine:
    /// every step budget, checkpoint and evaluated step becomes the nearest whole number of
    /// rollouts (at least one), the episode counts and the gradient audit's buffer count `factor`
    /// of theirs (at least 2, what intervals need). The name gains `-scaled`, so the scaled study
    /// gets its own directory.
    pub fn scaled(&self, factor: f64) -> Result<StudySpec> {
        if !(factor.is_finite() && factor > 0.0 && factor <= 1.0) {
            return Err(StudyError::Spec(format!("--scale {factor}: expected a factor in (0, 1]")));
        }
        let mut out = self.clone();
        out.name = format!("{}-scaled", self.name);
        let episodes = |e: u32| ((e as f64 * factor).round() as u32).max(2).min(e);
        out.analyses.episodes = episodes(self.analyses.episodes);
        out.analyses.common_state_episodes = episodes(self.analyses.common_state_episodes);
        if self.analyses.gradient_buffers > 0 {
            out.analyses.gradient_buffers = episodes(self.analyses.gradient_buffers);
        }
        let resolved = self.resolved_conditions();
        let batch = |c: &ConditionSpec| -> Result<u64> {
            let r = resolved.iter().find(|r| r.axis.as_ref().map_or(&r.label, |a| &a.1) == &c.label).expect("resolved");
            self.rollout_steps(r)
        };
        let scale = |v: u64, b: u64| ((v as f64 * factor / b as f64).round() as u64).max(1) * b;
        let scale_all = |vs: &[u64], b: u64| {
            let mut out: Vec<u64> = vs.iter().map(|&v| scale(v, b)).collect();
            out.dedup();
            out
        };
        // Spec-level budgets use the rollout size of the first condition without overrides of its own.
        let b0 = self.conditions.first().map(&batch).transpose()?.unwrap_or(1);
        out.steps = scale(self.steps, b0);
        out.checkpoints = scale_all(&self.checkpoints, b0);
        out.evaluate_at = scale_all(&self.evaluate_at, b0);
        for (c, o) in self.conditions.iter().zip(out.conditions.iter_mut()) {
            let b = batch(c)?;
            if b != b0 && (c.steps.is_none() || c.checkpoints.is_none() || c.evaluate_at.is_none()) {
                o.steps = Some(scale(c.steps.unwrap_or(self.steps), b));
                o.checkpoints = Some(scale_all(c.checkpoints.as_deref().unwrap_or(&self.checkpoints), b));
                o.evaluate_at = Some(scale_all(c.evaluate_at.as_deref().unwrap_or(&self.evaluate_at), b));
                continue;
            }
            o.steps = c.steps.map(|v| scale(v, b));
            o.checkpoints = c.checkpoints.as_deref().map(|v| scale_all(v, b));
            o.evaluate_at = c.evaluate_at.as_deref().map(|v| scale_all(v, b));
        }
        out.validate()?;
        Ok(out)
    }

    fn resolve_on(&self, c: &ConditionSpec, base: &TaskSpec, axis: Option<&str>) -> ResolvedCondition {
        let mut task = base.clone();
        for (k, v) in &c.task_options {
            task.options.insert(k.clone(), v.clone());
        }
        let mut overrides = self.overrides.clone();
        overrides.extend(c.overrides.clone());
        ResolvedCondition {
            label: match axis {
                Some(t) => format!("{t}-{}", c.label),
                None => c.label.clone(),
            },
            axis: axis.map(|t| (t.to_string(), c.label.clone())),
            condition: c.condition,
            head: c.head.unwrap_or(HeadKind::Tanh),
            task,
            steps: c.steps.unwrap_or(self.steps),
            checkpoints: c.checkpoints.clone().unwrap_or_else(|| self.checkpoints.clone()),
            evaluate_at: c.evaluate_at.clone().unwrap_or_else(|| self.evaluate_at.clone()),
            overrides,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_task_axis_crosses_tasks_with_conditions_and_scaling_keeps_the_plan() {
        let dims = StudySpec::load("dims").unwrap();
        let rc = dims.resolved_conditions();
        assert_eq!(rc.len(), 6 * 3);
        assert_eq!(rc[0].label, "hopper-latent");
        assert_eq!(rc[0].task.name, "gym:Hopper-v5");
        assert_eq!(rc[0].axis, Some(("hopper".to_string(), "latent".to_string())));
        assert_eq!(rc[17].label, "myoleg-executed");
        let scaled = dims.scaled(0.0137).unwrap();
        assert_eq!(scaled.name, "dims-scaled");
        assert_eq!(
            (scaled.steps, scaled.checkpoints.clone(), scaled.evaluate_at.clone()),
            (40960, vec![20480, 40960], vec![40960])
        );
        assert_eq!(scaled.analyses.episodes, 2);
        assert_eq!(scaled.resolved_conditions().len(), rc.len());
        assert!(dims.scaled(0.0).is_err() && dims.scaled(1.5).is_err());
        // A factor too small for one rollout keeps one rollout.
        assert_eq!(dims.scaled(1e-9).unwrap().steps, 2048);
        let myo = StudySpec::load("paper-myoleg").unwrap().scaled(0.0002).unwrap();
        assert_eq!(
            (myo.analyses.gradient_buffers, myo.analyses.episodes, myo.analyses.common_state_episodes),
            (2, 2, 2)
        );
        for c in myo.resolved_conditions() {
            assert_eq!(c.steps % 24_576, 0, "{}", c.label);
        }
    }

    #[test]
    fn builtins_parse_and_validate() {
        for (name, _) in BUILTIN {
            let spec = StudySpec::load(name).unwrap();
            assert_eq!(&spec.name, name);
        }
        let dog = StudySpec::load("paper-dog").unwrap();
        assert_eq!(dog.steps, 3_000_320);
        assert_eq!(dog.checkpoints, vec![2_015_232, 2_519_040, 3_000_320]);
        assert_eq!(dog.conditions.len(), 5);
        assert_eq!(dog.analyses.gradient_buffers, 30);
        let myo = StudySpec::load("paper-myoleg").unwrap();
        assert_eq!(myo.steps, 145_022_976);
        let motor = &myo.resolved_conditions()[0];
        assert_eq!(motor.steps, 78_004_224);
        assert_eq!(motor.task.options["actuation"], "motor");
    }

    #[test]
    fn bad_specs_name_the_bad_value() {
        let base = StudySpec::load("quick").unwrap();
        let text =
            include_str!("builtin/quick.toml").replacen("condition = \"latent\"", "condition = \"entropyish\"", 1);
        assert!(format!("{:#}", StudySpec::parse(&text, "inline").unwrap_err()).contains("entropyish"));
        let mut s = base.clone();
        s.conditions[0].head = Some(HeadKind::Clip);
        s.conditions[0].condition = Condition::Executed;
        assert!(format!("{:#}", s.validate().unwrap_err()).contains("not invertible"));
        let mut s = base.clone();
        s.evaluate_at = vec![12345];
        assert!(format!("{:#}", s.validate().unwrap_err()).contains("12345"));
        let mut s = base.clone();
        s.seeds = vec![1, 1];
        assert!(s.validate().is_err());
        let mut s = base;
        s.conditions[1].label = s.conditions[0].label.clone();
        assert!(s.validate().is_err());
        let err = StudySpec::load("no-such-spec").unwrap_err();
        assert!(format!("{err:#}").contains("no-such-spec"));
        let err = StudySpec::parse("name = \"x\"\nbogus = 1\n", "inline").unwrap_err();
        assert!(format!("{err:#}").contains("bogus"));
    }
}
