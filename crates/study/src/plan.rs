//! The job graph of a study: training runs, then per-checkpoint evaluations and audits, then the
//! report. Every job is a `bppo` command line with declared outputs, so the local executor, the
//! Slurm executor and `status` all agree on what "done" means.

use std::path::{Path, PathBuf};

use crate::spec::{ResolvedCondition, StudySpec};

#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum JobKind {
    Train,
    Eval,
    Margins,
    CommonStates,
    Gradients,
}

impl JobKind {
    pub fn as_str(self) -> &'static str {
        match self {
            JobKind::Train => "train",
            JobKind::Eval => "eval",
            JobKind::Margins => "margins",
            JobKind::CommonStates => "common-states",
            JobKind::Gradients => "gradients",
        }
    }
}

#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Job {
    /// Stable identifier, also the file stem of its done record and log (`train-latent-s0`).
    pub id: String,
    pub kind: JobKind,
    /// Ids of jobs that must be done first.
    pub deps: Vec<String>,
    /// Run directories (relative to the study dir) this job reads; for training, the one it writes.
    pub runs: Vec<String>,
    /// Condition label and seed, where the job belongs to one run.
    pub label: Option<String>,
    pub seed: Option<u64>,
    /// Checkpoint step the job evaluates.
    pub step: Option<u64>,
    /// The result file it writes (relative to the study dir); training writes its run dir.
    pub output: String,
}

#[derive(Clone, Debug)]
pub struct Plan {
    pub jobs: Vec<Job>,
    pub conditions: Vec<ResolvedCondition>,
}

pub fn run_dir_name(label: &str, seed: u64) -> String {
    format!("runs/{label}-s{seed}")
}

impl Plan {
    pub fn new(spec: &StudySpec) -> Plan {
        let conditions = spec.resolved_conditions();
        let mut jobs = Vec::new();
        for c in &conditions {
            for &seed in &spec.seeds {
                let run = run_dir_name(&c.label, seed);
                let train_id = format!("train-{}-s{seed}", c.label);
                jobs.push(Job {
                    id: train_id.clone(),
                    kind: JobKind::Train,
                    deps: vec![],
                    runs: vec![run.clone()],
                    label: Some(c.label.clone()),
                    seed: Some(seed),
                    step: None,
                    output: run.clone(),
                });
                for &step in &c.evaluate_at {
                    let mut per_run = |kind: JobKind, enabled: bool| {
                        if enabled {
                            let id = format!("{}-{}-s{seed}-{step}", kind.as_str(), c.label);
                            jobs.push(Job {
                                output: format!("results/{}/{}-s{seed}-{step}.json", kind.as_str(), c.label),
                                id,
                                kind,
                                deps: vec![train_id.clone()],
                                runs: vec![run.clone()],
                                label: Some(c.label.clone()),
                                seed: Some(seed),
                                step: Some(step),
                            });
                        }
                    };
                    per_run(JobKind::Eval, spec.analyses.eval);
                    per_run(JobKind::Margins, spec.analyses.margins);
                    let grad_seed = spec.analyses.gradient_seeds.as_ref().is_none_or(|s| s.contains(&seed))
                        && spec.analyses.gradient_at.as_ref().is_none_or(|s| s.contains(&step));
                    // The audit decomposes a Gaussian mean and log sigma (the rule it applies itself).
                    let audited = c.head.has_latent_gaussian()
                        && spec.analyses.gradient_conditions.as_ref().is_none_or(|l| l.contains(&c.label));
                    per_run(JobKind::Gradients, spec.analyses.gradient_buffers > 0 && grad_seed && audited);
                }
            }
        }
        // The margins audit checks its 5% row against the canonical evaluation of its checkpoint.
        if spec.analyses.eval {
            for j in jobs.iter_mut().filter(|j| j.kind == JobKind::Margins) {
                j.deps.push(j.id.replacen("margins-", "eval-", 1));
            }
        }
        if spec.analyses.common_states && conditions.len() > 1 {
            // One audit per (seed, step) over every condition that evaluates that step.
            for &seed in &spec.seeds {
                let mut steps: Vec<u64> = conditions.iter().flat_map(|c| c.evaluate_at.clone()).collect();
                steps.sort_unstable();
                steps.dedup();
                for step in steps {
                    // The common-state audit scores Gaussian four cells.
                    let members: Vec<&ResolvedCondition> = conditions
                        .iter()
                        .filter(|c| c.evaluate_at.contains(&step) && c.head.has_latent_gaussian())
                        .collect();
                    if members.len() < 2 {
                        continue;
                    }
                    jobs.push(Job {
                        id: format!("common-states-s{seed}-{step}"),
                        kind: JobKind::CommonStates,
                        deps: members.iter().map(|c| format!("train-{}-s{seed}", c.label)).collect(),
                        runs: members.iter().map(|c| run_dir_name(&c.label, seed)).collect(),
                        label: None,
                        seed: Some(seed),
                        step: Some(step),
                        output: format!("results/common-states/s{seed}-{step}.json"),
                    });
                }
            }
        }
        Plan { jobs, conditions }
    }

