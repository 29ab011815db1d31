//! End-to-end test of data sets past one machine: `cgd generate --shard K/N` with the real
//! expert writes N files that together hold exactly the messages of one unsharded run, `cgd
//! train` on their glob (or list, in any order) trains exactly as on the unsharded file, and
//! bad shards or incomplete, repeated or overlapping sets are refused on one line.

mod common;

use std::path::{Path, PathBuf};

use common::{assert_refused, cgd, path, stderr};

/// Every message of a data-set file: (topic, log time, bytes), in file order.
fn messages(file: &Path) -> Vec<(String, u64, Vec<u8>)> {
    let bytes = std::fs::read(file).unwrap();
    mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| {
            let m = m.unwrap();
            (m.channel.topic.clone(), m.log_time, m.data.into_owned())
        })
        .collect()
}

/// A tiny MLP run config over `datasets` (TOML array items) into `output`.
fn mlp_config(dir: &Path, name: &str, datasets: &[String], output: &Path) -> PathBuf {
    let list: Vec<String> = datasets.iter().map(|d| format!("\"{d}\"")).collect();
    let config = dir.join(format!("{name}.toml"));
    std::fs::write(
        &config,
        format!(
            "student = \"mlp\"\ndatasets = [{}]\noutput = \"{}\"\n\n[train]\nepochs = 3\nbatch_size = 4\nprogress_bar = false\n\n[train.mlp]\nobservation_dim = 43\nhidden_sizes = [16]\nheads = 4\n",
            list.join(", "),
            path(output)
        ),
    )
    .unwrap();
    config
}

/// The loss curve without its wall-time column (the only thing two equal runs may differ in).
fn losses(checkpoint: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(checkpoint.join("losses.csv")).unwrap();
    text.lines()
        .map(|l| l.rsplit_once(',').map_or(l, |(head, _)| head).to_string())
        .collect()
}

