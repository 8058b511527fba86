//! The ring database of Algorithm 2: the N most recent transitions
//! `<s_t, a_t, ln pi_behaviour(a_t), r_t, s_{t+1}, end>`. Instead of the whole policy vector
//! theta_t it keeps what the density ratio needs: the log-density of a_t when it was drawn.
use crate::codec::{Reader, Writer};
use crate::error::{Error, Result};
use crate::memory;

/// How a transition relates to the next one.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
pub enum End {
    /// The trial goes on: s_{t+1} is the state of the next tuple.
    Continues = 0,
    /// s_{t+1} is terminal: V(s_{t+1}) = 0.
    Terminal = 1,
    /// The trial was cut (time limit, or the next act() came from another state): the sum stops
    /// here but still bootstraps from V(s_{t+1}).
    Truncated = 2,
}

impl End {
    fn from_u8(v: u8) -> Option<End> {
        match v {
            0 => Some(End::Continues),
            1 => Some(End::Terminal),
            2 => Some(End::Truncated),
            _ => None,
        }
    }
}

/// Consecutive stored transitions, field by field.
pub struct Run<'a> {
    pub states: &'a [f64],
    pub actions: &'a [f64],
    pub rewards: &'a [f64],
    pub behaviour_logp: &'a [f64],
}

/// Transitions are addressed by their global step index t = 0, 1, 2, ...; the database holds
/// those from `oldest()` to `newest()`.
#[derive(Clone, Debug, PartialEq)]
pub struct Database {
    capacity: usize,
    obs_dim: usize,
    act_dim: usize,
    /// transitions registered so far
    total: u64,
    states: Vec<f64>,
    actions: Vec<f64>,
    behaviour_logp: Vec<f64>,
    rewards: Vec<f64>,
    next_states: Vec<f64>,
    ends: Vec<u8>,
}

impl Database {
    /// Reserves room for all N transitions, fallibly: a database the memory cannot hold is an
    /// error here, not an abort hours into a run. Only the address space is taken: the pages
    /// are touched as the database fills.
    pub fn new(capacity: usize, obs_dim: usize, act_dim: usize) -> Result<Self> {
        let mut db = Database {
            capacity,
            obs_dim,
            act_dim,
            total: 0,
            states: Vec::new(),
            actions: Vec::new(),
            behaviour_logp: Vec::new(),
            rewards: Vec::new(),
            next_states: Vec::new(),
            ends: Vec::new(),
        };
        let what = "the database's transitions";
        let room = |per: usize| capacity.saturating_mul(per);
        memory::reserve(&mut db.states, room(obs_dim), what)?;
        memory::reserve(&mut db.actions, room(act_dim), what)?;
        memory::reserve(&mut db.behaviour_logp, capacity, what)?;
        memory::reserve(&mut db.rewards, capacity, what)?;
        memory::reserve(&mut db.next_states, room(obs_dim), what)?;
        memory::reserve(&mut db.ends, capacity, what)?;
        Ok(db)
    }

    pub fn len(&self) -> usize {
        self.total.min(self.capacity as u64) as usize
    }
    pub fn is_empty(&self) -> bool {
        self.total == 0
    }
    pub fn capacity(&self) -> usize {
        self.capacity
    }
    pub fn oldest(&self) -> u64 {
        self.total - self.len() as u64
    }
    /// Index of the newest transition; only for a non-empty database.
    pub fn newest(&self) -> u64 {
        self.total - 1
    }

    /// Where transition `t` is stored. Walks along the ring use [`Database::next_slot`]: one
    /// modulo per replay instead of one per field read (a 64-bit division costs ~40 cycles).
    pub fn slot(&self, t: u64) -> usize {
        debug_assert!(t >= self.oldest() && t < self.total, "t {t} not held");
        (t % self.capacity as u64) as usize
    }

