//! Tests of the minibatch loss: every gradient against f64 central differences, the gradient split, the conditions and heads.

use super::*;
use crate::head::{HeadKind, LogStdKind, StateLogStd};
use crate::objective::EntropyKind;
use geometry::maps::SquashMap;
use geometry::penalty::MeanPenalty;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

struct Case {
    head: ActionHead,
    settings: LossSettings,
    out: Vec<f64>,
    log_std: Vec<f64>,
    values: Vec<f64>,
    samples: Vec<f64>,
    old_logp: Vec<f64>,
    adv: Vec<f64>,
    returns: Vec<f64>,
    old_values: Vec<f64>,
    eps: Vec<f64>,
}

impl Case {
    fn mb(&self) -> Minibatch<'_> {
        Minibatch {
            n: self.values.len(),
            actor_out: &self.out,
            log_std: &self.log_std,
            values: &self.values,
            rollout: RolloutRows {
                samples: &self.samples,
                old_logp: &self.old_logp,
                advantages: &self.adv,
                returns: &self.returns,
                old_values: &self.old_values,
                entropy_eps: &self.eps,
            },
        }
    }
    fn loss(&self) -> f64 {
        minibatch_loss(&self.head, &self.settings, &self.mb(), &mut LossGrads::default(), None).unwrap().total
    }
}

fn case(
    kind: HeadKind,
    entropy: EntropyKind,
    penalty: Option<(MeanPenalty, f64)>,
    clip_vloss: bool,
    seed: u64,
) -> Case {
    state_case(kind, entropy, penalty, clip_vloss, seed, None)
}

fn state_case(
    kind: HeadKind,
    entropy: EntropyKind,
    penalty: Option<(MeanPenalty, f64)>,
    clip_vloss: bool,
    seed: u64,
    state: Option<StateLogStd>,
) -> Case {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut n01 = || -> f64 { StandardNormal.sample(&mut rng) };
    let (n, d) = (5, 3);
    let head = ActionHead::new(kind, SquashMap::Tanh01, vec![0.0; d], vec![1.0; d], None)
        .unwrap()
        .with_state_log_std(state)
        .unwrap();
    let w = head.actor_outputs();
    let mut out: Vec<f64> = (0..n * w).map(|_| 1.5 * n01()).collect();
    // A per-state head's log sigma outputs: log sigma near the shared case's 0.3 N(0, 1).
    if let Some(st) = state {
        for k in 0..n {
            for i in 0..d {
                let v = 0.3 * n01();
                out[k * w + d + i] = if st.kind == LogStdKind::StateTanh { st.output_for(v).unwrap() } else { v };
            }
        }
    }
    let log_std: Vec<f64> =
        if head.has_log_std_parameter() { (0..d).map(|_| 0.3 * n01()).collect() } else { Vec::new() };
    let samples: Vec<f64> = if kind == HeadKind::Beta {
        (0..n * d).map(|_| 0.5 + 0.4 * n01().tanh()).collect()
    } else {
        (0..n * d).map(|_| 2.0 * n01()).collect()
    };
    // Old log-probs near the current ones, so that some ratios are clipped and some are not.
    let mut old_logp = Vec::new();
    for k in 0..n {
        let lp = head.log_prob(&out[k * w..(k + 1) * w], &log_std, &samples[k * d..(k + 1) * d]).unwrap();
        old_logp.push(lp + 0.3 * n01());
    }
    let values: Vec<f64> = (0..n).map(|_| n01()).collect();
    let old_values: Vec<f64> = values.iter().map(|v| v + 0.3 * n01()).collect();
    Case {
        head,
        settings: LossSettings {
            clip_coef: 0.2,
            clip_vloss,
            vf_clip_coef: 0.2,
            vf_coef: 0.5,
            value_loss_scale: 0.5,
            norm_adv: true,
            objective: {
                let (entropy, entropy_bonus) = crate::objective::EntropyTerm::for_head(kind, entropy, 4).unwrap();
                Objective { entropy, entropy_bonus, ent_coef: 0.1, penalty }
            },
            fast_math: false,
        },
        out,
        log_std,
        values,
        samples,
        old_logp,
        adv: (0..n).map(|_| n01()).collect(),
        returns: (0..n).map(|_| n01()).collect(),
        old_values,
        eps: (0..n * 2 * d).map(|_| n01()).collect(),
    }
}

