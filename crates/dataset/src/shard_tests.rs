//! Tests of sharded generation with the fast fake planner of `tests.rs`: N shards hold exactly
//! the messages of one unsharded run, each shard resumes on its own, and one shard is never
//! taken for another or for the whole data set.

use std::path::Path;

use cgd_scenario::Distribution;
use proptest::prelude::*;

use crate::tests::{config_in, fake_plan};
use crate::*;

/// Every message of a data-set file: (topic, log time, bytes), in file order.
fn messages(path: &Path) -> Vec<(String, u64, Vec<u8>)> {
    let bytes = std::fs::read(path).unwrap();
    mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| {
            let m = m.unwrap();
            (m.channel.topic.clone(), m.log_time, m.data.into_owned())
        })
        .collect()
}

fn sharded(config: &DatasetConfig, index: u32, count: u32) -> DatasetConfig {
    DatasetConfig {
        shard: Some(Shard::new(index, count).unwrap()),
        ..config.clone()
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(12))]
    /// For any n and any N ≤ n, the N shards' messages, one shard after the other, are the
    /// unsharded run's messages byte for byte (both topics), and their records are equal.
    #[test]
    fn shards_together_are_the_unsharded_run(n in 1usize..14, count in 1u32..14, seed in 0u64..50) {
        let count = count.min(n as u32);
        let dir = tempfile::tempdir().unwrap();
        let whole = config_in(dir.path(), n, seed);
        generate_with_planner(&whole, false, &fake_plan).unwrap();
        let mut joined = Vec::new();
        let mut records = Vec::new();
        for k in 0..count {
            let shard = sharded(&whole, k, count);
            let summary = generate_with_planner(&shard, false, &fake_plan).unwrap();
            prop_assert_eq!(summary.output.clone(), shard.output_path());
            let range = shard.scenario_range();
            prop_assert_eq!(summary.scenarios as u64, range.end - range.start);
            joined.extend(messages(&shard.output_path()));
            let data = read_dataset(&shard.output_path()).unwrap();
            let metadata = data.metadata.clone().unwrap();
            prop_assert_eq!(metadata.scenarios, summary.scenarios);
            prop_assert_eq!(metadata.config().unwrap().shard, shard.shard);
            prop_assert_eq!(data.part().unwrap().shard, shard.shard);
            records.extend(data.records);
        }
        prop_assert!(joined == messages(&whole.output_path()), "messages differ");
        prop_assert_eq!(records, read_dataset(&whole.output_path()).unwrap().records);
    }
}

#[test]
fn a_shard_resumes_on_its_own_and_is_never_taken_for_another() {
    let dir = tempfile::tempdir().unwrap();
    let whole = config_in(dir.path(), 9, 3);
    let shard = sharded(&whole, 1, 2); // scenarios 4..9
    let reference = dir.path().join("reference.mcap");
    generate_with_planner(&shard, false, &fake_plan).unwrap();
    std::fs::rename(shard.output_path(), &reference).unwrap();

    // killed after two of its five scenarios: fail at index 6, on one worker
    let fail_goal_x = whole
        .scenario
        .sample(Distribution::Id, scenario_seed(3, 6))
        .unwrap()
        .goal
        .x;
    let failing = |s: &cgd_scenario::Scenario| {
        if s.goal.x == fail_goal_x {
            Err(cgd_expert::ExpertError::Config {
                field: "test".into(),
                reason: "simulated crash".into(),
            })
        } else {
            fake_plan(s)
        }
    };
    let one_worker = DatasetConfig {
        threads: Some(1),
        ..shard.clone()
    };
    generate_with_planner(&one_worker, false, &failing).unwrap_err();
    assert!(shard.partial_path().exists());
    // another shard, or the whole data set, does not touch this shard's partial file
    let other = sharded(&whole, 0, 2);
    generate_with_planner(&other, false, &fake_plan).unwrap();
    assert!(shard.partial_path().exists());
    // the same shard number of another N at the same partial path is refused
    let moved = DatasetConfig {
        shard: Some(Shard::new(1, 3).unwrap()),
        ..whole.clone()
    };
    std::fs::copy(shard.partial_path(), moved.partial_path()).unwrap();
    let e = generate_with_planner(&moved, false, &fake_plan).unwrap_err();
    assert!(matches!(e, DatasetError::PartialMismatch { .. }), "{e}");

    let summary = generate_with_planner(&shard, false, &fake_plan).unwrap();
    assert_eq!(summary.resumed, 2);
    assert_eq!(summary.scenarios, 5);
    assert!(std::fs::read(shard.output_path()).unwrap() == std::fs::read(&reference).unwrap());
    let indices: Vec<u64> = read_dataset(&shard.output_path())
        .unwrap()
        .records
        .iter()
        .map(|r| r.index)
        .collect();
    assert_eq!(indices, (4..9).collect::<Vec<_>>());
    assert!(
        generate_with_planner(&shard, false, &fake_plan)
            .unwrap()
            .already_complete
    );

    // a finished shard copied over another shard's name is refused, not taken as done
    std::fs::copy(shard.output_path(), moved.output_path()).unwrap();
    std::fs::remove_file(moved.partial_path()).unwrap();
    let e = generate_with_planner(&moved, false, &fake_plan).unwrap_err();
    assert!(e.to_string().contains("different config"), "{e}");
}

#[test]
fn flight_shards_read_the_lines_the_whole_run_reads() {
    let dir = tempfile::tempdir().unwrap();
    let queries = dir.path().join("queries.jsonl");
    let mut text = String::new();
    for i in 0..11 {
        let s = cgd_scenario::DistributionConfig::default()
            .sample(Distribution::Id, 200 + i)
            .unwrap();
        text.push_str(
            &serde_json::to_string(&cgd_scenario::file::ScenarioJson::from_scenario(&s)).unwrap(),
        );
        text.push('\n');
    }
    std::fs::write(&queries, &text).unwrap();
    let whole = DatasetConfig {
        distribution: Distribution::Flight,
        queries: Some(queries),
        ..config_in(dir.path(), 5, 0)
    };
    generate_with_planner(&whole, false, &fake_plan).unwrap();
    let mut joined = Vec::new();
    for k in 0..3 {
        let shard = sharded(&whole, k, 3);
        generate_with_planner(&shard, false, &fake_plan).unwrap();
        joined.extend(messages(&shard.output_path()));
        let part = read_dataset(&shard.output_path()).unwrap().part().unwrap();
        let whole_part = read_dataset(&whole.output_path()).unwrap().part().unwrap();
        // the queries file's hash is part of both identities
        assert!(part.set_identity.contains("# queries sha256"));
        assert_eq!(part.set_identity, whole_part.set_identity);
    }
    assert!(joined == messages(&whole.output_path()));
}
