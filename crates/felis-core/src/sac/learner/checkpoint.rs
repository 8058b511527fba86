//! The SAC learner's record in a checkpoint: shapes, parameters, targets, Adam moments, the
//! buffer, counters and the generators. The settings are not in it (since format 5): they are the
//! agent's, which its checkpoint holds by name, and the decoder is given them.
use super::*;

impl Sac {
    /// All state but the settings: shapes, parameters, targets, Adam moments, the buffer, counters
    /// and the generators, so that [`decode`](Self::decode), given the same settings, continues
    /// bit for bit.
    pub fn encode(&self, w: &mut Writer) {
        w.str("sac");
        w.u64(self.obs_dim as u64);
        w.u64(self.act_dim as u64);
        for p in [
            &self.phi,
            &self.theta[0],
            &self.theta[1],
            &self.theta_bar[0],
            &self.theta_bar[1],
        ] {
            f32_codec::write(w, p);
        }
        for stats in [&self.phi_stats, &self.theta_stats[0], &self.theta_stats[1]] {
            f32_codec::write(w, &stats.mean);
            f32_codec::write(w, &stats.var);
            w.u64(stats.passes);
        }
        f32_codec::write(w, &[self.log_alpha]);
        for adam in [
            &self.adam_phi,
            &self.adam_theta[0],
            &self.adam_theta[1],
            &self.adam_alpha,
        ] {
            adam.encode(w);
        }
        self.buffer.encode(w);
        w.u64(self.steps);
        w.u64(self.updates);
        for rng in [&self.explore_rng, &self.update_rng, &self.dropout_rng] {
            for x in rng.state() {
                w.u64(x);
            }
        }
    }

    /// A learner of `settings` (those it was written with) as [`encode`](Self::encode) wrote it.
    pub fn decode(r: &mut Reader, settings: SacSettings) -> Result<Self> {
        let (obs_dim, act_dim) = Self::decode_header(r, &settings)?;
        // Sizes the memory cannot hold stay a memory error: the record may be sound.
        let mut s = Sac::new(obs_dim, act_dim, settings, 0).map_err(|e| match e {
            Error::Memory(_) => e,
            other => corrupt(&other.to_string()),
        })?;
        s.decode_state(r)?;
        Ok(s)
    }

    /// The shapes that open the record: with `settings`, what a learner to read the rest into is
    /// built from. A record before format 5 holds its settings by position next: they are read,
    /// validated and must be `settings`.
    pub fn decode_header(r: &mut Reader, settings: &SacSettings) -> Result<(usize, usize)> {
        if r.str()? != "sac" {
            return Err(corrupt("not a SAC learner's record"));
        }
        let obs_dim = r.size(MAX_DIM, "the SAC learner's state dimension")?;
        let act_dim = r.size(MAX_DIM, "the SAC learner's action dimension")?;
        if r.version() < 5 && SacSettings::decode_positional(r, &settings.table)? != *settings {
            return Err(corrupt(
                "its SAC learner's settings differ from the agent's",
            ));
        }
        Ok((obs_dim, act_dim))
    }

    /// The rest of the record into this learner, built from its header: every array must have
    /// the length this learner's shapes give it.
    pub fn decode_state(&mut self, r: &mut Reader) -> Result<()> {
        let s = self;
        let (na, nc) = (s.actor.n_params(), s.critic.n_params());
        s.phi = f32_codec::read(r, na, "the actor")?;
        for (i, what) in ["critic 1", "critic 2"].iter().enumerate() {
            s.theta[i] = f32_codec::read(r, nc, what)?;
        }
        let n_bar = s.theta_bar[0].len();
        for (i, what) in ["target critic 1", "target critic 2"].iter().enumerate() {
            s.theta_bar[i] = f32_codec::read(r, n_bar, what)?;
        }
        // Format 4 added the running statistics (empty without batch normalisation).
        if r.version() >= 4 {
            let sizes = [s.phi_stats.mean.len(), s.theta_stats[0].mean.len()];
            let whats = ["the actor", "critic 1", "critic 2"];
            for (k, what) in whats.iter().enumerate() {
                let n = sizes[k.min(1)];
                let mean = f32_codec::read(r, n, &format!("{what}'s running means"))?;
                let var = f32_codec::read(r, n, &format!("{what}'s running variances"))?;
                let passes = r.u64()?;
                let stats = Stats { mean, var, passes };
                match k {
                    0 => s.phi_stats = stats,
                    _ => s.theta_stats[k - 1] = stats,
                }
            }
        }
        s.log_alpha = f32_codec::read(r, 1, "log alpha")?[0];
        let b1 = s.settings.adam_beta1;
        s.adam_phi = Adam::decode(r, na, "the actor")?.with_beta1(b1);
        s.adam_theta = [
            Adam::decode(r, nc, "critic 1")?.with_beta1(b1),
            Adam::decode(r, nc, "critic 2")?.with_beta1(b1),
        ];
        s.adam_alpha = Adam::decode(r, 1, "log alpha")?.with_beta1(b1);
        let (od, ad) = (s.obs_dim, s.act_dim);
        s.buffer = ReplayBuffer::decode(r, od, ad, s.settings.buffer_size)?;
        s.steps = r.u64()?;
        if !s.buffer.holds(s.steps) {
            return Err(corrupt(&format!(
                "a replay buffer of {} transitions, which {} steps do not leave",
                s.buffer.len(),
                s.steps
            )));
        }
        s.updates = r.u64()?;
        let mut rng = || -> Result<Rng> {
            let st = [r.u64()?, r.u64()?, r.u64()?, r.u64()?];
            Rng::from_state(st).ok_or_else(|| corrupt("a random generator's state is zero"))
        };
        (s.explore_rng, s.update_rng, s.dropout_rng) = (rng()?, rng()?, rng()?);
        Ok(())
    }
}
