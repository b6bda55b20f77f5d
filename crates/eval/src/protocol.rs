//! The canonical evaluation protocol and its seed convention.
//!
//! Every random stream of an evaluation is a function of (evaluation seed, stream, episode) only,
//! never of the policy, so two policies evaluated with the same seed see the same reset states
//! (and, in stochastic episodes, the same standard-normal noise draws `eps`; each policy turns
//! them into its own latent actions `u = mu + sigma * eps`). This is what makes the paper's
//! comparisons paired.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

pub const PROTOCOL: &str = "canonical-v1";

pub const SEED_CONVENTION: &str = "episode i of evaluation seed s uses task reset seed mix(s, stream, i) and \
    action-noise stream ChaCha8(mix(s, stream, i) ^ NOISE_SALT), where mix is SplitMix64 over \
    (s, stream id, i) and the stream ids are 1 for canonical stochastic and deterministic episodes \
    (deterministic episode i reuses stochastic episode i's reset), 2 for common-state donor episodes, \
    3 for gradient-audit buffers; identical for every policy";

/// Which purpose a stream serves; disjoint purposes never share seeds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stream {
    Canonical = 1,
    Donor = 2,
    GradientBuffer = 3,
}

const NOISE_SALT: u64 = 0x6e6f_6973_655f_7374; // "noise_st"

fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

pub fn mix(eval_seed: u64, stream: Stream, index: u64) -> u64 {
    splitmix64(splitmix64(splitmix64(eval_seed) ^ stream as u64) ^ index)
}

/// The task reset seed of episode `index`.
pub fn reset_seed(eval_seed: u64, stream: Stream, index: u64) -> u64 {
    mix(eval_seed, stream, index)
}

/// The action-noise generator of episode `index`.
pub fn noise_rng(eval_seed: u64, stream: Stream, index: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(mix(eval_seed, stream, index) ^ NOISE_SALT)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_and_episodes_are_distinct() {
        let mut seen = std::collections::BTreeSet::new();
        for s in 0..3 {
            for st in [Stream::Canonical, Stream::Donor, Stream::GradientBuffer] {
                for i in 0..100 {
                    assert!(seen.insert(reset_seed(s, st, i)));
                }
            }
        }
    }
}