    pub fn job(&self, id: &str) -> Option<&Job> {
        self.jobs.iter().find(|j| j.id == id)
    }

    pub fn condition(&self, label: &str) -> Option<&ResolvedCondition> {
        self.conditions.iter().find(|c| c.label == label)
    }

    /// The `bppo` arguments that carry out `job` in study directory `dir`. `resume` selects
    /// `bppo train --resume` for a training run that already has a run directory.
    pub fn command(&self, spec: &StudySpec, job: &Job, dir: &Path, resume: bool) -> Vec<String> {
        let p = |rel: &str| dir.join(rel).display().to_string();
        let mut args: Vec<String> = Vec::new();
        let step = job.step.map(|s| s.to_string());
        match job.kind {
            JobKind::Train => {
                let c = self.condition(job.label.as_deref().unwrap()).unwrap();
                if resume {
                    args.extend(["train".into(), "--quiet".into(), "--resume".into(), p(&job.output)]);
                    return args;
                }
                args.extend(["train".into(), "--quiet".into(), "--task".into(), c.task.name.clone()]);
                args.extend([
                    "--preset".into(),
                    spec.preset.to_string(),
                    "--condition".into(),
                    c.condition.to_string(),
                    "--head".into(),
                    c.head.to_string(),
                    "--seed".into(),
                    job.seed.unwrap().to_string(),
                    "--steps".into(),
                    c.steps.to_string(),
                    "--set".into(),
                    format!(
                        "checkpoint_steps=[{}]",
                        c.checkpoints.iter().map(|s| s.to_string()).collect::<Vec<_>>().join(", ")
                    ),
                ]);
                for (k, v) in &c.overrides {
                    args.extend(["--set".into(), format!("{k}={v}")]);
                }
                args.extend(["--out".into(), p(&job.output)]);
                // Task options go last: `bppo train` takes them as trailing `--KEY VALUE` pairs.
                for (k, v) in &c.task.options {
                    args.extend([format!("--{k}"), v.clone()]);
                }
            }
            JobKind::Eval => {
                args.extend(["eval".into(), p(&job.runs[0]), "--checkpoint".into(), step.unwrap()]);
                args.extend(["--episodes".into(), spec.analyses.episodes.to_string()]);
                args.extend(["--json".into(), p(&job.output)]);
            }
            JobKind::Margins => {
                args.extend(["audit".into(), "margins".into(), p(&job.runs[0])]);
                args.extend(["--checkpoint".into(), step.clone().unwrap()]);
                // The 5% row is checked against the canonical evaluation of the same checkpoint.
                let label = job.label.as_deref().unwrap();
                let eval = format!("results/eval/{label}-s{}-{}.json", job.seed.unwrap(), step.unwrap());
                if spec.analyses.eval {
                    args.extend(["--eval-json".into(), p(&eval)]);
                }
                args.extend(["--episodes".into(), spec.analyses.episodes.to_string()]);
                args.extend(["--json".into(), p(&job.output)]);
            }
            JobKind::Gradients => {
                args.extend(["audit".into(), "gradients".into(), p(&job.runs[0])]);
                args.extend(["--checkpoint".into(), step.unwrap()]);
                args.extend(["--buffers".into(), spec.analyses.gradient_buffers.to_string()]);
                args.extend(["--json".into(), p(&job.output)]);
            }
            JobKind::CommonStates => {
                args.extend(["audit".into(), "common-states".into()]);
                args.extend(job.runs.iter().map(|r| p(r)));
                let labels: Vec<&str> = job
                    .runs
                    .iter()
                    .map(|r| r.trim_start_matches("runs/").rsplit_once("-s").map_or(r.as_str(), |x| x.0))
                    .collect();
                args.extend(["--labels".into(), labels.join(",")]);
                args.extend(["--checkpoint".into(), step.unwrap()]);
                args.extend(["--episodes".into(), spec.analyses.common_state_episodes.to_string()]);
                args.extend(["--json".into(), p(&job.output)]);
            }
        }
        args
    }

