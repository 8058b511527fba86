//! The window one replay reads: a stretch of the database gathered into flat rows.
use crate::database::{Database, End};

/// The stretch of the database one replay reads: tuples i, i+1, ..., i+len-1 and the state after
/// the last one.
#[derive(Clone, Debug, Default)]
pub struct Window {
    /// terms of the sum
    pub len: usize,
    pub obs_dim: usize,
    pub act_dim: usize,
    /// whether the action (and its behaviour density) of tuple i+len follows the `len` actions
    /// of the window's own tuples: what a chi = 1 estimator reads
    pub next_action: bool,
    /// `len + 1` states: s_i, ..., s_{i+len-1}, then s_{i+len} (the next state of the last tuple)
    pub states: Vec<f64>,
    pub actions: Vec<f64>,
    pub rewards: Vec<f64>,
    pub behaviour_logp: Vec<f64>,
    /// whether the last tuple's next state is terminal (its value is then 0)
    pub ends_terminal: bool,
}

impl Window {
    pub(super) fn gather(&mut self, db: &Database, i: u64, len: usize, next_action: bool) {
        self.len = len;
        self.next_action = next_action;
        self.obs_dim = db.state_at(0).len();
        self.act_dim = db.action_at(0).len();
        self.states.clear();
        self.actions.clear();
        self.rewards.clear();
        self.behaviour_logp.clear();
        // The window is one run of the ring, or two where it wraps: copy runs, not rows.
        let first = db.slot(i);
        let head = len.min(db.capacity() - first);
        let mut last = first;
        for (start, n) in [(first, head), (0, len - head)] {
            if n > 0 {
                let run = db.run(start, n);
                self.states.extend_from_slice(run.states);
                self.actions.extend_from_slice(run.actions);
                self.rewards.extend_from_slice(run.rewards);
                self.behaviour_logp.extend_from_slice(run.behaviour_logp);
                last = start + n - 1;
            }
        }
        // Within a trial s_{t+1} is the next tuple's state; the last one comes from its own tuple.
        self.states.extend_from_slice(db.next_state_at(last));
        self.ends_terminal = db.end_at(last) == End::Terminal;
        if next_action {
            let next = db.next_slot(last);
            self.actions.extend_from_slice(db.action_at(next));
            self.behaviour_logp.push(db.behaviour_logp_at(next));
        }
    }
}