#[test]
fn shards_together_are_the_unsharded_run_and_train_like_it() {
    let dir = tempfile::tempdir().unwrap();
    let whole = dir.path().join("tiny.mcap");
    let config = dir.path().join("dataset.toml");
    std::fs::write(
        &config,
        format!(
            "name = \"tiny\"\noutput = \"{}\"\ndistribution = \"id\"\nscenarios = 5\nseed = 5\nthreads = 2\n",
            path(&whole)
        ),
    )
    .unwrap();
    let o = cgd(&["generate", "--config", path(&config), "--quiet"]);
    assert!(o.status.success(), "{}", stderr(&o));

    // shards 0..3 of 3 (scenarios 0, 1-2, 3-4), in reverse order: each its own file
    let shard = |k: usize| dir.path().join(format!("tiny.shard-{k}-of-3.mcap"));
    for k in [2, 1, 0] {
        let o = cgd(&[
            "generate",
            "--config",
            path(&config),
            "--shard",
            &format!("{k}/3"),
            "--quiet",
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        let out = String::from_utf8_lossy(&o.stdout);
        assert!(
            out.contains(path(&shard(k))) && out.contains(&format!("shard {k}/3")),
            "{out}"
        );
    }
    let joined: Vec<_> = (0..3).flat_map(|k| messages(&shard(k))).collect();
    let reference = messages(&whole);
    assert_eq!(
        joined.len(),
        2 * 5,
        "one /demonstrations and one /scene message per scenario"
    );
    assert!(
        joined == reference,
        "the shards' messages differ from the unsharded run's"
    );
    let records: Vec<_> = (0..3)
        .flat_map(|k| cgd_dataset::read_dataset(&shard(k)).unwrap().records)
        .collect();
    let reference_records = cgd_dataset::read_dataset(&whole).unwrap().records;
    assert!(reference_records
        .iter()
        .any(|r| !r.demonstrations.is_empty()));
    assert_eq!(records, reference_records);

    // a rerun of a finished shard does nothing
    let o = cgd(&["generate", "--config", path(&config), "--shard", "1/3"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(String::from_utf8_lossy(&o.stdout).contains("already complete"));

    // training on the glob, or on the shards listed in any order, is training on the whole file
    let glob = path(dir.path()).to_string() + "/tiny.shard-*-of-3.mcap";
    let listed: Vec<String> = [2, 0, 1]
        .iter()
        .map(|&k| path(&shard(k)).to_string())
        .collect();
    let runs = [
        ("whole", vec![path(&whole).to_string()]),
        ("glob", vec![glob.clone()]),
        ("listed", listed),
    ];
    let mut curves = Vec::new();
    for (name, datasets) in &runs {
        let checkpoint = dir.path().join(format!("ck-{name}"));
        let train = mlp_config(dir.path(), name, datasets, &checkpoint);
        let o = cgd(&["train", "--config", path(&train)]);
        assert!(o.status.success(), "{name}: {}", stderr(&o));
        assert!(stderr(&o).contains("on 5 scenarios"), "{}", stderr(&o));
        curves.push(losses(&checkpoint));
    }
    assert_eq!(curves[0].len(), 4, "a header and 3 epochs");
    assert_eq!(curves[0], curves[1]);
    assert_eq!(curves[0], curves[2]);

    // incomplete, repeated, overlapping, matching nothing: refused, nothing written
    let refused = |name: &str, datasets: &[String], wanted: &[&str]| {
        let checkpoint = dir.path().join(format!("ck-{name}"));
        let train = mlp_config(dir.path(), name, datasets, &checkpoint);
        let o = cgd(&["train", "--config", path(&train)]);
        assert_refused(&o, wanted);
        assert!(
            !checkpoint.exists(),
            "{name}: a refused run wrote its checkpoint"
        );
    };
    let s = |k: usize| path(&shard(k)).to_string();
    refused(
        "gap",
        &[s(0), s(2)],
        &["field `datasets`", "data set `tiny`", "shard 1/3 missing"],
    );
    refused(
        "twice",
        &[glob.clone(), s(1)],
        &["tiny.shard-1-of-3.mcap", "given twice"],
    );
    refused(
        "overlap",
        &[glob.clone(), path(&whole).to_string()],
        &["tiny.mcap", "both hold"],
    );
    refused(
        "nothing",
        &[path(dir.path()).to_string() + "/tiny.shard-*-of-4.mcap"],
        &[
            "field `datasets`",
            "tiny.shard-*-of-4.mcap",
            "matches no file",
        ],
    );
}

#[test]
fn bad_shards_are_refused_on_one_line_and_write_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("dataset.toml");
    std::fs::write(
        &config,
        format!(
            "name = \"tiny\"\noutput = \"{}\"\nscenarios = 4\nseed = 5\nthreads = 1\n",
            path(&dir.path().join("tiny.mcap"))
        ),
    )
    .unwrap();
    for (shard, wanted) in [
        ("4/4", &["--shard", "K must be less than N"][..]),
        ("9/3", &["--shard", "K must be less than N"]),
        ("0/0", &["--shard", "N must be at least 1"]),
        ("1", &["--shard", "is not K/N"]),
        ("a/b", &["--shard", "is not K/N"]),
        ("-1/4", &["--shard", "is not K/N"]),
        ("1/4/8", &["--shard", "is not K/N"]),
        ("", &["--shard", "is not K/N"]),
        (
            "0/5",
            &["--shard", "at most the number of scenarios", "dataset.toml"],
        ),
    ] {
        let o = cgd(&["generate", "--config", path(&config), "--shard", shard]);
        assert_refused(&o, wanted);
    }
    // the same refusals from the config's `shard` name the file and the field
    std::fs::write(
        &config,
        std::fs::read_to_string(&config).unwrap() + "shard = \"4/4\"\n",
    )
    .unwrap();
    let o = cgd(&["generate", "--config", path(&config)]);
    assert_refused(&o, &["dataset.toml", "shard", "K must be less than N"]);
    let files: Vec<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(files, ["dataset.toml"], "a refused run writes nothing");
}
