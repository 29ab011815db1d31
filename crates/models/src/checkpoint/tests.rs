//! Tests of the checkpoint folder module: metadata parsing under mutation, the training
//! record beside the inference view, and the weight hashes (shipped, changed, missing).

use super::*;

proptest::proptest! {
    #![proptest_config(proptest::test_runner::Config::with_cases(128))]
    /// Random mutations of a shipped checkpoint.json never panic: each is accepted or
    /// refused naming the file.
    #[test]
    fn mutated_checkpoint_metadata_is_accepted_or_refused(
        operations in proptest::collection::vec((proptest::prelude::any::<usize>(), 0u8..6, proptest::prelude::any::<u8>()), 1..6),
    ) {
        let text = include_str!("../../../../checkpoints/ddpm/checkpoint.json");
        let mutated = cgd_io::mutate(text, &operations);
        if let Err(e) = parse_checkpoint_meta(&mutated, Path::new("m/checkpoint.json")) {
            let e = e.to_string();
            proptest::prop_assert!(e.contains("m/checkpoint.json"), "{}", e);
        }
    }
}

#[test]
fn inference_ignores_the_training_record_but_not_its_own_fields() {
    let text = include_str!("../../../../checkpoints/ddpm/checkpoint.json");
    let json = Path::new("m/checkpoint.json");
    let mut value: serde_json::Value = serde_json::from_str(text).unwrap();
    // a training field renamed by a later cgd, and one removed: still loads
    value["train_config"]["renamed_in_a_later_version"] = serde_json::json!(1);
    value.as_object_mut().unwrap().remove("losses");
    value["some_new_training_counter"] = serde_json::json!(7);
    let meta = parse_checkpoint_meta(&value.to_string(), json).unwrap();
    assert_eq!(meta.student_kind, StudentKind::Ddpm);
    // the trainer's record is read back through the same module
    let dir = tempfile::tempdir().unwrap();
    #[derive(Serialize, Deserialize, PartialEq, Debug)]
    struct Record {
        global_step: u64,
    }
    write_checkpoint_json(dir.path(), &meta, &Record { global_step: 12 }).unwrap();
    let (back, record): (CheckpointMeta, Record) = read_checkpoint_record(dir.path()).unwrap();
    assert_eq!(record, Record { global_step: 12 });
    assert_eq!(back.files, meta.files);
    // what inference needs is still checked, naming the field
    value["unet"]["down_dims"] = serde_json::json!("wide");
    let e = parse_checkpoint_meta(&value.to_string(), json)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("m/checkpoint.json") && e.contains("unet.down_dims"),
        "{e}"
    );
}

#[test]
fn shipped_checkpoints_record_their_weight_hashes_and_match_them() {
    for dir in ["ddpm", "mlp", "ddpm-flight", "mlp-flight"] {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../checkpoints")
            .join(dir);
        let meta = read_checkpoint_meta(&dir).unwrap();
        assert_eq!(meta.files.sha256.len(), 3);
        for name in [
            &meta.files.model_weights,
            &meta.files.inference_weights,
            &meta.files.optimizer_state,
        ] {
            meta.files.verify(&dir, name).unwrap();
        }
    }
}

#[test]
fn a_changed_weight_file_is_refused_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("w.bpk"), b"weights").unwrap();
    let mut files = CheckpointFiles::new("w.bpk".into(), "w.bpk".into(), "w.bpk".into());
    files.record_hashes(dir.path()).unwrap();
    files.verify(dir.path(), "w.bpk").unwrap();
    std::fs::write(dir.path().join("w.bpk"), b"weighty").unwrap();
    let e = files.verify(dir.path(), "w.bpk").unwrap_err().to_string();
    assert!(e.contains("w.bpk") && e.contains("corrupted"), "{e}");
    // no recorded hash: no check (only a version-1 checkpoint gets this far)
    let bare = CheckpointFiles::new("w.bpk".into(), "w.bpk".into(), "w.bpk".into());
    bare.verify(dir.path(), "w.bpk").unwrap();
    assert_eq!(bare.unhashed_files(), ["w.bpk"]);
    assert!(files.unhashed_files().is_empty());
}

/// Every weight file a version-2 checkpoint names has its hash, or it is refused naming the
/// file; a version-1 one loads (its unhashed files are listed for the warning). The shipped
/// checkpoints, version 1 with every hash, name none.
#[test]
fn a_named_weight_file_without_a_hash_is_refused_unless_the_checkpoint_is_older() {
    let text = include_str!("../../../../checkpoints/mlp/checkpoint.json");
    let json = Path::new("m/checkpoint.json");
    let shipped = parse_checkpoint_meta(text, json).unwrap();
    assert!(shipped.files.unhashed_files().is_empty());
    let mut value: serde_json::Value = serde_json::from_str(text).unwrap();
    let inference = shipped.files.inference_weights.clone();
    value["files"]["sha256"]
        .as_object_mut()
        .unwrap()
        .remove(&inference);
    value["format_version"] = serde_json::json!(CHECKPOINT_FORMAT_VERSION);
    let e = parse_checkpoint_meta(&value.to_string(), json)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("m/checkpoint.json") && e.contains("files.sha256") && e.contains(&inference),
        "{e}"
    );
    // pointing `inference_weights` at another file without a hash is the same refusal
    let mut moved = value.clone();
    moved["files"]["sha256"][&inference] = serde_json::json!("0".repeat(64));
    moved["files"]["inference_weights"] = serde_json::json!("other.bpk");
    let e = parse_checkpoint_meta(&moved.to_string(), json)
        .unwrap_err()
        .to_string();
    assert!(e.contains("other.bpk"), "{e}");
    value["format_version"] = serde_json::json!(1);
    let old = parse_checkpoint_meta(&value.to_string(), json).unwrap();
    assert_eq!(old.files.unhashed_files(), [inference.as_str()]);
}

