use super::*;
use gentrack_proto::{CheckpointKind, Label};

fn set(tag: &str) -> SetName {
    SetName::new(&format!("t-{tag}-{}", std::process::id())).unwrap()
}

#[test]
fn a_service_of_another_protocol_is_refused_naming_it() {
    let set = set("proto");
    let node = NodeBuilder::new().create::<Ipc>().unwrap();
    let name: ServiceName = set
        .service(Service::Heartbeats)
        .as_str()
        .try_into()
        .unwrap();
    let key: AttributeKey = PROTOCOL_ATTRIBUTE.try_into().unwrap();
    let stale: AttributeValue = "0".try_into().unwrap();
    let _stale = node
        .service_builder(&name)
        .publish_subscribe::<Heartbeat>()
        .max_publishers(MAX_NODES)
        .max_subscribers(MAX_NODES)
        .max_nodes(MAX_NODES)
        .subscriber_max_buffer_size(256)
        .subscriber_max_borrowed_samples(4)
        .history_size(0)
        .create_with_attributes(&AttributeSpecifier::new().define(&key, &stale).unwrap())
        .unwrap();
    let ports = Ports::new(&set, Role::Monitor, 1).unwrap();
    let err = ports.heartbeat_subscriber().unwrap_err().to_string();
    assert!(
        err.contains(&set.service(Service::Heartbeats)) && err.contains("protocol"),
        "{err}"
    );
    // Services of this build open, in any order, from two nodes of one process.
    let other = Ports::new(&set, Role::Actor, 2).unwrap();
    let publisher = other.event_publisher().unwrap();
    let subscriber = ports.event_subscriber().unwrap();
    publisher
        .send_copy(Event {
            sequence: 3,
            ..Default::default()
        })
        .unwrap();
    publisher
        .send_copy(Event {
            sequence: 4,
            ..Default::default()
        })
        .unwrap();
    assert_eq!(latest(&subscriber).unwrap().unwrap().sequence, 4);
    assert!(latest(&subscriber).unwrap().is_none());
}

#[test]
fn checkpoints_are_sealed_verified_and_a_damaged_one_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let store = CheckpointStore::new(dir.path()).unwrap();
    assert!(store.latest(CheckpointKind::Tracker).unwrap().is_none());
    for v in [1u64, 2] {
        gentrack_atomic::write_bytes(&store.path(CheckpointKind::Tracker, v), &[v as u8; 100])
            .unwrap();
    }
    let a1 = store.seal(CheckpointKind::Tracker, 1).unwrap();
    let a2 = store.seal(CheckpointKind::Tracker, 2).unwrap();
    assert_eq!(checkpoint::verified_bytes(&a2).unwrap(), vec![2u8; 100]);
    // Read once: the same announcement as the seal's, and the bytes it vouches for.
    let (again, bytes) = store.sealed_bytes(CheckpointKind::Tracker, 2).unwrap();
    assert_eq!((again, bytes), (a2, vec![2u8; 100]));
    assert_eq!(
        store
            .latest(CheckpointKind::Tracker)
            .unwrap()
            .unwrap()
            .version,
        2
    );
    // Version 3 written but never sealed (the learner died between the two): not a candidate.
    gentrack_atomic::write_bytes(&store.path(CheckpointKind::Tracker, 3), b"half").unwrap();
    assert_eq!(
        store
            .latest(CheckpointKind::Tracker)
            .unwrap()
            .unwrap()
            .version,
        2
    );
    // One flipped byte: refused on load, and skipped when resuming.
    let mut bytes = std::fs::read(store.path(CheckpointKind::Tracker, 2)).unwrap();
    bytes[50] ^= 1;
    std::fs::write(store.path(CheckpointKind::Tracker, 2), &bytes).unwrap();
    let err = checkpoint::verified_bytes(&a2).unwrap_err().to_string();
    assert!(
        err.contains("tracker-v000002") && err.contains("SHA-256") && err.contains("refusing"),
        "{err}"
    );
    let err = store
        .sealed_bytes(CheckpointKind::Tracker, 2)
        .unwrap_err()
        .to_string();
    assert!(err.contains("its seal says"), "{err}");
    assert_eq!(
        store
            .latest(CheckpointKind::Tracker)
            .unwrap()
            .unwrap()
            .version,
        1
    );
    // A truncated one names its size.
    std::fs::write(store.path(CheckpointKind::Tracker, 1), [1u8; 10]).unwrap();
    let err = checkpoint::verified_bytes(&a1).unwrap_err().to_string();
    assert!(err.contains("10 bytes"), "{err}");
    assert!(store.latest(CheckpointKind::Generator).unwrap().is_none());
}

#[test]
fn this_process_nodes_are_listed_alive_under_their_roles() {
    let set = set("live");
    let _a = Ports::new(&set, Role::Actor, 3).unwrap();
    let _c = Ports::new(&set, Role::Coordinator, 0).unwrap();
    let mut found = liveness::nodes(&set).unwrap();
    found.sort_by_key(|n| n.id);
    assert_eq!(
        found,
        [
            liveness::NodeEntry {
                role: Role::Coordinator,
                id: 0,
                alive: true
            },
            liveness::NodeEntry {
                role: Role::Actor,
                id: 3,
                alive: true
            },
        ]
    );
    assert!(liveness::clean_dead(&set).unwrap().is_empty());
    let label = Label::new("x", "ok").unwrap();
    assert_eq!(label.as_str(), "ok");
}