fn check(c: &mut Case) {
    let mut g = LossGrads::default();
    let mut parts = GradientParts::default();
    minibatch_loss(&c.head, &c.settings, &c.mb(), &mut g, Some(&mut parts)).unwrap();
    let h = 1e-6;
    let tol = |fd: f64, an: f64| (fd - an).abs() < 2e-6 * (1.0 + fd.abs());
    for k in 0..c.out.len() {
        let x = c.out[k];
        c.out[k] = x + h;
        let lp = c.loss();
        c.out[k] = x - h;
        let lm = c.loss();
        c.out[k] = x;
        let fd = (lp - lm) / (2.0 * h);
        assert!(tol(fd, g.d_actor_out[k]), "out {k}: fd {fd} vs {}", g.d_actor_out[k]);
        let sum = parts.surrogate_out[k] + parts.entropy_out[k] + parts.penalty_out[k];
        assert!((sum - g.d_actor_out[k]).abs() < 1e-14);
    }
    for i in 0..c.log_std.len() {
        let x = c.log_std[i];
        c.log_std[i] = x + h;
        let lp = c.loss();
        c.log_std[i] = x - h;
        let lm = c.loss();
        c.log_std[i] = x;
        let fd = (lp - lm) / (2.0 * h);
        let an = if c.head.has_latent_gaussian() { g.d_log_std[i] } else { 0.0 };
        assert!(tol(fd, an), "log_std {i}: fd {fd} vs {an}");
    }
    for k in 0..c.values.len() {
        let x = c.values[k];
        c.values[k] = x + h;
        let lp = c.loss();
        c.values[k] = x - h;
        let lm = c.loss();
        c.values[k] = x;
        let fd = (lp - lm) / (2.0 * h);
        assert!(tol(fd, g.d_values[k]), "value {k}: fd {fd} vs {}", g.d_values[k]);
    }
}

/// Every condition and head: the full gradient matches f64 central differences of the loss, and
/// the three parts add up to it.
#[test]
fn gradients_match_finite_differences() {
    let tanh2 = Some((MeanPenalty::Tanh2, 0.3));
    let l2 = Some((MeanPenalty::L2, 0.2));
    for seed in 0..4 {
        for (kind, ent, pen) in [
            (HeadKind::Tanh, EntropyKind::Latent, None),
            (HeadKind::Tanh, EntropyKind::Executed, None),
            (HeadKind::Tanh, EntropyKind::None, None),
            (HeadKind::Tanh, EntropyKind::None, tanh2),
            (HeadKind::Tanh, EntropyKind::None, l2),
            (HeadKind::Clip, EntropyKind::Latent, l2),
            (HeadKind::Beta, EntropyKind::Latent, None),
            (HeadKind::Beta, EntropyKind::None, None),
        ] {
            check(&mut case(kind, ent, pen, seed % 2 == 0, seed));
        }
    }
}

/// A per-state log sigma, clamped (to a narrow range, so that some outputs sit outside it) and
/// tanh-rescaled, in every condition: the gradient with respect to its outputs matches f64
/// central differences, and the parts' log sigma gradients are those outputs' gradients
/// through the map.
#[test]
fn state_log_std_gradients_match_finite_differences() {
    let clamp = StateLogStd::new(LogStdKind::StateClamp, Some([-0.3, 0.3])).unwrap();
    let tanh = StateLogStd::new(LogStdKind::StateTanh, None).unwrap();
    let tanh2 = Some((MeanPenalty::Tanh2, 0.3));
    let l2 = Some((MeanPenalty::L2, 0.2));
    for seed in 0..4 {
        for state in [clamp, tanh] {
            for (kind, ent, pen) in [
                (HeadKind::Tanh, EntropyKind::Latent, None),
                (HeadKind::Tanh, EntropyKind::Executed, None),
                (HeadKind::Tanh, EntropyKind::None, None),
                (HeadKind::Tanh, EntropyKind::None, tanh2),
                (HeadKind::Tanh, EntropyKind::None, l2),
                (HeadKind::Clip, EntropyKind::Latent, l2),
            ] {
                let mut c = state_case(kind, ent, pen, seed % 2 == 0, seed, state);
                check(&mut c);
                let mut g = LossGrads::default();
                let mut p = GradientParts::default();
                minibatch_loss(&c.head, &c.settings, &c.mb(), &mut g, Some(&mut p)).unwrap();
                assert!(g.d_log_std.is_empty());
                let (d, w) = (c.head.action_dim(), c.head.actor_outputs());
                let s = state.unwrap();
                for i in 0..d {
                    let (mut through_map, mut any) = (0.0, false);
                    for k in 0..c.values.len() {
                        let z = c.out[k * w + d + i];
                        if s.derivative(z) != 0.0 {
                            through_map += g.d_actor_out[k * w + d + i] / s.derivative(z);
                            any = true;
                        }
                    }
                    let parts = p.surrogate_log_std[i] + p.entropy_log_std[i] + p.penalty_log_std[i];
                    if s.kind == LogStdKind::StateTanh {
                        assert!((parts - through_map).abs() < 1e-12 * (1.0 + parts.abs()), "{parts} vs {through_map}");
                    } else {
                        assert!(any || through_map == 0.0);
                    }
                }
            }
        }
    }
}