/// A shipped checkpoint.json with `edit` applied, as text.
fn edited(text: &str, edit: impl FnOnce(&mut serde_json::Value)) -> String {
    let mut value: serde_json::Value = serde_json::from_str(text).unwrap();
    edit(&mut value);
    value.to_string()
}

proptest::proptest! {
    #![proptest_config(proptest::test_runner::Config::with_cases(64))]
    /// Metadata grown to huge networks and schedules (`unet.down_dims`, the embedding widths,
    /// `mlp.hidden_sizes`, `mlp.heads`, `num_train_timesteps`) is refused by
    /// `parse_checkpoint_meta` naming the file and the field, at once: nothing is allocated for
    /// the network or the schedule before the check. What passes is within the caps.
    #[test]
    fn huge_networks_and_schedules_are_refused_at_once(
        which in 0usize..6,
        size in proptest::prop_oneof![
            proptest::prelude::Just(100_000usize),
            proptest::prelude::Just(1_000_000_000),
            proptest::prelude::Just(usize::MAX / 2),
            proptest::prelude::Just(4096),
            8usize..512,
        ],
        levels in 1usize..12,
    ) {
        let ddpm = include_str!("../../../../checkpoints/ddpm/checkpoint.json");
        let mlp = include_str!("../../../../checkpoints/mlp/checkpoint.json");
        let size8 = size / 8 * 8;
        let (text, field) = match which {
            0 => (edited(ddpm, |v| v["unet"]["down_dims"] = serde_json::json!(vec![size8; levels])), "unet.down_dims"),
            1 => (edited(ddpm, |v| v["unet"]["observation_embedding_dim"] = serde_json::json!(size)), "unet."),
            2 => (edited(ddpm, |v| v["scheduler"]["num_train_timesteps"] = serde_json::json!(size)), "scheduler."),
            3 => (edited(mlp, |v| v["mlp"]["hidden_sizes"] = serde_json::json!(vec![size; levels])), "mlp.hidden_sizes"),
            4 => (edited(mlp, |v| v["mlp"]["heads"] = serde_json::json!(size)), "mlp."),
            _ => (edited(ddpm, |v| v["unet"]["kernel_size"] = serde_json::json!(size | 1)), "unet.kernel_size"),
        };
        let started = std::time::Instant::now();
        let parsed = parse_checkpoint_meta(&text, Path::new("m/checkpoint.json"));
        proptest::prop_assert!(started.elapsed().as_secs_f64() < 0.1);
        match parsed {
            Ok(meta) => {
                if let Some(unet) = &meta.unet {
                    proptest::prop_assert!(unet.parameter_count() <= crate::unet::MAX_PARAMETERS);
                    proptest::prop_assert!(unet.down_dims.iter().all(|&d| d <= crate::unet::MAX_WIDTH));
                }
                if let Some(m) = meta.mlp.as_ref().filter(|_| meta.student_kind == StudentKind::Mlp) {
                    proptest::prop_assert!(m.parameter_count() <= crate::unet::MAX_PARAMETERS);
                }
                proptest::prop_assert!(
                    meta.scheduler.num_train_timesteps <= crate::scheduler::MAX_TRAIN_TIMESTEPS
                );
            }
            Err(e) => {
                let e = e.to_string();
                proptest::prop_assert!(e.contains("m/checkpoint.json"), "{}", e);
                proptest::prop_assert!(e.contains(field), "{}: {}", field, e);
                proptest::prop_assert_eq!(e.lines().count(), 1, "{}", e);
            }
        }
    }
}

#[test]
fn the_issues_checkpoints_are_refused_by_field() {
    let ddpm = include_str!("../../../../checkpoints/ddpm/checkpoint.json");
    let json = Path::new("m/checkpoint.json");
    for (text, field) in [
        (
            edited(ddpm, |v| {
                v["unet"]["down_dims"] = serde_json::json!([100000, 100000])
            }),
            "unet.down_dims[0]",
        ),
        (
            edited(ddpm, |v| {
                v["unet"]["down_dims"] = serde_json::json!([4096, 4096])
            }),
            "unet.down_dims",
        ),
        (
            edited(ddpm, |v| {
                v["scheduler"]["num_train_timesteps"] = serde_json::json!(1_000_000_000)
            }),
            "scheduler.num_train_timesteps",
        ),
        (
            edited(ddpm, |v| {
                v["files"]["inference_weights"] = serde_json::json!("/dev/zero")
            }),
            "files.inference_weights",
        ),
        (
            edited(ddpm, |v| {
                v["files"]["model_weights"] = serde_json::json!("../other/model.bpk")
            }),
            "files.model_weights",
        ),
    ] {
        let e = parse_checkpoint_meta(&text, json).unwrap_err().to_string();
        assert!(
            e.contains("m/checkpoint.json") && e.contains(&format!("field `{field}")),
            "{field}: {e}"
        );
        assert_eq!(e.lines().count(), 1, "{e}");
    }
}

#[test]
fn the_parameter_counts_are_exact() {
    let device = crate::default_device();
    for config in [
        crate::UnetConfig::new(),
        crate::UnetConfig::new()
            .with_down_dims(vec![8, 16, 24])
            .with_kernel_size(5),
    ] {
        let model = config.init(&device);
        assert_eq!(
            config.parameter_count(),
            burn::module::Module::num_params(&model) as u128
        );
    }
    let mlp = crate::MlpConfig::new().with_hidden_sizes(vec![16, 32, 8]);
    let model = mlp.init(&device);
    assert_eq!(
        mlp.parameter_count(),
        burn::module::Module::num_params(&model) as u128
    );
}
