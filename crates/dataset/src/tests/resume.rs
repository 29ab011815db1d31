//! Tests of resuming and refusing: a run resumed from the middle, a partial file of another config, a truncated or foreign file, the file hash, the real expert on a small data set, a kill mid-run, a second writer.

use super::*;

#[test]
fn resume_from_the_middle_recovers_whole_scenarios() {
    let dir = tempfile::tempdir().unwrap();
    let config = config_in(dir.path(), 8, 4);
    interrupted_run(&config, 6);
    let partial = std::fs::read(config.partial_path()).unwrap();
    // cut off the summary and half of the last chunks: keep about two thirds
    std::fs::write(config.partial_path(), &partial[..partial.len() * 2 / 3]).unwrap();
    let summary = generate_with_planner(&config, false, &fake_plan).unwrap();
    assert!(summary.resumed >= 1, "whole chunks before the cut are kept");
    let records = read_dataset(&config.output_path()).unwrap().records;
    let indices: Vec<u64> = records.iter().map(|r| r.index).collect();
    assert_eq!(indices, (0..8).collect::<Vec<_>>());
}

#[test]
fn partial_with_another_config_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let config = config_in(dir.path(), 6, 4);
    interrupted_run(&config, 4);
    let other = DatasetConfig {
        seed: 5,
        ..config.clone()
    };
    match generate_with_planner(&other, false, &fake_plan) {
        Err(DatasetError::PartialMismatch { path }) => {
            assert_eq!(path, config.partial_path().display().to_string())
        }
        other => panic!("expected PartialMismatch, got {other:?}"),
    }
}

#[test]
fn truncated_final_file_is_recovered_up_to_its_last_whole_message() {
    let dir = tempfile::tempdir().unwrap();
    let config = config_in(dir.path(), 8, 21);
    generate_with_planner(&config, false, &fake_plan).unwrap();
    let bytes = std::fs::read(config.output_path()).unwrap();
    let full = read_dataset(&config.output_path()).unwrap();
    let cut_path = dir.path().join("cut.mcap");
    let mut seen_partial_prefix = false;
    for k in 1..20 {
        let cut = k * bytes.len() / 20;
        std::fs::write(&cut_path, &bytes[..cut]).unwrap();
        let dataset = read_dataset(&cut_path).unwrap();
        assert!(dataset.truncated, "cut {cut}");
        assert!(dataset.records.len() <= full.records.len());
        assert_eq!(dataset.records[..], full.records[..dataset.records.len()]);
        if !dataset.records.is_empty() && dataset.records.len() < full.records.len() {
            seen_partial_prefix = true;
        }
    }
    assert!(seen_partial_prefix);
}

fn write_mcap(path: &Path, schema_name: &str, message: &serde_json::Value) {
    let file = std::fs::File::create(path).unwrap();
    let mut writer = mcap::Writer::new(std::io::BufWriter::new(file)).unwrap();
    let schema = writer.add_schema(schema_name, "jsonschema", b"{}").unwrap();
    let channel = writer
        .add_channel(schema, DEMONSTRATIONS_TOPIC, "json", &BTreeMap::new())
        .unwrap();
    writer
        .write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: channel,
                sequence: 0,
                log_time: 0,
                publish_time: 0,
            },
            message.to_string().as_bytes(),
        )
        .unwrap();
    writer.finish().unwrap();
}

#[test]
fn foreign_newer_missing_and_non_mcap_files_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let foreign = dir.path().join("foreign.mcap");
    write_mcap(
        &foreign,
        "other.Thing",
        &serde_json::json!({"schema_version": 1}),
    );
    match read_dataset(&foreign) {
        Err(e @ DatasetError::ForeignSchema { .. }) => {
            let text = e.to_string();
            assert!(
                text.contains("foreign.mcap") && text.contains("other.Thing"),
                "{text}"
            );
        }
        other => panic!("expected ForeignSchema, got {other:?}"),
    }
    let newer = dir.path().join("newer.mcap");
    write_mcap(
        &newer,
        SCHEMA_NAME,
        &serde_json::json!({"schema_version": SCHEMA_VERSION + 1, "index": 0}),
    );
    match read_dataset(&newer) {
        Err(e @ DatasetError::NewerSchema { .. }) => {
            assert!(e.to_string().contains("newer.mcap"), "{e}")
        }
        other => panic!("expected NewerSchema, got {other:?}"),
    }
    let missing = dir.path().join("missing.mcap");
    match read_dataset(&missing) {
        Err(e @ DatasetError::Io { .. }) => assert!(e.to_string().contains("missing.mcap")),
        other => panic!("expected Io, got {other:?}"),
    }
    let text = dir.path().join("text.mcap");
    std::fs::write(&text, "this is not an MCAP file at all").unwrap();
    match read_dataset(&text) {
        Err(e @ DatasetError::NotMcap { .. }) => assert!(e.to_string().contains("text.mcap")),
        other => panic!("expected NotMcap, got {other:?}"),
    }
    // an MCAP without data-set content
    let empty = dir.path().join("empty.mcap");
    {
        let file = std::fs::File::create(&empty).unwrap();
        let mut writer = mcap::Writer::new(std::io::BufWriter::new(file)).unwrap();
        writer.finish().unwrap();
    }
    assert!(matches!(
        read_dataset(&empty),
        Err(DatasetError::NotADataset { .. })
    ));
}

