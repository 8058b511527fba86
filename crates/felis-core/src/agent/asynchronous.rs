//! The agent's asynchronous mode: learning that never holds the robot up. A learner thread
//! runs the updates while `act` answers at once from the newest policy it published.
//!
//! - The hand-over: after each [`PUBLISH_EVERY`] updates (and after a transition a learner that
//!   learns in `observe` took in, as BAC does) the thread takes a whole snapshot of what acting
//!   needs ([`Learner::acting_policy`]) and swaps an `Arc` of it in, under a mutex held only for
//!   the swap; `act` clones the newest `Arc` under the same mutex and computes with it, so it
//!   never sees a policy in the middle of an update, and never waits for one.
//! - The data: `observe` pushes the owned transition into a queue under that mutex and wakes
//!   the thread, which drains the queue into the learner (its `observe`, `cut_trial`) before each
//!   round of updates. The learner lives behind its own mutex, which the thread holds through a
//!   round: a checkpoint, a read of the learner, or [`Agent::stop_learning`] take it between two
//!   rounds (an update boundary), drain the queue into the learner, and so see exactly an inline
//!   agent (whose bytes load as any checkpoint's: the format does not change).
//! - The pace: each transition taken in makes the updates the inline mode's simulated clock
//!   does after it due (`replays_due`); the thread does at most those, in rounds of
//!   [`PUBLISH_EVERY`], and waits when it has caught up. When it cannot keep up it does fewer
//!   and the backlog waits; `act` and `observe` never wait for it ([`Progress`] counts both).
//! - Errors: an update refused or diverged, or a transition that made BAC diverge, ends the
//!   thread; the error is kept and returned by the caller's next `act`, `observe`, `learn`,
//!   `stop_learning` or checkpoint, which first brings the learner back: the agent is then
//!   inline, as the inline mode leaves it after that error (diverged, or sound after a refused
//!   step), and may start learning again.
//!
//! Which updates run between two actions depends on the threads' timing: unlike the inline mode
//! under the simulated clock, a run in this mode is not reproducible bit for bit.
use super::{Agent, Pending};
use crate::database::End;
use crate::error::{Error, Result};
use crate::kernels::Simd;
use crate::learner::{ActingPolicy, Learner, ReplayStats, Transition};
use crate::rng::Rng;
use std::collections::VecDeque;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::{Arc, Condvar, Mutex, MutexGuard, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Updates in a round of the learner thread, after which it publishes the policy: 1, as
/// copying an actor costs less than one of its updates (an update runs the actor at least once,
/// and the critics too), so that `act` sees each update at once.
pub const PUBLISH_EVERY: u64 = 1;

/// The counters of the asynchronous mode since [`Agent::start_learning`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Progress {
    /// Transitions the learner thread has taken in.
    pub received: u64,
    /// Updates (replays) due after them: those the inline mode's simulated clock does.
    pub due: u64,
    /// Updates done (at most `due`; fewer while the thread is behind, or where the learner had
    /// nothing to do, as an inline `learn` stops).
    pub done: u64,
    /// Policies published since the start: the version of the newest (0: the one at the start).
    pub version: u64,
}

/// The policy the last `act` of the asynchronous mode used, and how far it was behind.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct PolicyAge {
    /// Its version ([`Progress::version`] when it was published).
    pub version: u64,
    /// Updates done when it was published.
    pub updates: u64,
    /// Transitions the agent had observed that its learner had not taken in.
    pub steps_behind: u64,
    /// Updates due by the transitions taken in at the time of the act that it lacked.
    pub updates_behind: u64,
}

/// What `observe` hands the learner thread, in order.
enum Msg {
    Step {
        state: Vec<f64>,
        action: Vec<f64>,
        logp: f64,
        reward: f64,
        next_state: Vec<f64>,
        end: End,
    },
    /// The next state does not follow the last transition ([`Learner::cut_trial`]).
    Cut,
}

/// A published policy.
#[derive(Debug)]
struct Published {
    policy: Box<dyn ActingPolicy>,
    version: u64,
    /// updates done, and transitions taken in, when it was published
    updates: u64,
    steps: u64,
}

/// What the caller and the thread share under one mutex, held only to read or write it.
struct Board {
    queue: VecDeque<Msg>,
    stop: bool,
    /// the thread has done every update due (it waits for a transition)
    idle: bool,
    policy: Arc<Published>,
    progress: Progress,
    /// the updates' totals since the last `learn`
    stats: ReplayStats,
    error: Option<Error>,
}

