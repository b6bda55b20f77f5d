//! The update phase's random draws: each epoch's order of the rollout's states (the previous
//! epoch's order shuffled again, starting from `0..batch`) and, for the executed-entropy
//! estimator, each state's standard normals in that order, minibatch after minibatch, all from
//! the `update` stream. They depend on nothing else (not the policy, not the rollout), so with a
//! second core the trainer draws them while the rollout runs ([`UpdateDraws::draw_ahead`]) and
//! the update takes the numbers it would otherwise draw itself, in the same order: the results
//! are the same bits either way.

use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

/// The most memory the draws made ahead may take; the epochs beyond it are drawn in the update.
/// (Dog-Stand's `cleanrl-dog` needs 12.6 MB for all ten epochs; MyoLeg's executed-entropy runs,
/// 32 MB an epoch, draw in the update.)
pub const AHEAD_BYTES: usize = 16 << 20;

/// How much is drawn per epoch.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct DrawShape {
    /// States in the rollout.
    pub batch: usize,
    /// Standard normals per state (the entropy estimator's; 0 for every other condition).
    pub noise_per_state: usize,
}

impl DrawShape {
    /// Bytes of one epoch's draws.
    pub fn epoch_bytes(&self) -> usize {
        self.batch * (std::mem::size_of::<usize>() + self.noise_per_state * std::mem::size_of::<f64>())
    }

    /// How many of `epochs` epochs fit in `budget` bytes.
    pub fn epochs_within(&self, epochs: usize, budget: usize) -> usize {
        (budget / self.epoch_bytes().max(1)).min(epochs)
    }
}

/// One epoch's draws.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct EpochDraws {
    /// The epoch's order of the rollout's states; minibatch `j` is `order[j * n..]`, `n` states.
    pub order: Vec<usize>,
    /// `noise_per_state` normals for each state of `order`, in that order.
    pub eps: Vec<f64>,
}

impl EpochDraws {
    /// Shuffles `order` into the next epoch's and draws its normals.
    fn draw_next(&mut self, rng: &mut ChaCha8Rng, noise_per_state: usize) {
        self.order.shuffle(rng);
        self.eps.clear();
        self.eps.extend((0..self.order.len() * noise_per_state).map(|_| -> f64 { StandardNormal.sample(rng) }));
    }

    /// The normals of the minibatch of `len` states that starts at position `start` of `order`.
    pub fn minibatch_eps(&self, start: usize, len: usize, noise_per_state: usize) -> &[f64] {
        &self.eps[start * noise_per_state..(start + len) * noise_per_state]
    }
}

/// The draws of one update phase: the epochs drawn ahead, then one epoch at a time as the update
/// asks for them. The buffers are kept from update to update.
#[derive(Debug, Default)]
pub struct UpdateDraws {
    ahead: Vec<EpochDraws>,
    /// How many epochs of `ahead` belong to the next update.
    ready: usize,
    /// An epoch drawn in the update.
    now: EpochDraws,
}

impl UpdateDraws {
    /// Draws the first `epochs` epochs of the next update from `rng`, which must be the update
    /// stream as the update would find it.
    pub fn draw_ahead(&mut self, rng: &mut ChaCha8Rng, shape: DrawShape, epochs: usize) {
        self.ahead.resize_with(self.ahead.len().max(epochs), EpochDraws::default);
        for e in 0..epochs {
            let (before, rest) = self.ahead.split_at_mut(e);
            let epoch = &mut rest[0];
            epoch.order.clear();
            match before.last() {
                Some(previous) => epoch.order.extend_from_slice(&previous.order),
                None => epoch.order.extend(0..shape.batch),
            }
            epoch.draw_next(rng, shape.noise_per_state);
        }
        self.ready = epochs;
    }

    /// How many epochs of the next update have been drawn ahead.
    pub fn ready(&self) -> usize {
        self.ready
    }

    /// Epoch `e` of the update phase: the one drawn ahead, or the next one drawn now from `rng`.
    /// The update asks for its epochs in order, `0, 1, ...`, and then calls [`UpdateDraws::finish`].
    pub fn epoch(&mut self, e: usize, rng: &mut ChaCha8Rng, shape: DrawShape) -> &EpochDraws {
        if e < self.ready {
            return &self.ahead[e];
        }
        if e == self.ready {
            self.now.order.clear();
            match self.ready.checked_sub(1) {
                Some(last) => self.now.order.extend_from_slice(&self.ahead[last].order),
                None => self.now.order.extend(0..shape.batch),
            }
        }
        self.now.draw_next(rng, shape.noise_per_state);
        &self.now
    }

    /// The update phase has used the draws made ahead for it.
    pub fn finish(&mut self) {
        self.ready = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    /// The draws as the update made them inline: shuffle, then the normals minibatch by minibatch.
    fn inline(seed: u64, shape: DrawShape, epochs: usize, n: usize) -> (Vec<EpochDraws>, ChaCha8Rng) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut idx: Vec<usize> = (0..shape.batch).collect();
        let mut out = Vec::new();
        for _ in 0..epochs {
            idx.shuffle(&mut rng);
            let mut eps = Vec::new();
            for chunk in idx.chunks(n) {
                for _ in 0..chunk.len() * shape.noise_per_state {
                    eps.push(StandardNormal.sample(&mut rng));
                }
            }
            out.push(EpochDraws { order: idx.clone(), eps });
        }
        (out, rng)
    }

    #[test]
    fn every_split_between_ahead_and_inline_gives_the_same_draws_and_leaves_the_stream_where_inline_does() {
        let shape = DrawShape { batch: 37, noise_per_state: 3 };
        let (epochs, n) = (4, 8);
        let (want, mut want_rng) = inline(11, shape, epochs, n);
        let mut draws = UpdateDraws::default();
        // Two updates in a row with the same buffers, so a stale epoch drawn ahead would show.
        for ahead in [0, 1, 3, 4, 4, 2, 0] {
            let mut rng = ChaCha8Rng::seed_from_u64(11);
            draws.draw_ahead(&mut rng, shape, ahead);
            assert_eq!(draws.ready(), ahead);
            for (e, want) in want.iter().enumerate() {
                assert_eq!(draws.epoch(e, &mut rng, shape), want, "epoch {e}, {ahead} drawn ahead");
            }
            draws.finish();
            assert_eq!(rng.get_word_pos(), want_rng.get_word_pos(), "{ahead} drawn ahead");
        }
        // After `finish`, an update with nothing drawn ahead draws everything itself.
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for (e, want) in want.iter().enumerate() {
            assert_eq!(draws.epoch(e, &mut rng, shape), want);
        }
        let last = &want[epochs - 1];
        assert_eq!(last.minibatch_eps(32, 5, 3), &last.eps[96..111]);
        use rand::Rng;
        assert_eq!(rng.next_u64(), want_rng.next_u64());
    }

    #[test]
    fn the_budget_bounds_the_epochs_drawn_ahead() {
        let shape = DrawShape { batch: 2048, noise_per_state: 76 };
        assert_eq!(shape.epoch_bytes(), 2048 * (8 + 76 * 8));
        assert_eq!(shape.epochs_within(10, AHEAD_BYTES), 10);
        assert_eq!(shape.epochs_within(10, 3 * shape.epoch_bytes() - 1), 2);
        let myoleg = DrawShape { batch: 24_576, noise_per_state: 160 };
        assert_eq!(myoleg.epochs_within(10, AHEAD_BYTES), 0);
    }
}