#[test]
fn file_hash_is_sha256_hex() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("abc.txt");
    std::fs::write(&path, "abc").unwrap();
    assert_eq!(
        file_hash(&path).unwrap(),
        "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
    );
    assert!(matches!(
        file_hash(&dir.path().join("nope")),
        Err(DatasetError::Io { .. })
    ));
}

#[test]
fn real_expert_small_dataset() {
    let dir = tempfile::tempdir().unwrap();
    let config = config_in(dir.path(), 3, 1);
    let summary = generate(&config, false).unwrap();
    eprintln!("{summary:?}");
    let dataset = read_dataset(&config.output_path()).unwrap();
    assert_eq!(dataset.records.len(), 3);
    for record in &dataset.records {
        for demo in &record.demonstrations {
            assert!(!demo.collision && !demo.dynamic_violation);
        }
    }
}

/// Environment variable telling [`child_generates_slowly`] where to write (only set by
/// [`sigkill_mid_run_then_resume`]).
const CHILD_DIR_VAR: &str = "CGD_DATASET_TEST_CHILD_DIR";

fn slow_plan(scenario: &Scenario) -> Result<ExpertOutcome, ExpertError> {
    std::thread::sleep(std::time::Duration::from_millis(15));
    fake_plan(scenario)
}

/// The child half of [`sigkill_mid_run_then_resume`]: it only generates when that test
/// starts it (with [`CHILD_DIR_VAR`] set); in an ordinary run it returns at once.
#[test]
fn child_generates_slowly() {
    if let Ok(dir) = std::env::var(CHILD_DIR_VAR) {
        let config = config_in(Path::new(&dir), 60, 13);
        generate_with_planner(&config, false, &slow_plan).unwrap();
    }
}

/// SIGKILLs the generating child at random points (a fresh seed each run, printed on
/// failure), up to three times, each kill resumed by the next child, then finishes in this
/// process: the result equals an uninterrupted run byte for byte. The lock a killed child held
/// is released by the OS, and its stale lock file does not stop the next run.
#[test]
fn sigkill_mid_run_then_resume() {
    let reference_dir = tempfile::tempdir().unwrap();
    let reference = config_in(reference_dir.path(), 60, 13);
    generate_with_planner(&reference, false, &fake_plan).unwrap();
    let reference_bytes = std::fs::read(reference.output_path()).unwrap();

    let dir = tempfile::tempdir().unwrap();
    let config = config_in(dir.path(), 60, 13);
    let seed = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.subsec_nanos() as u64)
        .unwrap_or(1);
    let mut state = seed;
    let mut next = || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        state >> 33
    };
    let mut kills = 0;
    for _ in 0..3 {
        let mut child = std::process::Command::new(std::env::current_exe().unwrap())
            .args([
                "--exact",
                "tests::child_generates_slowly",
                "--test-threads=1",
            ])
            .env(CHILD_DIR_VAR, dir.path())
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap();
        // a random point: the partial's size passing a random threshold, or a random delay
        let threshold = next() % 60_000;
        let delay = std::time::Duration::from_millis(next() % 300);
        let started = std::time::Instant::now();
        while started.elapsed() < delay
            || std::fs::metadata(config.partial_path())
                .map(|m| m.len() < threshold)
                .unwrap_or(true)
        {
            if config.output_path().exists() || started.elapsed().as_secs() > 30 {
                break;
            }
            std::thread::sleep(std::time::Duration::from_millis(2));
        }
        child.kill().unwrap();
        child.wait().unwrap();
        if config.output_path().exists() {
            break;
        }
        kills += 1;
    }
    let summary = generate_with_planner(&config, false, &fake_plan).unwrap();
    assert!(
        summary.already_complete || summary.resumed < 60,
        "seed {seed}: {summary:?}"
    );
    assert!(
        std::fs::read(config.output_path()).unwrap() == reference_bytes,
        "seed {seed}, {kills} kills: the resumed data set differs from an uninterrupted one"
    );
    assert!(!cgd_io::lock_path_for_file(&config.output_path()).exists());
}