/// eq:latentgrad: the latent entropy puts exactly -c_ent / n on every log sigma per state and
/// nothing on mu; executed entropy puts +c_ent 2 E[tanh u] / n on mu (eq:hamean, inward).
#[test]
fn entropy_parts_have_the_papers_signs() {
    let c = case(HeadKind::Tanh, EntropyKind::Latent, None, false, 9);
    let mut g = LossGrads::default();
    let mut p = GradientParts::default();
    minibatch_loss(&c.head, &c.settings, &c.mb(), &mut g, Some(&mut p)).unwrap();
    assert!(p.entropy_out.iter().all(|&x| x == 0.0));
    for &x in &p.entropy_log_std {
        assert!((x + 0.1).abs() < 1e-15);
    }
    let mut c = case(HeadKind::Tanh, EntropyKind::Executed, None, false, 9);
    c.out.iter_mut().for_each(|m| *m = 4.0);
    c.log_std.iter_mut().for_each(|l| *l = -3.0);
    minibatch_loss(&c.head, &c.settings, &c.mb(), &mut g, Some(&mut p)).unwrap();
    // Loss gradient +2 c tanh(mu) / n > 0 pushes a positive mean down.
    for &x in &p.entropy_out {
        assert!((x - 2.0 * 0.1 * 4f64.tanh() / 5.0).abs() < 1e-4, "{x}");
    }
}

/// Splitting the per-state terms over two threads changes no bit of the loss, its statistics,
/// its gradients or their parts (5 states: the halves are 2 and 3).
#[test]
fn two_threads_give_the_bits_of_one() {
    let threads = UpdateThreads::new(2).unwrap();
    let clamp = StateLogStd::new(LogStdKind::StateClamp, Some([-0.3, 0.3])).unwrap();
    let cases = [
        case(HeadKind::Tanh, EntropyKind::Executed, None, true, 1),
        case(HeadKind::Clip, EntropyKind::Latent, Some((MeanPenalty::L2, 0.2)), false, 2),
        case(HeadKind::Beta, EntropyKind::Latent, None, true, 3),
        state_case(HeadKind::Tanh, EntropyKind::Executed, None, false, 4, clamp),
    ];
    let mut terms = StateTerms::default();
    for mut c in cases {
        c.settings.fast_math = true;
        let (mut g1, mut p1) = (LossGrads::default(), GradientParts::default());
        let st1 = minibatch_loss(&c.head, &c.settings, &c.mb(), &mut g1, Some(&mut p1)).unwrap();
        let (mut g2, mut p2) = (LossGrads::default(), GradientParts::default());
        let st2 =
            minibatch_loss_with(&c.head, &c.settings, &c.mb(), &mut g2, Some(&mut p2), &threads, &mut terms).unwrap();
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(format!("{st1:?}"), format!("{st2:?}"));
        for (a, b) in [
            (&g1.d_actor_out, &g2.d_actor_out),
            (&g1.d_log_std, &g2.d_log_std),
            (&g1.d_values, &g2.d_values),
            (&p1.surrogate_out, &p2.surrogate_out),
            (&p1.entropy_out, &p2.entropy_out),
            (&p1.penalty_out, &p2.penalty_out),
            (&p1.surrogate_log_std, &p2.surrogate_log_std),
            (&p1.entropy_log_std, &p2.entropy_log_std),
        ] {
            assert_eq!(bits(a), bits(b));
        }
    }
}

/// With bad outputs in both halves, two threads report the error of the first bad state, as
/// one thread does.
#[test]
fn two_threads_report_the_first_bad_state() {
    let mut c = case(HeadKind::Beta, EntropyKind::Latent, None, false, 5);
    let w = c.head.actor_outputs();
    c.out[w + 1] = f64::NAN;
    c.out[4 * w + 2] = f64::NAN;
    let serial = minibatch_loss(&c.head, &c.settings, &c.mb(), &mut LossGrads::default(), None).unwrap_err();
    let threads = UpdateThreads::new(2).unwrap();
    let split = minibatch_loss_with(
        &c.head,
        &c.settings,
        &c.mb(),
        &mut LossGrads::default(),
        None,
        &threads,
        &mut StateTerms::default(),
    )
    .unwrap_err();
    assert!(serial.to_string().contains("dimension 1"), "{serial}");
    assert_eq!(serial.to_string(), split.to_string());
}
