//! Two bridges in one process, joined over TCP on the loopback: a hub for set A and a spoke for
//! set B (two sets, because both share this machine's shared memory). Every service crosses in
//! its direction, a checkpoint file is fetched, checked and re-announced with the spoke's path,
//! a damaged one is refused, and a shutdown ends both.

use super::*;
use gentrack_proto::{Label, Phase};
use gentrack_transport::{CheckpointStore, Ports};

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn until<T>(what: &str, mut f: impl FnMut() -> Option<T>) -> T {
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        if let Some(v) = f() {
            return v;
        }
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn start(
    spec: BridgeSpec,
    stop: &Arc<AtomicBool>,
) -> std::thread::JoinHandle<Result<BridgeSummary, String>> {
    let stop = stop.clone();
    std::thread::spawn(move || {
        let mut bridge = Bridge::new(&spec).map_err(|e| e.to_string())?;
        bridge.run(&stop).map_err(|e| e.to_string())
    })
}

#[test]
fn every_service_crosses_in_its_direction_and_files_are_checked() {
    let pid = std::process::id();
    let (a, b) = (
        SetName::new(&format!("lk-{pid}-a")).unwrap(),
        SetName::new(&format!("lk-{pid}-b")).unwrap(),
    );
    let dir = tempfile::tempdir().unwrap();
    let (hub_dir, spoke_dir) = (dir.path().join("hub"), dir.path().join("spoke"));
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let stop = Arc::new(AtomicBool::new(false));
    let hub = start(
        BridgeSpec {
            side: Side::Hub,
            set: a.clone(),
            link_set: a.clone(),
            id: 0,
            endpoints: vec![endpoint.clone()],
            checkpoint_dir: hub_dir.clone(),
        },
        &stop,
    );
    let spoke = start(
        BridgeSpec {
            side: Side::Spoke,
            set: b.clone(),
            link_set: a.clone(),
            id: 5,
            endpoints: vec![endpoint],
            checkpoint_dir: spoke_dir.clone(),
        },
        &stop,
    );
    let at_hub = Ports::new(&a, Role::TrackerLearner, 0).unwrap();
    let at_spoke = Ports::new(&b, Role::Actor, 5).unwrap();

    // A sealed checkpoint on the hub reaches the spoke as the spoke's own sealed copy.
    let store = CheckpointStore::new(&hub_dir).unwrap();
    let file: Vec<u8> = (0..200_000u32).map(|i| (i * 7 % 251) as u8).collect();
    std::fs::write(store.path(CheckpointKind::Tracker, 1), &file).unwrap();
    let v1 = store.seal(CheckpointKind::Tracker, 1).unwrap();
    let announce = at_hub.checkpoint_publisher().unwrap();
    let copies = at_spoke.checkpoint_subscriber().unwrap();
    let copy = until("the checkpoint copy", || {
        announce.send_copy(v1).unwrap();
        gentrack_transport::latest(&copies).unwrap()
    });
    assert_eq!(
        (copy.version, copy.sha256, copy.bytes),
        (1, v1.sha256, v1.bytes)
    );
    assert!(
        copy.path.as_str().starts_with(spoke_dir.to_str().unwrap()),
        "{}",
        copy.path.as_str()
    );
    assert_eq!(checkpoint::verified_bytes(&copy).unwrap(), file);

    // Up: an actor's heartbeat, the spoke bridge's own, a transition batch and a result.
    let beat_out = at_spoke.heartbeat_publisher().unwrap();
    let beat_in = at_hub.heartbeat_subscriber().unwrap();
    let mut seen = (false, false);
    until("heartbeats at the hub", || {
        beat_out
            .send_copy(Heartbeat {
                protocol: PROTOCOL_VERSION,
                role: Role::Actor.code(),
                id: 5,
                env_steps: 1234,
                ..Default::default()
            })
            .unwrap();
        for h in gentrack_transport::drain(&beat_in).unwrap() {
            seen.0 |= h.node_role() == Some(Role::Actor) && h.id == 5 && h.env_steps == 1234;
            seen.1 |= h.node_role() == Some(Role::Bridge) && h.id == 5;
        }
        (seen.0 && seen.1).then_some(())
    });
    let values: Vec<f32> = (0..1000).map(|i| i as f32 * 0.5 - 3.0).collect();
    let batches_out = at_spoke.transition_publisher(values.len()).unwrap();
    let batches_in = at_hub.transition_subscriber().unwrap();
    let header = BatchHeader {
        protocol: PROTOCOL_VERSION,
        actor: 5,
        policy_version: gentrack_proto::TrackerVersion(1),
        sequence: 1,
        ..Default::default()
    };
    publish_slice(&batches_out, &header, &values).unwrap();
    let (got_header, got) = until("the transition batch at the hub", || {
        batches_in
            .receive()
            .unwrap()
            .map(|s| (*s.user_header(), s.payload().to_vec()))
    });
    assert_eq!((got_header, got), (header, values));
    let result_out = at_spoke.result_publisher().unwrap();
    let result_in = at_hub.result_subscriber().unwrap();
    let result = ExecResult {
        protocol: PROTOCOL_VERSION,
        actor: 5,
        job: 77,
        mpjpe_mm: 41.5,
        case: Label::new("case", "walk").unwrap(),
        ..Default::default()
    };
    result_out.send_copy(result).unwrap();
    let got = until("the result at the hub", || {
        gentrack_transport::latest(&result_in).unwrap()
    });
    assert_eq!(got, result);

    // Down: a job naming a judge the spoke fetches first, and the learner's status.
    std::fs::write(store.path(CheckpointKind::Tracker, 3), b"judge weights").unwrap();
    store.seal(CheckpointKind::Tracker, 3).unwrap();
    let job_out = at_hub.job_publisher(64).unwrap();
    let job_in = at_spoke.job_subscriber().unwrap();
    let job = JobHeader {
        protocol: PROTOCOL_VERSION,
        actor: 5,
        job: 9,
        tracker_version: gentrack_proto::TrackerVersion(3),
        tracker_kind: CheckpointKind::Tracker.code(),
        frames: 1,
        fps: 50.0,
        ..Default::default()
    };
    let reference: Vec<f32> = (0..36).map(|i| i as f32).collect();
    let (got_job, got_reference) = until("the job at the spoke", || {
        publish_slice(&job_out, &job, &reference).unwrap();
        std::thread::sleep(Duration::from_millis(100));
        job_in
            .receive()
            .unwrap()
            .map(|s| (*s.user_header(), s.payload().to_vec()))
    });
    assert_eq!((got_job, got_reference), (job, reference));
    let judge = CheckpointStore::new(&spoke_dir)
        .unwrap()
        .sealed(CheckpointKind::Tracker, 3)
        .expect("the judge was fetched before its job crossed");
    assert_eq!(
        checkpoint::verified_bytes(&judge).unwrap(),
        b"judge weights"
    );
    let status_out = at_hub.learner_publisher().unwrap();
    let status_in = at_spoke.learner_subscriber().unwrap();
    let mut status = LearnerStatus {
        policy_version: gentrack_proto::TrackerVersion(3),
        ..Default::default()
    };
    status.consumed[5] = 11;
    let got = until("the learner status at the spoke", || {
        status_out.send_copy(status).unwrap();
        gentrack_transport::latest(&status_in).unwrap()
    });
    assert_eq!(got.consumed[5], 11);

    // A file damaged after its seal is never copied.
    let damaged = store.path(CheckpointKind::Tracker, 4);
    std::fs::write(&damaged, b"good").unwrap();
    let v4 = store.seal(CheckpointKind::Tracker, 4).unwrap();
    std::fs::write(&damaged, b"evil").unwrap();
    for _ in 0..20 {
        announce.send_copy(v4).unwrap();
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(
        gentrack_transport::drain(&copies)
            .unwrap()
            .iter()
            .all(|c| c.version != 4),
        "a damaged checkpoint was announced at the spoke"
    );
    assert!(
        !CheckpointStore::new(&spoke_dir)
            .unwrap()
            .path(CheckpointKind::Tracker, 4)
            .exists()
    );

    // Newer versions replace older copies; the judge a job named stays.
    let spoke_store = CheckpointStore::new(&spoke_dir).unwrap();
    for v in 5..=9u64 {
        std::fs::write(store.path(CheckpointKind::Tracker, v), vec![v as u8; 1000]).unwrap();
        let sealed = store.seal(CheckpointKind::Tracker, v).unwrap();
        until("a newer copy", || {
            announce.send_copy(sealed).unwrap();
            gentrack_transport::drain(&copies)
                .unwrap()
                .iter()
                .any(|c| c.version == v)
                .then_some(())
        });
    }
    let kept: Vec<u64> = (1..=9)
        .filter(|v| spoke_store.sealed(CheckpointKind::Tracker, *v).is_ok())
        .collect();
    assert_eq!(kept, [3, 7, 8, 9]);

    // The set's shutdown crosses and ends both bridges.
    let events = at_hub.event_publisher().unwrap();
    let events_at_spoke = at_spoke.event_subscriber().unwrap();
    events
        .send_copy(Event {
            protocol: PROTOCOL_VERSION,
            kind: EventKind::Shutdown.code(),
            phase: Phase::Done.code(),
            sequence: 1,
            ..Default::default()
        })
        .unwrap();
    let hub = hub.join().unwrap().unwrap();
    let spoke = spoke.join().unwrap().unwrap();
    assert!(gentrack_transport::shutdown_requested(&events_at_spoke).unwrap());
    assert!(!stop.load(Ordering::Relaxed));
    assert_eq!(spoke.checkpoints_fetched, 7, "{spoke:?}");
    assert_eq!(hub.files_served, 7, "{hub:?}");
    assert_eq!(hub.received["transitions"], 1);
    assert_eq!(spoke.sent["transitions"], 1);
    assert_eq!(hub.refused + spoke.refused, 0);
}
