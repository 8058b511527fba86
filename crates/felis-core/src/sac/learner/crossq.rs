//! CrossQ's parts of the update (Bhatt et al. 2024, Algorithm 1): the next actions drawn with the
//! actor in evaluation mode, and the critics' one joint pass over `[(s, a); (s', a')]`.
use super::*;

impl Sac {
    /// CrossQ: a' ~ pi(.|s') for the minibatch's next states, the actor normalised by its running
    /// statistics (SBX's evaluation mode), into `work.a_pi` and `work.log_pi`.
    pub(super) fn next_actions(&mut self) {
        let actor = (
            &self.actor,
            &self.phi[..],
            Some(Mode::Eval(&self.phi_stats)),
        );
        let w = &mut self.work;
        w.sample_policy(actor, &mut self.update_rng, true, self.act_dim);
    }

    /// CrossQ: both critics on the joint batch `[(s, a); (s', a')]` (2B rows) in training mode,
    /// so that batch normalisation's statistics are those of both halves; from the second half
    /// the targets `y = r + gamma (1 - d) (min_i Q_i(s', a') - alpha log pi(a'|s'))`, held fixed;
    /// and `dJ_Q/dQ_i` into `work.dq` (`(Q_i - y) / B` on the first half, 0 on the second).
    /// Returns `J_Q` and the mean Q on the first half.
    pub(super) fn joint_critic_forward(&mut self, alpha: f32) -> (f64, f64) {
        let (od, ad, w) = (self.obs_dim, self.act_dim, &mut self.work);
        let b = w.mb.len;
        concat_rows(&w.mb.obs, od, &w.mb.act, ad, &mut w.sa);
        append_rows(&w.mb.next_obs, od, &w.a_pi, ad, &mut w.sa);
        for i in 0..2 {
            let bn = Some(Mode::training(&mut self.theta_stats[i]));
            let rng = Some(&mut self.dropout_rng);
            let theta = &self.theta[i];
            let q = self
                .critic
                .forward_with(theta, &w.sa, 2 * b, rng, bn, &mut w.q_tape[i]);
            w.q[i].clear();
            w.q[i].extend_from_slice(q);
        }
        let gamma = self.settings.gamma as f32;
        w.y.clear();
        for k in 0..b {
            let (q1, q2) = (w.q[0][b + k], w.q[1][b + k]);
            let (r, d) = (w.mb.reward[k], w.mb.terminal[k]);
            w.y.push(soft_target(r, d, gamma, q1, q2, alpha, w.log_pi[k]));
        }
        let (mut loss, mut sum_q) = (0.0f64, 0.0f64);
        for i in 0..2 {
            squared_error(&w.q[i][..b], &w.y, &mut w.dq[i], &mut loss, &mut sum_q);
            w.dq[i].resize(2 * b, 0.0);
        }
        (loss, sum_q / b as f64)
    }
}
