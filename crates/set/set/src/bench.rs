//! What `gentrack bench services` measures, each beside its reference in the same run:
//!
//! - distributed training: environment steps per second the learner trains on, with `k` actor
//!   processes, against the physics-only rate of `k` threads stepping the same environments with
//!   zero actions (no inference, no transport, no learner): the ratio is what the set costs;
//! - weight broadcast: announcement sent -> file verified (SHA-256) -> policy loaded, in a second
//!   node;
//! - transport: transition batches of the size actors send, through iceoryx2 (loan, fill, send,
//!   receive, read) against a Unix-domain socket pair (write, read) of the same bytes.

use std::io::{Read, Write};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use gentrack_ppo::VecEnv;
use gentrack_proto::{BatchHeader, CheckpointKind, Role, SetName, TransitionLayout};
use gentrack_transport::{CheckpointStore, Ports};
use iceoryx2::port::update_connections::UpdateConnections;

use gentrack_coordinator::Coordinator;
use gentrack_node::{NodeError, SetConfig};

/// Environment steps per second of `threads` threads each stepping its own actor's environments
/// (zero actions) for `seconds`.
pub fn physics_only_rate(
    config: &SetConfig,
    threads: usize,
    seconds: f64,
) -> Result<f64, NodeError> {
    let model = gentrack_robot::Model::load_g1()?;
    let results: Vec<Result<(usize, f64), NodeError>> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads)
            .map(|t| {
                let model = &model;
                s.spawn(move || -> Result<(usize, f64), NodeError> {
                    let mut env = gentrack_actor::training_env(config, model, t as u64)?;
                    let actions = vec![0.0f32; env.num_envs() * env.action_dim()];
                    let (mut a, mut c) = (Vec::new(), Vec::new());
                    let clock = Instant::now();
                    let mut steps = 0;
                    while clock.elapsed().as_secs_f64() < seconds {
                        env.observe(&mut a, &mut c);
                        env.step(&actions);
                        steps += env.num_envs();
                    }
                    Ok((steps, clock.elapsed().as_secs_f64()))
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("bench thread"))
            .collect()
    });
    let mut rate = 0.0;
    for r in results {
        let (steps, s) = r?;
        rate += steps as f64 / s;
    }
    Ok(rate)
}

/// Environment steps per second of the single-process trainer (`gentrack train tracker`'s
/// `Ppo::iterate`) on `threads` physics threads with as many robots as `threads` actors hold:
/// what the set replaces. One warm-up iteration, then `iterations` timed.
pub fn single_process_rate(
    config: &SetConfig,
    threads: usize,
    iterations: usize,
) -> Result<f64, NodeError> {
    let model = gentrack_robot::Model::load_g1()?;
    let mut scaled = config.clone();
    scaled.actors.robots = config.actors.robots * threads;
    let mut env = gentrack_actor::training_env_on(&scaled, &model, 0, threads)?;
    let net = config.tracker.net();
    let policy = gentrack_policy::ActorCritic::new(net, &gentrack_policy::candle_device(), 0)?;
    let ppo_config = config.tracker.ppo_config();
    let mut ppo = gentrack_ppo::Ppo::with_backend(policy, ppo_config, 0, config.tracker.update)?;
    ppo.iterate(&mut env)?;
    let clock = Instant::now();
    let mut steps = 0;
    for _ in 0..iterations.max(1) {
        steps += ppo.iterate(&mut env)?.env_steps;
    }
    Ok(steps as f64 / clock.elapsed().as_secs_f64())
}

/// One distributed run: `actors` actor processes train to the config's budget; returns the
/// learner's environment steps per second over the run and the run summary.
pub fn distributed_rate(
    config: &SetConfig,
    actors: usize,
) -> Result<(f64, gentrack_records::RunSummary), NodeError> {
    let stop = Arc::new(AtomicBool::new(false));
    let mut sup = gentrack_coordinator::processes::Processes::new(config)?;
    let mut coordinator = Coordinator::new(config, actors)?;
    let summary = coordinator.run(&mut sup, &stop)?;
    let records: Vec<gentrack_records::LearnerIteration> =
        gentrack_records::read_lines(&gentrack_tracker_learner::metrics_path(config))?;
    // From the first update to the last: start-up (loading, the first segment) is not training.
    let (first, last) = (records.first(), records.last());
    let rate = match (first, last) {
        (Some(f), Some(l)) if records.len() > 1 => {
            (l.total_env_steps - f.total_env_steps) as f64 / (l.wall_s - f.wall_s).max(1e-9)
        }
        _ => 0.0,
    };
    Ok((rate, summary))
}