/// The learner and what its updates use, held by the thread through a round.
struct Seat {
    learner: Box<dyn Learner>,
    replay_rng: Rng,
    /// the learner learns in `learn` (else in `observe`, as BAC)
    replays: bool,
    /// t as the learner has it
    steps: u64,
    received: u64,
    due: u64,
    done: u64,
    version: u64,
}

/// The kernels, and the step sizes' names for a divergence's message.
type Ctx = (Simd, &'static str);

struct Shared {
    board: Mutex<Board>,
    wake: Condvar,
    /// signalled when the thread has caught up or ended
    caught_up: Condvar,
    seat: Mutex<Seat>,
    simd: Simd,
    step_sizes: &'static str,
}

fn panicked() -> Error {
    Error::Usage("the learner thread panicked (a bug in felis: please report it); the agent is back in the inline mode".into())
}

/// A lock that a panic elsewhere does not poison for good (the thread catches its panics and
/// reports them as an error).
fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

impl Seat {
    /// The caller's messages, in their order, into the learner; whether its policy changed.
    fn take_in(&mut self, msgs: VecDeque<Msg>, (simd, step_sizes): Ctx) -> Result<bool> {
        let mut changed = false;
        for msg in msgs {
            let Msg::Step {
                state,
                action,
                logp,
                reward,
                next_state,
                end,
            } = msg
            else {
                self.learner.cut_trial();
                continue;
            };
            let t = Transition {
                state: &state,
                action: &action,
                logp,
                reward,
                next_state: &next_state,
                end,
            };
            self.learner.observe(simd, &t);
            self.steps += 1;
            self.received += 1;
            self.due += self.learner.replays_due(self.steps);
            if !self.replays {
                changed = true;
                if !self.learner.is_finite(simd) {
                    return Err(super::diverged(step_sizes));
                }
            }
        }
        Ok(changed)
    }

    /// At most [`PUBLISH_EVERY`] of the updates due, as the inline `learn` does them.
    fn update(&mut self, (simd, step_sizes): Ctx) -> Result<ReplayStats> {
        let n = (self.due - self.done).min(PUBLISH_EVERY);
        let mut stats = ReplayStats::default();
        if n == 0 {
            return Ok(stats);
        }
        let rng = &mut self.replay_rng;
        let learned = self.learner.learn(simd, n, None, rng, &mut stats);
        self.done += stats.replays;
        learned?;
        if self.learner.database_len() > 0 && !self.learner.is_finite(simd) {
            return Err(super::diverged(step_sizes));
        }
        // Fewer than asked: the learner has nothing more to do now (as an inline learn stops).
        if stats.replays < n {
            self.due = self.done;
        }
        Ok(stats)
    }

    fn progress(&self) -> Progress {
        Progress {
            received: self.received,
            due: self.due,
            done: self.done,
            version: self.version,
        }
    }
}

impl Shared {
    fn ctx(&self) -> Ctx {
        (self.simd, self.step_sizes)
    }

    /// Publishes the seat's learner's policy when `changed`, and posts the counters.
    fn post(&self, seat: &mut Seat, changed: bool, stats: &ReplayStats) {
        let published = changed.then(|| {
            seat.version += 1;
            Arc::new(Published {
                policy: seat.learner.acting_policy(),
                version: seat.version,
                updates: seat.done,
                steps: seat.steps,
            })
        });
        let mut board = lock(&self.board);
        let old = published.map(|p| std::mem::replace(&mut board.policy, p));
        board.progress = seat.progress();
        board.idle = seat.due == seat.done;
        board.stats.add(stats);
        if board.idle {
            self.caught_up.notify_all();
        }
        drop(board);
        drop(old); // freed (where `act` holds it no more) outside the lock
    }

    /// The learner thread: rounds of taking the transitions in and updating, until stopped.
    fn run(&self) {
        loop {
            let msgs = {
                let mut board = lock(&self.board);
                while !board.stop && board.queue.is_empty() && board.idle {
                    board = self
                        .wake
                        .wait(board)
                        .unwrap_or_else(PoisonError::into_inner);
                }
                if board.stop {
                    return;
                }
                board.idle = false;
                std::mem::take(&mut board.queue)
            };
            let mut seat = lock(&self.seat);
            let round = seat
                .take_in(msgs, self.ctx())
                .and_then(|changed| Ok((changed, seat.update(self.ctx())?)));
            match round {
                Ok((changed, stats)) => self.post(&mut seat, changed || stats.replays > 0, &stats),
                Err(e) => {
                    lock(&self.board).error = Some(e);
                    self.caught_up.notify_all();
                    return;
                }
            }
        }
    }
}

/// The thread, stopped and joined when dropped (an agent dropped while learning).
struct Handle {
    shared: Arc<Shared>,
    thread: Option<JoinHandle<()>>,
}

impl Handle {
    /// Stops the thread at its next update boundary and waits for it; whether it panicked.
    fn stop(&mut self) -> bool {
        lock(&self.shared.board).stop = true;
        self.shared.wake.notify_all();
        self.thread.take().is_some_and(|t| t.join().is_err())
    }
}

impl Drop for Handle {
    fn drop(&mut self) {
        self.stop();
    }
}

/// The asynchronous mode's side of an [`Agent`]: the thread, and what acting keeps here.
pub(crate) struct Worker {
    handle: Handle,
    /// the learner's own exploration stream (SAC's), drawn from here while it is away
    explore: Option<Rng>,
    acted: Option<PolicyAge>,
}

impl std::fmt::Debug for Worker {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let progress = lock(&self.handle.shared.board).progress;
        f.debug_struct("Worker")
            .field("progress", &progress)
            .finish_non_exhaustive()
    }
}

