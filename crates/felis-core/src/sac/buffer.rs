//! The replay buffer D of SAC: a ring of the most recent `capacity` transitions in f32, drawn
//! from uniformly with replacement (as SB3's buffer). It grows as transitions arrive, so a large
//! capacity costs memory only when it fills.
use super::f32_codec;
use crate::codec::{corrupt, Reader, Writer};
use crate::error::Result;
use crate::rng::Rng;

#[derive(Clone, Debug, PartialEq)]
pub struct ReplayBuffer {
    obs_dim: usize,
    act_dim: usize,
    capacity: usize,
    /// Where the next transition goes once the ring is full.
    next: usize,
    obs: Vec<f32>,
    act: Vec<f32>,
    reward: Vec<f32>,
    next_obs: Vec<f32>,
    /// 1 where the episode terminated (no bootstrap), 0 otherwise (truncations included).
    terminal: Vec<f32>,
}

/// A minibatch, batch-major.
#[derive(Clone, Debug, Default)]
pub struct Minibatch {
    pub len: usize,
    pub obs: Vec<f32>,
    pub act: Vec<f32>,
    pub reward: Vec<f32>,
    pub next_obs: Vec<f32>,
    pub terminal: Vec<f32>,
}

impl ReplayBuffer {
    pub fn new(obs_dim: usize, act_dim: usize, capacity: usize) -> Self {
        ReplayBuffer {
            obs_dim,
            act_dim,
            capacity,
            next: 0,
            obs: Vec::new(),
            act: Vec::new(),
            reward: Vec::new(),
            next_obs: Vec::new(),
            terminal: Vec::new(),
        }
    }

    pub fn len(&self) -> usize {
        self.reward.len()
    }

    /// Stores a transition, over the oldest one once full. Lengths are the caller's to check.
    pub fn push(
        &mut self,
        obs: &[f64],
        act: &[f32],
        reward: f64,
        next_obs: &[f64],
        terminal: bool,
    ) {
        let f32s = |v: &[f64]| v.iter().map(|&x| x as f32).collect::<Vec<f32>>();
        let (o, n) = (f32s(obs), f32s(next_obs));
        let t = terminal as u8 as f32;
        if self.len() < self.capacity {
            self.obs.extend_from_slice(&o);
            self.act.extend_from_slice(act);
            self.reward.push(reward as f32);
            self.next_obs.extend_from_slice(&n);
            self.terminal.push(t);
        } else {
            let (i, od, ad) = (self.next, self.obs_dim, self.act_dim);
            self.obs[i * od..(i + 1) * od].copy_from_slice(&o);
            self.act[i * ad..(i + 1) * ad].copy_from_slice(act);
            self.reward[i] = reward as f32;
            self.next_obs[i * od..(i + 1) * od].copy_from_slice(&n);
            self.terminal[i] = t;
            self.next = (i + 1) % self.capacity;
        }
    }

    /// Draws `batch` transitions uniformly with replacement into `mb`. The buffer is not empty.
    pub fn sample(&self, rng: &mut Rng, batch: usize, mb: &mut Minibatch) {
        let (od, ad) = (self.obs_dim, self.act_dim);
        mb.len = batch;
        for v in [
            &mut mb.obs,
            &mut mb.act,
            &mut mb.reward,
            &mut mb.next_obs,
            &mut mb.terminal,
        ] {
            v.clear();
        }
        for _ in 0..batch {
            let i = rng.below(self.len() as u64) as usize;
            mb.obs.extend_from_slice(&self.obs[i * od..(i + 1) * od]);
            mb.act.extend_from_slice(&self.act[i * ad..(i + 1) * ad]);
            mb.reward.push(self.reward[i]);
            mb.next_obs
                .extend_from_slice(&self.next_obs[i * od..(i + 1) * od]);
            mb.terminal.push(self.terminal[i]);
        }
    }

    pub fn encode(&self, w: &mut Writer) {
        w.u64(self.len() as u64);
        w.u64(self.next as u64);
        for v in [
            &self.obs,
            &self.act,
            &self.reward,
            &self.next_obs,
            &self.terminal,
        ] {
            f32_codec::write(w, v);
        }
    }

    /// Whether the ring is as `steps` transitions, each pushed once, leave it: filled up to the
    /// capacity, the write position moving only once it is full.
    pub fn holds(&self, steps: u64) -> bool {
        let capacity = self.capacity as u64;
        let next = if steps < capacity {
            0
        } else {
            steps % capacity
        };
        (self.len() as u64, self.next as u64) == (steps.min(capacity), next)
    }

    /// The contents of a buffer of this shape, as [`encode`](Self::encode) wrote them (whether
    /// they match the learner's steps, [`holds`](Self::holds) says).
    pub fn decode(r: &mut Reader, obs_dim: usize, act_dim: usize, capacity: usize) -> Result<Self> {
        let n = r.size(capacity, "the replay buffer's length")?;
        let next = r.size(capacity, "the replay buffer's write position")?;
        let values = |dim: usize| {
            n.checked_mul(dim)
                .ok_or_else(|| corrupt("the replay buffer's size overflows"))
        };
        Ok(ReplayBuffer {
            obs_dim,
            act_dim,
            capacity,
            next,
            obs: f32_codec::read(r, values(obs_dim)?, "the replay buffer's states")?,
            act: f32_codec::read(r, values(act_dim)?, "the replay buffer's actions")?,
            reward: f32_codec::read(r, n, "the replay buffer's rewards")?,
            next_obs: f32_codec::read(r, values(obs_dim)?, "the replay buffer's next states")?,
            terminal: f32_codec::read(r, n, "the replay buffer's terminal flags")?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keeps_the_most_recent_and_samples_uniformly() {
        let mut b = ReplayBuffer::new(1, 1, 3);
        for t in 0..5 {
            let x = t as f64;
            b.push(&[x], &[x as f32], x, &[x + 1.0], t == 4);
        }
        assert_eq!(b.len(), 3);
        // 3 and 4 overwrote 0 and 1.
        assert_eq!(b.reward, vec![3.0, 4.0, 2.0]);
        assert_eq!(b.terminal, vec![0.0, 1.0, 0.0]);
        let mut rng = Rng::new(0, 0);
        let mut mb = Minibatch::default();
        let mut counts = [0usize; 5];
        for _ in 0..3000 {
            b.sample(&mut rng, 4, &mut mb);
            for (o, (r, n)) in mb.obs.iter().zip(mb.reward.iter().zip(&mb.next_obs)) {
                assert!(
                    o == r && *n == o + 1.0,
                    "a transition's fields stay together"
                );
                counts[*r as usize] += 1;
            }
        }
        assert_eq!(counts[0] + counts[1], 0);
        for c in &counts[2..] {
            assert!((*c as i64 - 4000).abs() < 300, "{counts:?}");
        }

        let mut w = Writer::new();
        b.encode(&mut w);
        let bytes = w.finish().unwrap();
        let back = ReplayBuffer::decode(&mut Reader::open(&bytes).unwrap(), 1, 1, 3).unwrap();
        assert_eq!(back, b);
        assert!(back.holds(5) && !back.holds(4) && !back.holds(6) && !back.holds(2));
        assert!(ReplayBuffer::decode(&mut Reader::open(&bytes).unwrap(), 1, 1, 2).is_err());
    }
}