    /// `n` consecutive slots from `start` (which must not wrap), field by field.
    pub fn run(&self, start: usize, n: usize) -> Run<'_> {
        let (o, a) = (self.obs_dim, self.act_dim);
        Run {
            states: &self.states[start * o..(start + n) * o],
            actions: &self.actions[start * a..(start + n) * a],
            rewards: &self.rewards[start..start + n],
            behaviour_logp: &self.behaviour_logp[start..start + n],
        }
    }

    pub fn next_slot(&self, k: usize) -> usize {
        if k + 1 == self.capacity {
            0
        } else {
            k + 1
        }
    }

    pub fn state_at(&self, k: usize) -> &[f64] {
        &self.states[k * self.obs_dim..(k + 1) * self.obs_dim]
    }
    pub fn action_at(&self, k: usize) -> &[f64] {
        &self.actions[k * self.act_dim..(k + 1) * self.act_dim]
    }
    pub fn behaviour_logp_at(&self, k: usize) -> f64 {
        self.behaviour_logp[k]
    }
    #[cfg(test)]
    pub fn reward_at(&self, k: usize) -> f64 {
        self.rewards[k]
    }
    pub fn next_state_at(&self, k: usize) -> &[f64] {
        &self.next_states[k * self.obs_dim..(k + 1) * self.obs_dim]
    }
    pub fn end_at(&self, k: usize) -> End {
        End::from_u8(self.ends[k]).expect("validated on load")
    }

    /// Alg. 2, steps 2-3: register a transition, dropping the oldest beyond N.
    pub fn push(
        &mut self,
        state: &[f64],
        action: &[f64],
        behaviour_logp: f64,
        reward: f64,
        next_state: &[f64],
        end: End,
    ) {
        let (o, a) = (self.obs_dim, self.act_dim);
        if self.len() < self.capacity {
            // Grow while filling, so that a short run does not allocate N slots up front.
            self.states.extend_from_slice(state);
            self.actions.extend_from_slice(action);
            self.behaviour_logp.push(behaviour_logp);
            self.rewards.push(reward);
            self.next_states.extend_from_slice(next_state);
            self.ends.push(end as u8);
        } else {
            let k = (self.total % self.capacity as u64) as usize;
            self.states[k * o..(k + 1) * o].copy_from_slice(state);
            self.actions[k * a..(k + 1) * a].copy_from_slice(action);
            self.behaviour_logp[k] = behaviour_logp;
            self.rewards[k] = reward;
            self.next_states[k * o..(k + 1) * o].copy_from_slice(next_state);
            self.ends[k] = end as u8;
        }
        self.total += 1;
    }

    /// Marks the newest transition as cut: what came next did not start from its s_{t+1}.
    pub fn cut_newest(&mut self) {
        if self.total > 0 {
            let k = self.slot(self.newest());
            if self.ends[k] == End::Continues as u8 {
                self.ends[k] = End::Truncated as u8;
            }
        }
    }

    // Transition t's fields, for the tests (the learners walk slots).
    #[cfg(test)]
    pub fn state(&self, t: u64) -> &[f64] {
        self.state_at(self.slot(t))
    }
    #[cfg(test)]
    pub fn action(&self, t: u64) -> &[f64] {
        self.action_at(self.slot(t))
    }
    #[cfg(test)]
    pub fn behaviour_logp(&self, t: u64) -> f64 {
        self.behaviour_logp_at(self.slot(t))
    }
    #[cfg(test)]
    pub fn reward(&self, t: u64) -> f64 {
        self.reward_at(self.slot(t))
    }
    #[cfg(test)]
    pub fn next_state(&self, t: u64) -> &[f64] {
        self.next_state_at(self.slot(t))
    }
    pub fn end(&self, t: u64) -> End {
        self.end_at(self.slot(t))
    }

    /// The number of terms of a replayed sum from tuple `i` with `k` drawn: at most `k + 1`,
    /// stopping after the tuple that ends a trial and at the newest tuple \[ours\].
    pub fn terms_from(&self, i: u64, k: u64) -> usize {
        let last = i.saturating_add(k).min(self.newest());
        let (mut t, mut slot) = (i, self.slot(i));
        while t < last && self.ends[slot] == End::Continues as u8 {
            t += 1;
            slot = self.next_slot(slot);
        }
        (t - i + 1) as usize
    }

    /// The terms of a replayed sum whose term k also needs a_{i+k+1} (chi = 1): at most `k + 1`;
    /// the tuple that ends a trial by a terminal state is the last term (its next value is 0);
    /// a tuple cut by truncation, and the newest tuple, have no next action and are left out.
    /// May be 0.
    pub fn terms_with_next_action_from(&self, i: u64, k: u64) -> usize {
        let last = i.saturating_add(k);
        let (mut t, mut slot) = (i, self.slot(i));
        loop {
            match End::from_u8(self.ends[slot]).expect("validated on load") {
                End::Terminal => return (t - i + 1) as usize,
                End::Truncated => return (t - i) as usize,
                End::Continues if t == self.newest() => return (t - i) as usize,
                End::Continues if t == last => return (t - i + 1) as usize,
                End::Continues => {}
            }
            t += 1;
            slot = self.next_slot(slot);
        }
    }

    pub fn write(&self, w: &mut Writer) {
        for v in [self.capacity, self.obs_dim, self.act_dim] {
            w.u64(v as u64);
        }
        w.u64(self.total);
        w.f64s(&self.states);
        w.f64s(&self.actions);
        w.f64s(&self.behaviour_logp);
        w.f64s(&self.rewards);
        w.f64s(&self.next_states);
        w.u8s(&self.ends);
    }

    /// Reads what `write` wrote into this database, which must have its sizes (those of the
    /// settings): they are checked before anything is read into the room it reserved.
    pub fn read_into(&mut self, r: &mut Reader) -> Result<()> {
        let sizes = (r.usize()?, r.usize()?, r.usize()?);
        if sizes != (self.capacity, self.obs_dim, self.act_dim) {
            return Err(Error::Checkpoint(
                "corrupt felis checkpoint (database does not match the settings)".into(),
            ));
        }
        self.total = r.u64()?;
        let (n, o, a) = (self.len(), self.obs_dim, self.act_dim);
        for (v, len, what) in [
            (&mut self.states, n * o, "database states"),
            (&mut self.actions, n * a, "database actions"),
            (&mut self.behaviour_logp, n, "database densities"),
            (&mut self.rewards, n, "database rewards"),
            (&mut self.next_states, n * o, "database next states"),
        ] {
            v.resize(len, 0.0);
            r.f64s_into(v, what)?;
        }
        let ends = r.u8s()?;
        if ends.len() != n || ends.iter().any(|&e| End::from_u8(e).is_none()) {
            return Err(Error::Checkpoint(
                "corrupt felis checkpoint (database ends)".into(),
            ));
        }
        self.ends = ends;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn push_n(db: &mut Database, from: u64, n: u64, end_every: u64) {
        for t in from..from + n {
            let end = if end_every > 0 && t % end_every == end_every - 1 {
                End::Terminal
            } else {
                End::Continues
            };
            let x = t as f64;
            db.push(&[x, -x], &[x], -x, x, &[x + 1.0, -x - 1.0], end);
        }
    }

    #[test]
    fn keeps_exactly_the_n_most_recent() {
        let mut db = Database::new(5, 2, 1).unwrap();
        push_n(&mut db, 0, 3, 0);
        assert_eq!((db.len(), db.oldest(), db.newest()), (3, 0, 2));
        push_n(&mut db, 3, 9, 0);
        assert_eq!((db.len(), db.oldest(), db.newest()), (5, 7, 11));
        for t in 7..=11 {
            assert_eq!(db.state(t), &[t as f64, -(t as f64)]);
            assert_eq!(db.reward(t), t as f64);
            assert_eq!(db.next_state(t)[0], t as f64 + 1.0);
        }
        assert_eq!(db.states.len(), 10, "never more than N tuples are stored");
    }

    #[test]
    fn sums_stop_at_trial_ends_and_at_the_newest_tuple() {
        let mut db = Database::new(100, 2, 1).unwrap();
        push_n(&mut db, 0, 23, 10); // trials end at t = 9 and 19
        assert_eq!(db.terms_from(0, 3), 4);
        assert_eq!(db.terms_from(5, 100), 5, "5..=9 then the trial ends");
        assert_eq!(
            db.terms_from(9, 5),
            1,
            "the ending tuple itself is the last term"
        );
        assert_eq!(db.terms_from(10, 0), 1);
        assert_eq!(db.terms_from(20, 50), 3, "stops at the newest tuple, 22");
        db.cut_newest();
        assert_eq!(db.end(22), End::Truncated);
    }

    #[test]
    fn sums_that_need_the_next_action_stop_before_it_is_missing() {
        let mut db = Database::new(100, 2, 1).unwrap();
        push_n(&mut db, 0, 23, 10); // terminal at t = 9 and 19; 22 the newest
        assert_eq!(db.terms_with_next_action_from(0, 3), 4);
        assert_eq!(
            db.terms_with_next_action_from(5, 100),
            5,
            "5..=9, the terminal included"
        );
        assert_eq!(
            db.terms_with_next_action_from(20, 50),
            2,
            "20, 21: 22 has no next action"
        );
        assert_eq!(db.terms_with_next_action_from(22, 0), 0);
        db.cut_newest();
        push_n(&mut db, 23, 5, 0); // 22 is now cut (truncated); 23..=27 a new trial
        assert_eq!(
            db.terms_with_next_action_from(20, 50),
            2,
            "the truncated 22 is left out"
        );
        assert_eq!(db.terms_with_next_action_from(22, 3), 0);
    }

    #[test]
    fn checkpoint_round_trip() {
        let mut db = Database::new(4, 2, 1).unwrap();
        push_n(&mut db, 0, 6, 3);
        let mut w = Writer::new();
        db.write(&mut w);
        let bytes = w.finish().unwrap();
        let mut back = Database::new(4, 2, 1).unwrap();
        back.read_into(&mut Reader::open(&bytes).unwrap()).unwrap();
        assert_eq!(back, db);
        let mut other = Database::new(5, 2, 1).unwrap();
        let err = other.read_into(&mut Reader::open(&bytes).unwrap());
        assert!(matches!(err, Err(Error::Checkpoint(_))), "{err:?}");
    }
}