impl Worker {
    fn shared(&self) -> &Shared {
        &self.handle.shared
    }

    /// `f` of the learner at an update boundary, the queue drained into it (and its exploration
    /// stream the one acting drew from): the learner as an inline agent would have it. A kept
    /// error is returned instead where `check`.
    fn at_boundary<R>(&self, check: bool, f: impl FnOnce(&mut Seat) -> R) -> Result<R> {
        let shared = self.shared();
        let mut seat = lock(&shared.seat);
        let mut board = lock(&shared.board);
        if let (true, Some(e)) = (check, &board.error) {
            return Err(e.clone());
        }
        let msgs = std::mem::take(&mut board.queue);
        drop(board);
        match seat.take_in(msgs, shared.ctx()) {
            Ok(changed) => shared.post(&mut seat, changed, &ReplayStats::default()),
            Err(e) if check => {
                lock(&shared.board).error = Some(e.clone());
                return Err(e);
            }
            Err(_) => {}
        }
        shared.wake.notify_all(); // the updates those transitions made due
        if let (Some(rng), Some(stream)) = (&self.explore, seat.learner.exploration_stream()) {
            *stream = rng.clone();
        }
        Ok(f(&mut seat))
    }
}

impl Agent {
    /// Starts the asynchronous mode (see `agent::asynchronous`): a learner thread does the
    /// updates due by the transitions observed from now on, while `act` answers from the newest
    /// policy it published and `learn` only reports what it did. Nothing happens if it runs
    /// already; a diverged agent is refused.
    pub fn start_learning(&mut self) -> Result<()> {
        if self.worker.is_some() {
            return Ok(());
        }
        self.check_not_diverged()?;
        let away = Box::new(super::away::Away {
            precision: self.learner.precision(),
            step_sizes: self.learner.step_sizes(),
            n_parameters: self.learner.n_parameters(),
        });
        let mut learner = std::mem::replace(&mut self.learner, away);
        let explore = learner.exploration_stream().map(|r| r.clone());
        let policy = Arc::new(Published {
            policy: learner.acting_policy(),
            version: 0,
            updates: 0,
            steps: self.steps,
        });
        let seat = Seat {
            learner,
            replay_rng: self.replay_rng.clone(),
            replays: self.algorithm().replays(),
            steps: self.steps,
            received: 0,
            due: 0,
            done: 0,
            version: 0,
        };
        let shared = Arc::new(Shared {
            board: Mutex::new(Board {
                queue: VecDeque::new(),
                stop: false,
                idle: true,
                policy,
                progress: Progress::default(),
                stats: ReplayStats::default(),
                error: None,
            }),
            wake: Condvar::new(),
            caught_up: Condvar::new(),
            seat: Mutex::new(seat),
            simd: self.simd,
            step_sizes: self.learner.step_sizes(),
        });
        let theirs = Arc::clone(&shared);
        let spawned = std::thread::Builder::new()
            .name("felis-learner".into())
            .spawn(move || {
                if catch_unwind(AssertUnwindSafe(|| theirs.run())).is_err() {
                    lock(&theirs.board).error = Some(panicked());
                    theirs.caught_up.notify_all();
                }
            });
        match spawned {
            Ok(thread) => {
                let handle = Handle {
                    shared,
                    thread: Some(thread),
                };
                self.worker = Some(Worker {
                    handle,
                    explore,
                    acted: None,
                });
                Ok(())
            }
            Err(e) => {
                let shared = Arc::into_inner(shared).expect("no thread holds it");
                self.bring_back(shared, explore)?;
                Err(Error::Usage(format!("cannot start a learner thread: {e}")))
            }
        }
    }