/// Milliseconds from a checkpoint announcement to the policy loaded in another node (median of
/// `repeats`).
pub fn broadcast_latency_ms(
    set: &SetName,
    dir: &std::path::Path,
    repeats: usize,
) -> Result<f64, NodeError> {
    let store = CheckpointStore::new(dir)?;
    let policy = gentrack_policy::ActorCritic::new(
        gentrack_tracking::train::spec_net(),
        &gentrack_policy::candle_device(),
        0,
    )?;
    let path = store.path(CheckpointKind::Tracker, 1);
    gentrack_policy::save_policy(
        &policy,
        &gentrack_tracking::ActorLayout::Lookahead.layout(),
        &Default::default(),
        &path,
    )?;
    let sealed = store.seal(CheckpointKind::Tracker, 1)?;
    let learner = Ports::new(set, Role::TrackerLearner, 0)?;
    let actor = Ports::new(set, Role::Actor, 0)?;
    let publisher = learner.checkpoint_publisher()?;
    let subscriber = actor.checkpoint_subscriber()?;
    let mut times = Vec::with_capacity(repeats);
    for _ in 0..repeats {
        let clock = Instant::now();
        publisher
            .send_copy(sealed)
            .map_err(|e| NodeError::Job(format!("{e:?}")))?;
        let got = loop {
            if let Some(c) = gentrack_transport::latest(&subscriber)? {
                break c;
            }
        };
        gentrack_node::load_verified(&got)?;
        times.push(clock.elapsed().as_secs_f64() * 1e3);
    }
    times.sort_by(f64::total_cmp);
    Ok(times[times.len() / 2])
}

/// Transition batches per second and GB/s through iceoryx2 and through a Unix socket pair.
#[derive(Debug, Clone, serde::Serialize)]
pub struct TransportRate {
    pub batch_floats: usize,
    pub batch_mb: f64,
    pub iceoryx2_batches_per_s: f64,
    pub unix_socket_batches_per_s: f64,
    pub iceoryx2_gb_per_s: f64,
    pub unix_socket_gb_per_s: f64,
}

pub fn transport_rate(
    set: &SetName,
    layout: TransitionLayout,
    seconds: f64,
) -> Result<TransportRate, NodeError> {
    let len = layout.len();
    let bytes = len * 4;
    // iceoryx2: one thread copies a filled batch into shared memory and sends it, another
    // receives it and copies it out (what the learner's segment reader does); the socket below
    // does the same two copies, plus the kernel's.
    let ice = {
        let deadline = Duration::from_secs_f64(seconds);
        let ready = Arc::new(std::sync::Barrier::new(2));
        let done = Arc::new(AtomicBool::new(false));
        let reader = {
            let (set, ready, done) = (set.clone(), ready.clone(), done.clone());
            std::thread::spawn(move || -> Result<u64, NodeError> {
                let l = Ports::new(&set, Role::TrackerLearner, 1)?;
                let subscriber = l.transition_subscriber()?;
                ready.wait();
                let mut buf = vec![0f32; len];
                let mut n = 0u64;
                loop {
                    match subscriber
                        .receive()
                        .map_err(|e| NodeError::Job(format!("{e:?}")))?
                    {
                        Some(s) => {
                            buf.copy_from_slice(s.payload());
                            n += 1;
                        }
                        None if done.load(std::sync::atomic::Ordering::Acquire) => break,
                        None => std::hint::spin_loop(),
                    }
                }
                std::hint::black_box(&buf);
                Ok(n)
            })
        };
        let a = Ports::new(set, Role::Actor, 1)?;
        let publisher = a.transition_publisher(len)?;
        let data: Vec<f32> = (0..len).map(|i| i as f32).collect();
        ready.wait();
        // The subscriber must be connected before the first send.
        publisher
            .update_connections()
            .map_err(|e| NodeError::Job(format!("{e:?}")))?;
        let clock = Instant::now();
        let mut sent = 0u64;
        while clock.elapsed() < deadline {
            let sample = publisher
                .loan_slice_uninit(len)
                .map_err(|e| NodeError::Job(format!("{e:?}")))?;
            let mut sample = sample.write_from_slice(&data);
            *sample.user_header_mut() = BatchHeader {
                sequence: sent,
                ..Default::default()
            };
            sample
                .send()
                .map_err(|e| NodeError::Job(format!("{e:?}")))?;
            sent += 1;
        }
        done.store(true, std::sync::atomic::Ordering::Release);
        let received = reader.join().expect("reader")?;
        received as f64 / clock.elapsed().as_secs_f64()
    };
    // Unix socket: the same bytes written by one thread and read by another.
    let unix = {
        let (mut tx, mut rx) = std::os::unix::net::UnixStream::pair()
            .map_err(gentrack_node::io(std::path::Path::new("<socketpair>")))?;
        let deadline = Duration::from_secs_f64(seconds);
        let writer = std::thread::spawn(move || {
            let buf: Vec<u8> = (0..bytes).map(|i| i as u8).collect();
            let clock = Instant::now();
            let mut n = 0u64;
            while clock.elapsed() < deadline {
                if tx.write_all(&buf).is_err() {
                    break;
                }
                n += 1;
            }
            n
        });
        let mut buf = vec![0u8; bytes];
        let clock = Instant::now();
        let mut n = 0u64;
        while rx.read_exact(&mut buf).is_ok() {
            n += 1;
        }
        let sent = writer.join().expect("writer");
        debug_assert!(n <= sent);
        n as f64 / clock.elapsed().as_secs_f64()
    };
    let gb = |rate: f64| rate * bytes as f64 / 1e9;
    Ok(TransportRate {
        batch_floats: len,
        batch_mb: bytes as f64 / 1e6,
        iceoryx2_batches_per_s: ice,
        unix_socket_batches_per_s: unix,
        iceoryx2_gb_per_s: gb(ice),
        unix_socket_gb_per_s: gb(unix),
    })
}
