use super::*;

#[test]
fn set_names_are_checked_and_node_names_read_back() {
    for bad in ["", "Run", "a/b", "a b", &"x".repeat(33)] {
        assert!(SetName::new(bad).is_err(), "{bad:?}");
    }
    let set = SetName::new("t-1").unwrap();
    let node = set.node(Role::TrackerLearner, 0);
    assert_eq!(node, "gentrack/t-1/tracker-learner-0");
    assert_eq!(set.parse_node(&node), Some((Role::TrackerLearner, 0)));
    assert_eq!(
        set.parse_node(&set.node(Role::Actor, 12)),
        Some((Role::Actor, 12))
    );
    // Another set's node, or a name of no role, is not ours.
    let other = SetName::new("t-2").unwrap();
    assert_eq!(other.parse_node(&node), None);
    assert_eq!(set.parse_node("gentrack/t-1/painter-3"), None);
    let names: std::collections::HashSet<_> =
        Service::ALL.iter().map(|s| set.service(*s)).collect();
    assert_eq!(names.len(), Service::ALL.len());
    for role in Role::ALL {
        assert_eq!(Role::from_code(role as u32), Some(role));
        assert_eq!(Role::from_name(role.name()), Some(role));
    }
    assert_eq!(Role::from_code(0), None);
    for kind in CheckpointKind::ALL {
        assert_eq!(CheckpointKind::from_code(kind as u32), Some(kind));
    }
    let names: std::collections::HashSet<_> =
        CheckpointKind::ALL.iter().map(|k| k.name()).collect();
    assert_eq!(names.len(), CheckpointKind::ALL.len());
}

#[test]
fn labels_hold_their_text_and_refuse_longer() {
    let l = Label::new("case", "walk").unwrap();
    assert_eq!(l.as_str(), "walk");
    let long = "w".repeat(MAX_LABEL + 1);
    let err = Label::new("case", &long).unwrap_err().to_string();
    assert!(
        err.contains("case") && err.contains(&long) && err.contains(&MAX_LABEL.to_string()),
        "{err}"
    );
    assert_eq!(
        Label::new("case", &long[1..]).unwrap().as_str().len(),
        MAX_LABEL
    );
    assert_eq!(Label::default().as_str(), "");
}

#[test]
fn the_transition_layout_counts_every_array() {
    let l = TransitionLayout {
        robots: 3,
        steps: 2,
        actor_obs: 5,
        critic_obs: 7,
        actions: 2,
    };
    let per_row: usize = l.widths().iter().sum();
    assert_eq!(l.len(), l.rows() * per_row + l.actions);
    let header = BatchHeader {
        robots: 3,
        steps: 2,
        actor_obs: 5,
        critic_obs: 7,
        actions: 2,
        ..Default::default()
    };
    assert_eq!(TransitionLayout::of(&header), l);
}

#[test]
fn link_endpoints_are_checked() {
    for ok in ["tcp/10.0.0.1:7447", "tcp/hub.local:1", "tcp/[::1]:7447"] {
        assert!(check_endpoint(ok).is_ok(), "{ok}");
    }
    for bad in [
        "10.0.0.1:7447",
        "udp/10.0.0.1:7447",
        "tcp/:7447",
        "tcp/host",
        "tcp/host:99999",
    ] {
        let err = check_endpoint(bad).unwrap_err().to_string();
        assert!(
            err.contains(bad) && err.contains("tcp/<host>:<port>"),
            "{err}"
        );
    }
}

#[test]
fn code_fields_read_back_as_their_types_and_unknown_codes_as_none() {
    for kind in EventKind::ALL {
        let e = Event {
            kind: kind.code(),
            ..Event::default()
        };
        assert_eq!(e.event_kind(), Some(kind));
    }
    for phase in Phase::ALL {
        let e = Event {
            phase: phase.code(),
            ..Event::default()
        };
        assert_eq!(e.round_phase(), Some(phase));
    }
    for role in Role::ALL {
        let h = Heartbeat {
            role: role.code(),
            ..Heartbeat::default()
        };
        assert_eq!(h.node_role(), Some(role));
    }
    for kind in CheckpointKind::ALL {
        let c = Checkpoint {
            kind: kind.code(),
            ..Checkpoint::default()
        };
        assert_eq!(c.checkpoint_kind(), Some(kind));
    }
    // A zeroed (or corrupt) message names nothing.
    assert_eq!(Event::default().event_kind(), None);
    assert_eq!(Event::default().round_phase(), None);
    assert_eq!(Heartbeat::default().node_role(), None);
    assert_eq!(Checkpoint::default().checkpoint_kind(), None);
    // "Never fell" is not a frame.
    for fell in [None, Some(0), Some(117)] {
        let r = ExecResult {
            first_fall_frame: ExecResult::fall_code(fell),
            ..ExecResult::default()
        };
        assert_eq!(r.fell_at(), fell);
    }
    assert_eq!(ExecResult::fall_code(None), NEVER_FELL);
    // The typed fields keep the wire layout: one u32 each, one u64 and one u32 for the counters.
    assert_eq!(std::mem::size_of::<RoleCode>(), 4);
    assert_eq!(std::mem::size_of::<KindCode>(), 4);
    assert_eq!(std::mem::size_of::<TrackerVersion>(), 8);
    assert_eq!(std::mem::size_of::<Round>(), 4);
    for role in Role::ALL {
        assert_eq!(RoleCode::from(role).raw(), role as u32);
    }
    // A code no enum names, as a corrupt or newer message would carry it, reads as unknown.
    let mut bytes = bytemuck::bytes_of(&Heartbeat::default()).to_vec();
    let at = std::mem::offset_of!(Heartbeat, role);
    bytes[at..at + 4].copy_from_slice(&99u32.to_ne_bytes());
    let odd: Heartbeat = bytemuck::pod_read_unaligned(&bytes);
    assert_eq!((odd.role.raw(), odd.node_role()), (99, None));
    assert_eq!(TrackerVersion(4).next(), TrackerVersion(5));
}