    /// Stops the asynchronous mode at the thread's next update boundary, takes the transitions
    /// it had not taken in, and leaves the agent inline, exactly as an inline agent that had
    /// done those updates; returns the mode's counters (zeros if it was not running). An error
    /// the thread kept is returned here, the agent inline all the same.
    pub fn stop_learning(&mut self) -> Result<Progress> {
        let Some(mut worker) = self.worker.take() else {
            return Ok(Progress::default());
        };
        let thread_panicked = worker.handle.stop();
        let shared = Arc::clone(&worker.handle.shared);
        drop(worker.handle);
        let shared = Arc::into_inner(shared).expect("the thread has ended");
        if thread_panicked {
            lock(&shared.board).error.get_or_insert_with(panicked);
        }
        self.bring_back(shared, worker.explore)
    }

    /// The learner back from a thread that has ended, with the transitions it had not taken in:
    /// the agent inline, diverged if its learner is no longer finite.
    fn bring_back(&mut self, shared: Shared, explore: Option<Rng>) -> Result<Progress> {
        let ctx = shared.ctx();
        let board = shared.board.into_inner();
        let mut board = board.unwrap_or_else(PoisonError::into_inner);
        let seat = shared.seat.into_inner();
        let mut seat = seat.unwrap_or_else(PoisonError::into_inner);
        let drained = seat.take_in(std::mem::take(&mut board.queue), ctx);
        if let (Some(rng), Some(stream)) = (explore, seat.learner.exploration_stream()) {
            *stream = rng;
        }
        let progress = seat.progress();
        self.learner = seat.learner;
        self.replay_rng = seat.replay_rng;
        match board.error.or(drained.err()) {
            Some(e) => {
                if !self.learner.is_finite(self.simd) {
                    self.diverged = true;
                }
                Err(e)
            }
            None => Ok(progress),
        }
    }

    /// Waits until the learner thread has taken in every transition observed and done every
    /// update due, or has kept an error, or `deadline` has passed; whether it caught up (at
    /// once `true` inline). For tests, and for a run's end.
    pub fn catch_up(&self, deadline: Option<Instant>) -> bool {
        let Some(w) = &self.worker else {
            return true;
        };
        let shared = w.shared();
        let mut board = lock(&shared.board);
        loop {
            if board.error.is_some() {
                return false;
            }
            if board.queue.is_empty() && board.idle {
                return true;
            }
            let wait = match deadline {
                None => Duration::from_secs(3600),
                Some(d) => match d.checked_duration_since(Instant::now()) {
                    Some(left) if !left.is_zero() => left,
                    _ => return false,
                },
            };
            board = shared
                .caught_up
                .wait_timeout(board, wait)
                .unwrap_or_else(PoisonError::into_inner)
                .0;
        }
    }

    /// Whether the agent is in the asynchronous mode.
    pub fn asynchronous(&self) -> bool {
        self.worker.is_some()
    }

    /// The asynchronous mode's counters (`None` inline).
    pub fn learning_progress(&self) -> Option<Progress> {
        let w = self.worker.as_ref()?;
        Some(lock(&w.shared().board).progress)
    }

    /// The policy the last `act` of the asynchronous mode used (`None` inline, or before one).
    pub fn policy_age(&self) -> Option<PolicyAge> {
        self.worker.as_ref()?.acted
    }

    /// `f` of the learner, as [`Agent::gaussian_actor`] and the other reads see it inline; in the
    /// asynchronous mode at the thread's next update boundary, with every transition observed
    /// taken in (an error the thread kept is returned instead).
    pub fn with_learner<R>(&self, f: impl FnOnce(&dyn Learner) -> R) -> Result<R> {
        match &self.worker {
            None => Ok(f(&*self.learner)),
            Some(w) => w.at_boundary(true, |seat| f(&*seat.learner)),
        }
    }

