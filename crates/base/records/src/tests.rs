use super::*;

fn round() -> RoundRecord {
    RoundRecord {
        round: 2,
        judge_tracker_version: 7,
        judge_kind: Some("tracker".into()),
        phase_s: [("sampling".to_owned(), 0.5), ("execution".to_owned(), 2.0)].into(),
        actor_busy_phase: [("execution".to_owned(), 0.9)].into(),
        actor_busy: 0.4,
        candidates_executed: Some(12),
        tracker_evaluation: Some(EvaluationRecord {
            round: 2,
            split: "val".into(),
            sr_percent: 50.0,
            by_actor: [("case-1".to_owned(), 1)].into(),
            ..Default::default()
        }),
        export_tracker_version: 9,
        wall_s: 3.0,
        ..Default::default()
    }
}

#[test]
fn records_survive_writing_and_reading() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join(ROUNDS);
    let rounds = vec![round(), RoundRecord::default()];
    write_lines(&path, &rounds).unwrap();
    assert_eq!(read_lines::<RoundRecord>(&path).unwrap(), rounds);
    // Absent optionals stay absent on disk, as the schedule wrote them before they had types.
    let text = std::fs::read_to_string(&path).unwrap();
    assert!(!text.lines().nth(1).unwrap().contains("tracker_evaluation"));
    let summary = RunSummary {
        rounds,
        stopped_by: Some(StopReason::GeneratorLearnerExit),
        ..Default::default()
    };
    let path = dir.path().join(SUMMARY);
    write_json(&path, &summary).unwrap();
    assert_eq!(read_json::<RunSummary>(&path).unwrap(), summary);
    // Stop reasons are written as their names.
    let text = std::fs::read_to_string(&path).unwrap();
    assert!(
        text.contains(r#""stopped_by": "generator-learner exit""#),
        "{text}"
    );
    for reason in [StopReason::EveryActorDown, StopReason::Budget] {
        let written = serde_json::to_value(reason).unwrap();
        assert_eq!(written, reason.name());
    }
}

#[test]
fn a_missing_field_is_named_with_file_and_line() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join(ROUNDS);
    let mut second = serde_json::to_value(round()).unwrap();
    second
        .as_object_mut()
        .unwrap()
        .remove("export_tracker_version");
    let text = format!("{}\n\n{second}\n", serde_json::to_string(&round()).unwrap());
    std::fs::write(&path, text).unwrap();
    let e = read_lines::<RoundRecord>(&path).unwrap_err().to_string();
    assert!(e.contains(ROUNDS), "{e}");
    assert!(e.contains("line 3"), "{e}");
    assert!(e.contains("missing field `export_tracker_version`"), "{e}");
}

#[test]
fn an_unknown_or_mistyped_field_is_an_error_naming_it() {
    let mut v = serde_json::to_value(round()).unwrap();
    v["tracker_evaluation"]["sr_pct"] = serde_json::json!(1.0);
    let e = parse::<RoundRecord>(&v.to_string()).unwrap_err();
    assert_eq!(e, "unknown field `tracker_evaluation.sr_pct`");
    let mut v = serde_json::to_value(round()).unwrap();
    v["tracker_evaluation"]["cases"] = serde_json::json!("three");
    let e = parse::<RoundRecord>(&v.to_string()).unwrap_err();
    assert!(e.starts_with("field `tracker_evaluation.cases`"), "{e}");
    // Through the flattened PPO statistics too.
    let mut v = serde_json::to_value(TrackerIteration::default()).unwrap();
    v["mean_step_rewrd"] = serde_json::json!(0.1);
    let e = parse::<TrackerIteration>(&v.to_string()).unwrap_err();
    assert_eq!(e, "unknown field `mean_step_rewrd`");
    let mut v = serde_json::to_value(TrackerIteration::default()).unwrap();
    v.as_object_mut().unwrap().remove("value_loss");
    assert!(parse::<TrackerIteration>(&v.to_string()).is_err());
    // An absent optional may be written as null.
    let mut v = serde_json::to_value(round()).unwrap();
    v["tracker_env_steps"] = serde_json::Value::Null;
    assert_eq!(parse::<RoundRecord>(&v.to_string()).unwrap(), round());
}

#[test]
fn the_shipped_tracker_metrics_read_as_iterations() {
    // T_0's record predates the warm-up and CPU-time fields: they read as absent.
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../../assets/tracker/t0.safetensors.metrics.jsonl");
    let its: Vec<TrackerIteration> = read_lines(&path).unwrap();
    assert!(its.len() > 10);
    for (k, it) in its.iter().enumerate() {
        assert_eq!(it.iteration, k + 1);
        assert!(it.ppo.env_steps > 0 && it.total_env_steps >= it.ppo.env_steps);
        assert!(it.ppo.terms.contains_key("body_pos"));
    }
    assert!(
        its.windows(2)
            .all(|w| w[1].total_env_steps > w[0].total_env_steps)
    );
}

#[test]
fn the_shipped_loss_logs_read_with_their_rates_and_write_back_the_same() {
    let assets = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../assets/generator");
    for (file, pairs) in [
        ("tmr.safetensors.metrics.jsonl", true),
        ("g0.safetensors.metrics.jsonl", false),
    ] {
        let path = assets.join(file);
        let log: Vec<LossRecord> = read_lines(&path).unwrap();
        assert!(log.len() > 3, "{file}");
        assert!(log.windows(2).all(|w| w[1].step > w[0].step), "{file}");
        for r in &log {
            assert!(r.loss.is_finite());
            assert_eq!(matches!(r.rate, TrainRate::PairsPerS(_)), pairs, "{file}");
        }
        let dir = tempfile::tempdir().unwrap();
        let copy = dir.path().join(file);
        write_lines(&copy, &log).unwrap();
        let reread: Vec<serde_json::Value> = std::fs::read_to_string(&copy)
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        let shipped: Vec<serde_json::Value> = std::fs::read_to_string(&path)
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!(reread, shipped, "{file}");
    }
    // A record of neither rate, or of a loss that is no number, names its line.
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.metrics.jsonl");
    std::fs::write(
        &bad,
        "{\"step\":1,\"loss\":0.5,\"pairs_per_s\":2.0}\n{\"step\":2,\"loss\":0.4}\n",
    )
    .unwrap();
    let err = read_lines::<LossRecord>(&bad).unwrap_err().to_string();
    assert!(
        err.contains("bad.metrics.jsonl") && err.contains("line 2"),
        "{err}"
    );
}