    pub fn output_path(&self, dir: &Path, job: &Job) -> PathBuf {
        dir.join(&job.output)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_dog_plan_has_every_job_once() {
        let spec = StudySpec::load("paper-dog").unwrap();
        let plan = Plan::new(&spec);
        let count = |k| plan.jobs.iter().filter(|j| j.kind == k).count();
        assert_eq!(count(JobKind::Train), 15);
        assert_eq!(count(JobKind::Eval), 45);
        assert_eq!(count(JobKind::Margins), 45);
        assert_eq!(count(JobKind::Gradients), 45);
        assert_eq!(count(JobKind::CommonStates), 9);
        let mut ids: Vec<_> = plan.jobs.iter().map(|j| j.id.clone()).collect();
        ids.sort();
        ids.dedup();
        assert_eq!(ids.len(), plan.jobs.len());
        for j in &plan.jobs {
            for d in &j.deps {
                assert!(plan.job(d).is_some(), "{} depends on missing {d}", j.id);
            }
        }
    }

    #[test]
    fn train_command_carries_condition_and_checkpoints() {
        let spec = StudySpec::load("paper-myoleg").unwrap();
        let plan = Plan::new(&spec);
        let job = plan.job("train-motor-s1").unwrap();
        let args = plan.command(&spec, job, Path::new("/s"), false).join(" ");
        assert!(args.contains("--task myoleg-walk"), "{args}");
        assert!(args.ends_with("--out /s/runs/motor-s1 --actuation motor"), "{args}");
        assert!(args.contains("--head clip"), "{args}");
        assert!(args.contains("--steps 78004224"), "{args}");
        assert!(args.contains("--set checkpoint_steps=[78004224]"), "{args}");
        let resume = plan.command(&spec, job, Path::new("/s"), true).join(" ");
        assert_eq!(resume, "train --quiet --resume /s/runs/motor-s1");
    }

    /// Every built-in plan can run to its report: every analysis job asks for a checkpoint its run
    /// writes (a whole number of rollouts, within the budget), gradient and common-state audits only
    /// see heads they accept, and every common-state audit has at least two donors.
    #[test]
    fn every_builtin_plan_asks_only_for_what_its_runs_produce() {
        for (name, _) in crate::spec::BUILTIN {
            let spec = StudySpec::load(name).unwrap();
            let plan = Plan::new(&spec);
            for job in &plan.jobs {
                let conditions: Vec<&ResolvedCondition> = job
                    .runs
                    .iter()
                    .map(|r| plan.conditions.iter().find(|c| r.starts_with(&format!("runs/{}-s", c.label))).unwrap())
                    .collect();
                if let Some(step) = job.step {
                    for c in &conditions {
                        let batch = spec.rollout_steps(c).unwrap();
                        assert!(c.checkpoints.contains(&step), "{name}: {} asks for {step}, not a checkpoint", job.id);
                        assert_eq!(step % batch, 0, "{name}: {} asks for step {step}, not a rollout boundary", job.id);
                        assert!(
                            step <= c.steps / batch * batch,
                            "{name}: {} asks for step {step} beyond the run",
                            job.id
                        );
                    }
                }
                match job.kind {
                    JobKind::Gradients | JobKind::CommonStates => {
                        for c in &conditions {
                            assert!(c.head.has_latent_gaussian(), "{name}: {} audits a {} head", job.id, c.head);
                        }
                    }
                    _ => {}
                }
                if job.kind == JobKind::CommonStates {
                    assert!(job.runs.len() >= 2, "{name}: {} has fewer than two donors", job.id);
                }
                for d in &job.deps {
                    assert!(plan.job(d).is_some(), "{name}: {} depends on the unknown job {d}", job.id);
                }
            }
        }
        // paper-myoleg audits exactly the paper's three tanh conditions.
        let spec = StudySpec::load("paper-myoleg").unwrap();
        let audited: std::collections::BTreeSet<_> = Plan::new(&spec)
            .jobs
            .iter()
            .filter(|j| j.kind == JobKind::Gradients)
            .filter_map(|j| j.label.clone())
            .collect();
        assert_eq!(audited.into_iter().collect::<Vec<_>>(), vec!["executed", "latent", "none"]);
    }

    #[test]
    fn unreachable_checkpoints_are_refused_with_the_nearest_reachable_steps() {
        let mut spec = StudySpec::load("paper-myoleg").unwrap();
        spec.conditions[0].steps = Some(78_000_000);
        spec.conditions[0].checkpoints = Some(vec![78_000_000]);
        spec.conditions[0].evaluate_at = Some(vec![78_000_000]);
        let err = format!("{:#}", spec.validate().unwrap_err());
        assert!(err.contains("78000000") && err.contains("77979648 and 78004224"), "{err}");
    }
}