    /// The learner and the replay stream as a checkpoint of the agent has them now.
    pub(super) fn with_seat<R>(&self, f: impl FnOnce(&dyn Learner, &Rng) -> R) -> Result<R> {
        match &self.worker {
            None => Ok(f(&*self.learner, &self.replay_rng)),
            Some(w) => w.at_boundary(true, |seat| f(&*seat.learner, &seat.replay_rng)),
        }
    }

    /// A copy of the agent, inline (in the asynchronous mode, as at the thread's next update
    /// boundary).
    pub(super) fn inline_copy(&self) -> Agent {
        let (learner, replay_rng) = match &self.worker {
            None => (self.learner.clone_box(), self.replay_rng.clone()),
            Some(w) => w
                .at_boundary(false, |seat| {
                    (seat.learner.clone_box(), seat.replay_rng.clone())
                })
                .expect("not checked"),
        };
        Agent {
            settings: self.settings.clone(),
            obs_dim: self.obs_dim,
            act_dim: self.act_dim,
            seed: self.seed,
            simd: self.simd,
            learner,
            steps: self.steps,
            trials: self.trials,
            pending: self.pending.clone(),
            expected_state: self.expected_state.clone(),
            act_rng: self.act_rng.clone(),
            replay_rng,
            diverged: self.diverged,
            worker: None,
        }
    }

    /// Returns the error the thread kept, if it kept one, after stopping it.
    pub(super) fn surface(&mut self) -> Result<()> {
        let failed = self
            .worker
            .as_ref()
            .is_some_and(|w| lock(&w.shared().board).error.is_some());
        if failed {
            self.stop_learning()?;
        }
        Ok(())
    }

    /// `act` in the asynchronous mode, for a checked state.
    pub(super) fn act_async(&mut self, state: &[f64], explore: bool) -> Result<Vec<f64>> {
        self.surface()?;
        let w = self.worker.as_mut().expect("asynchronous");
        let (published, due) = {
            let board = lock(&w.handle.shared.board);
            (Arc::clone(&board.policy), board.progress.due)
        };
        let policy = &published.policy;
        let mu = policy.mean_action(self.simd, state);
        if mu.iter().any(|m| !m.is_finite()) {
            if policy.is_finite(self.simd) {
                return Err(super::state_too_large(state));
            }
            return Err(super::diverged(self.learner.step_sizes()));
        }
        w.acted = Some(PolicyAge {
            version: published.version,
            updates: published.updates,
            steps_behind: self.steps - published.steps,
            updates_behind: due.saturating_sub(published.updates),
        });
        if !explore {
            return Ok(mu);
        }
        if self.pending.is_some() {
            return Err(super::act_twice());
        }
        if let Some(expected) = self.expected_state.take() {
            if expected != state {
                lock(&w.handle.shared.board).queue.push_back(Msg::Cut);
                self.trials += 1;
            }
        }
        let mut action = vec![0.0; self.act_dim];
        let rng = w.explore.as_mut().unwrap_or(&mut self.act_rng);
        let logp = policy.sample(state, &mu, self.steps, rng, &mut action);
        self.pending = Some(Pending {
            state: state.to_vec(),
            action: action.clone(),
            logp,
        });
        Ok(action)
    }

    /// `observe`'s hand-over in the asynchronous mode: the transition to the thread's queue.
    pub(super) fn send(&self, p: Pending, reward: f64, next_state: &[f64], end: End) {
        let shared = self.worker.as_ref().expect("asynchronous").shared();
        lock(&shared.board).queue.push_back(Msg::Step {
            state: p.state,
            action: p.action,
            logp: p.logp,
            reward,
            next_state: next_state.to_vec(),
            end,
        });
        shared.wake.notify_one();
    }

    /// `learn` in the asynchronous mode: the totals of the updates the thread did since the
    /// last call (it learns by itself).
    pub(super) fn learned_async(&mut self) -> Result<ReplayStats> {
        self.surface()?;
        let w = self.worker.as_ref().expect("asynchronous");
        Ok(std::mem::take(&mut lock(&w.shared().board).stats))
    }

    /// The updates due that the thread has not done (`replays_due` in the asynchronous mode).
    pub(super) fn backlog(&self) -> u64 {
        self.learning_progress().map_or(0, |p| p.due - p.done)
    }
}
