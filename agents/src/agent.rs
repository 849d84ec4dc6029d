//! The common agent interface and the batched helper.

use rayon::prelude::*;

use crate::error::{AgentError, Result};
use crate::obs::NU;

/// One observation in, four actions in [−1, 1] out.
///
/// Model-based agents read x, the reference preview and the road preview from
/// the observation through its `ObsLayout`. An agent may hold state (the MPC
/// keeps one QP solver), so `act` takes `&mut self`; batches use one agent per
/// row (see [`act_batch`]).
pub trait Agent: Send {
    /// Writes the action (4 entries, `u / travel_limit` clipped to [−1, 1]) for
    /// one observation of length [`Agent::obs_dim`].
    fn act(&mut self, obs: &[f32], action: &mut [f32]) -> Result<()>;

    /// The observation length this agent reads.
    fn obs_dim(&self) -> usize;

    /// A short name, e.g. `"LQR"`.
    fn name(&self) -> &'static str;
}

impl<T: Agent + ?Sized> Agent for Box<T> {
    fn act(&mut self, obs: &[f32], action: &mut [f32]) -> Result<()> {
        (**self).act(obs, action)
    }

    fn obs_dim(&self) -> usize {
        (**self).obs_dim()
    }

    fn name(&self) -> &'static str {
        (**self).name()
    }
}

/// Checks a batch's shapes; returns the observation length, or `None` for an empty batch.
fn check_batch<A: Agent>(agents: &[A], obs: &[f32], actions: &[f32]) -> Result<Option<usize>> {
    let n = agents.len();
    if actions.len() != n * NU {
        return Err(AgentError::shape(
            "actions",
            format!("({n}, {NU}) = {} entries", n * NU),
            format!("{} entries", actions.len()),
        ));
    }
    if n == 0 {
        return if obs.is_empty() {
            Ok(None)
        } else {
            Err(AgentError::shape(
                "obs",
                "0 entries for 0 agents",
                obs.len(),
            ))
        };
    }
    let dim = agents[0].obs_dim();
    if obs.len() != n * dim || agents.iter().any(|a| a.obs_dim() != dim) {
        return Err(AgentError::shape(
            "obs",
            format!("({n}, {dim}) = {} entries, one row per agent", n * dim),
            format!("{} entries", obs.len()),
        ));
    }
    if dim == 0 {
        return Err(AgentError::shape("obs", "obs_dim >= 1", 0));
    }
    Ok(Some(dim))
}

/// Acts for a batch: row i of `obs` (N × obs_dim, row-major) goes to
/// `agents[i]`, its action to row i of `actions` (N × 4). Rows run in parallel
/// (rayon); each row's arithmetic is the same as a serial `act`, so results do
/// not depend on the thread count. The first failing row's error is returned.
pub fn act_batch<A: Agent>(agents: &mut [A], obs: &[f32], actions: &mut [f32]) -> Result<()> {
    let Some(dim) = check_batch(agents, obs, actions)? else {
        return Ok(());
    };
    agents
        .par_iter_mut()
        .zip(obs.par_chunks(dim))
        .zip(actions.par_chunks_mut(NU))
        .try_for_each(|((agent, o), a)| agent.act(o, a))
}

/// [`act_batch`] without threads: the reference for the parallel version.
pub fn act_batch_serial<A: Agent>(
    agents: &mut [A],
    obs: &[f32],
    actions: &mut [f32],
) -> Result<()> {
    let Some(dim) = check_batch(agents, obs, actions)? else {
        return Ok(());
    };
    for ((agent, o), a) in agents
        .iter_mut()
        .zip(obs.chunks(dim))
        .zip(actions.chunks_mut(NU))
    {
        agent.act(o, a)?;
    }
    Ok(())
}
