//! A PPO [`Segment`] as a transition batch: its arrays back to back in the flat `[f32]` payload
//! in [`TransitionLayout`] order, its counts and collection statistics in the [`BatchHeader`].

use gentrack_ppo::{PpoIteration, Segment};
use gentrack_proto::{BatchHeader, PROTOCOL_VERSION, TransitionLayout};

use crate::NodeError;

/// The layout of a segment (it must hold raw observations: the learner's normalisers need them).
pub fn layout(segment: &Segment) -> TransitionLayout {
    let rows = (segment.robots * segment.steps).max(1);
    TransitionLayout {
        robots: segment.robots,
        steps: segment.steps,
        actor_obs: segment.actor_obs.len() / rows,
        critic_obs: segment.critic_obs.len() / rows,
        actions: segment.log_std.len(),
    }
}

fn arrays(segment: &Segment) -> [&[f32]; 10] {
    [
        &segment.actor_obs,
        &segment.critic_obs,
        &segment.raw_actor_obs,
        &segment.raw_critic_obs,
        &segment.actions,
        &segment.means,
        &segment.log_probs,
        &segment.values,
        &segment.advantages,
        &segment.returns,
    ]
}

/// The header of `segment` from `actor`, collected by `policy_version`, its `sequence`-th batch.
pub fn header(
    segment: &Segment,
    actor: u32,
    policy_version: gentrack_proto::TrackerVersion,
    sequence: u64,
) -> BatchHeader {
    let l = layout(segment);
    let s = &segment.stats;
    let episodes = s.episodes as f64;
    BatchHeader {
        protocol: PROTOCOL_VERSION,
        actor,
        policy_version,
        sequence,
        robots: l.robots as u32,
        steps: l.steps as u32,
        actor_obs: l.actor_obs as u32,
        critic_obs: l.critic_obs as u32,
        actions: l.actions as u32,
        episodes: s.episodes as u32,
        return_sum: s.mean_episode_return.unwrap_or(0.0) * episodes,
        length_sum: s.mean_episode_length.unwrap_or(0.0) * episodes,
        reward_sum: s.mean_step_reward * s.env_steps as f64,
        collect_s: s.collect_s,
        physics_s: s.physics_s,
    }
}

/// Checks that every array has its layout's length.
pub fn check(segment: &Segment) -> Result<TransitionLayout, NodeError> {
    let l = layout(segment);
    for (k, (array, width)) in arrays(segment).iter().zip(l.widths()).enumerate() {
        if array.len() != l.rows() * width {
            return Err(NodeError::Batch(format!(
                "array {k} holds {} numbers, the layout {} ({} rows x {width}); raw observations are required",
                array.len(),
                l.rows() * width,
                l.rows()
            )));
        }
    }
    Ok(l)
}

/// Writes `segment` into a payload of exactly `layout(segment).len()` numbers.
pub fn write(segment: &Segment, out: &mut [f32]) -> Result<(), NodeError> {
    let l = check(segment)?;
    if out.len() != l.len() {
        return Err(NodeError::Batch(format!(
            "payload of {} numbers for a segment of {}",
            out.len(),
            l.len()
        )));
    }
    let mut at = 0;
    for array in arrays(segment)
        .into_iter()
        .chain([segment.log_std.as_slice()])
    {
        out[at..at + array.len()].copy_from_slice(array);
        at += array.len();
    }
    Ok(())
}

/// Reads a segment back from a batch.
pub fn read(header: &BatchHeader, payload: &[f32]) -> Result<Segment, NodeError> {
    if header.protocol != PROTOCOL_VERSION {
        return Err(NodeError::Batch(format!(
            "protocol {} (this build speaks {PROTOCOL_VERSION})",
            header.protocol
        )));
    }
    let l = TransitionLayout::of(header);
    if payload.len() != l.len() {
        return Err(NodeError::Batch(format!(
            "{} numbers, the header's layout needs {}",
            payload.len(),
            l.len()
        )));
    }
    let mut at = 0;
    let mut take = |n: usize| {
        let v = payload[at..at + n].to_vec();
        at += n;
        v
    };
    let w = l.widths();
    let r = l.rows();
    let (actor_obs, critic_obs) = (take(r * w[0]), take(r * w[1]));
    let (raw_actor_obs, raw_critic_obs) = (take(r * w[2]), take(r * w[3]));
    let (actions, means) = (take(r * w[4]), take(r * w[5]));
    let (log_probs, values, advantages, returns) = (take(r), take(r), take(r), take(r));
    let log_std = take(l.actions);
    let env_steps = r;
    let episodes = header.episodes as usize;
    let per_episode = |sum: f64| (episodes > 0).then(|| sum / episodes as f64);
    Ok(Segment {
        robots: l.robots,
        steps: l.steps,
        actor_obs,
        critic_obs,
        raw_actor_obs,
        raw_critic_obs,
        actions,
        means,
        log_probs,
        values,
        advantages,
        returns,
        log_std,
        stats: PpoIteration {
            env_steps,
            episodes,
            mean_episode_return: per_episode(header.return_sum),
            mean_episode_length: per_episode(header.length_sum),
            mean_step_reward: header.reward_sum / env_steps.max(1) as f64,
            collect_s: header.collect_s,
            physics_s: header.physics_s,
            ..Default::default()
        },
    })
}