/// A second writer on the same output is refused at once, naming the holder's pid.
#[test]
fn a_second_writer_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let config = config_in(dir.path(), 3, 1);
    let held = cgd_io::OutputLock::for_file(&config.output_path()).unwrap();
    let e = generate_with_planner(&config, false, &fake_plan)
        .unwrap_err()
        .to_string();
    assert!(e.contains(&format!("pid {}", std::process::id())), "{e}");
    assert!(!config.partial_path().exists());
    drop(held);
    generate_with_planner(&config, false, &fake_plan).unwrap();
}

/// A truncated output (its writer was killed after the rename, or it was cut) is named as
/// truncated, not as made with another config.
#[test]
fn a_truncated_output_is_named_as_truncated() {
    let dir = tempfile::tempdir().unwrap();
    let config = config_in(dir.path(), 6, 2);
    generate_with_planner(&config, false, &fake_plan).unwrap();
    let bytes = std::fs::read(config.output_path()).unwrap();
    std::fs::write(config.output_path(), &bytes[..bytes.len() / 2]).unwrap();
    let e = generate_with_planner(&config, false, &fake_plan)
        .unwrap_err()
        .to_string();
    assert!(e.contains("truncated"), "{e}");
    assert!(!e.contains("different config"), "{e}");
}

#[test]
fn a_flight_data_set_labels_the_lines_of_its_queries_file_spread_and_tied_to_its_bytes() {
    let dir = tempfile::tempdir().unwrap();
    let queries = dir.path().join("queries.jsonl");
    let scenarios: Vec<Scenario> = (0..9)
        .map(|i| {
            cgd_scenario::DistributionConfig::default()
                .sample(Distribution::Id, 100 + i)
                .unwrap()
        })
        .collect();
    let mut text = String::new();
    for s in &scenarios {
        text.push_str(
            &serde_json::to_string(&cgd_scenario::file::ScenarioJson::from_scenario(s)).unwrap(),
        );
        text.push('\n');
    }
    std::fs::write(&queries, &text).unwrap();
    let config = DatasetConfig {
        distribution: Distribution::Flight,
        queries: Some(queries.clone()),
        ..config_in(dir.path(), 3, 0)
    };
    generate_with_planner(&config, false, &fake_plan).unwrap();
    let data = read_dataset(&config.output_path()).unwrap();
    assert_eq!(data.records.len(), 3);
    // lines 0, 3 and 6 of 9
    for (record, line) in data.records.iter().zip([0usize, 3, 6]) {
        assert_eq!(record.seed, line as u64);
        assert_eq!(record.distribution, Distribution::Flight);
        assert_eq!(
            record.observation,
            cgd_scenario::observation(&scenarios[line]).to_vec()
        );
    }
    // done: recognised as complete; the same config over other bytes is not that data set
    assert!(
        generate_with_planner(&config, false, &fake_plan)
            .unwrap()
            .already_complete
    );
    std::fs::write(&queries, text.replace("\n", "\n\n")).unwrap();
    let e = generate_with_planner(&config, false, &fake_plan)
        .unwrap_err()
        .to_string();
    assert!(e.contains("different config"), "{e}");
    // more scenarios than lines, a bad line, and the wrong pairings are refused by field
    let too_many = DatasetConfig {
        scenarios: 10,
        output: Some(dir.path().join("b.mcap")),
        ..config.clone()
    };
    let e = generate_with_planner(&too_many, false, &fake_plan)
        .unwrap_err()
        .to_string();
    assert!(e.contains("scenarios") && e.contains("holds 9"), "{e}");
    std::fs::write(&queries, "{\"start\": 3}\n").unwrap();
    let e = generate_with_planner(&too_many, false, &fake_plan)
        .unwrap_err()
        .to_string();
    assert!(e.contains("queries.jsonl:1"), "{e}");
    let e = DatasetConfig::parse("distribution = \"flight\"\n", "d.toml")
        .unwrap_err()
        .to_string();
    assert!(e.contains("d.toml") && e.contains("queries"), "{e}");
    let e = DatasetConfig::parse("queries = \"q.jsonl\"\n", "d.toml")
        .unwrap_err()
        .to_string();
    assert!(e.contains("queries") && e.contains("`id`"), "{e}");
}
