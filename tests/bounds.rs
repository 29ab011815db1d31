//! End-to-end tests of the ranges checked at the boundary: inputs that are not regular files
//! (`/dev/zero`, a FIFO) or that ask for unbounded work (a 1e9 s episode, a 1e-300 s period,
//! a 100000-wide U-Net, 100000 threads) are refused at once on one line naming the file or the
//! flag and the field; `cgd sample --config` uses every key it writes, and a flag overrides
//! one only when given. (A file of its own: tests/cli.rs is already over 600 lines.)

mod common;

use std::time::Instant;

use common::{assert_refused, cgd, path, stderr, write_scenario};

const SIM: &str = r#"
episodes = 2
[loop]
period_s = 0.2
timeout_s = 20.0
[world]
goal = [5.0, 0.0, 0.0]
[[world.obstacles]]
families = ["static"]
crossing_fraction = [0.4, 0.4]
[[rows]]
kind = "expert"
"#;

/// `cgd ARGS` is refused (exit 2, one line, the wanted words) within 10 s.
fn refused_at_once(args: &[&str], wanted: &[&str]) -> String {
    let started = Instant::now();
    let o = cgd(args);
    assert_refused(&o, wanted);
    assert!(
        started.elapsed().as_secs_f64() < 10.0,
        "{args:?} took {:?}",
        started.elapsed()
    );
    stderr(&o)
}

#[test]
fn devices_fifos_and_unbounded_numbers_are_refused_at_once() {
    let dir = tempfile::tempdir().unwrap();
    let write = |name: &str, text: &str| {
        let p = dir.path().join(name);
        std::fs::write(&p, text).unwrap();
        p
    };
    // reading /dev/zero or a FIFO nobody writes would never end
    refused_at_once(
        &["check", "/dev/zero"],
        &["/dev/zero", "not a regular file"],
    );
    let fifo = dir.path().join("plan.fifo");
    assert!(std::process::Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .unwrap()
        .success());
    refused_at_once(&["check", path(&fifo)], &["plan.fifo", "FIFO"]);
    refused_at_once(
        &[
            "sample",
            "--config",
            "/dev/zero",
            "--out",
            path(&dir.path().join("p.json")),
        ],
        &["/dev/zero", "not a regular file"],
    );
    refused_at_once(
        &["simulate", "--config", path(&fifo)],
        &["plan.fifo", "FIFO"],
    );

    // a 1e9 s episode, named by the file and the field; nothing written
    let out = dir.path().join("out");
    let long = write(
        "long.toml",
        &SIM.replace("timeout_s = 20.0", "timeout_s = 1e9"),
    );
    refused_at_once(
        &["simulate", "--config", path(&long), "--out", path(&out)],
        &["long.toml", "loop.timeout_s", "3600"],
    );
    assert!(!out.exists());
    // flags are named as flags, not as the config's fault
    let sim = write("sim.toml", SIM);
    for (flag, value, wanted) in [
        (
            "--period",
            "1e-300",
            vec!["--period", "loop.period_s", "100000"],
        ),
        ("--period", "0", vec!["--period", "loop.period_s"]),
        (
            "--seed",
            "18446744073709551615",
            vec!["--seed", "18446744073709551615", "overflows"],
        ),
        (
            "--episodes",
            "18446744073709551615",
            vec!["--episodes", "100000", "18446744073709551615"],
        ),
    ] {
        let e = refused_at_once(
            &[
                "simulate",
                "--config",
                path(&sim),
                flag,
                value,
                "--out",
                path(&out),
            ],
            &wanted,
        );
        assert!(!e.contains("sim.toml"), "{flag} {value}: {e}");
    }
    assert!(!out.exists());
    let episodes = write(
        "episodes.toml",
        &format!("episodes = 1000000\n{}", SIM.replace("episodes = 2\n", "")),
    );
    refused_at_once(
        &["simulate", "--config", path(&episodes)],
        &["episodes.toml", "`episodes`", "100000"],
    );

    // a checkpoint asking for a 100000-wide U-Net, or weights read from /dev/zero
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string("checkpoints/ddpm/checkpoint.json").unwrap())
            .unwrap();
    for (name, edit, wanted) in [
        (
            "wide",
            ("unet", "down_dims", serde_json::json!([100000, 100000])),
            "unet.down_dims[0]",
        ),
        (
            "zero",
            ("files", "inference_weights", serde_json::json!("/dev/zero")),
            "files.inference_weights",
        ),
        (
            "steps",
            (
                "scheduler",
                "num_train_timesteps",
                serde_json::json!(1_000_000_000),
            ),
            "scheduler.num_train_timesteps",
        ),
    ] {
        let mut m = meta.clone();
        m[edit.0][edit.1] = edit.2;
        let d = dir.path().join(name);
        std::fs::create_dir_all(&d).unwrap();
        std::fs::write(d.join("checkpoint.json"), m.to_string()).unwrap();
        refused_at_once(
            &[
                "sample",
                "--checkpoint",
                path(&d),
                "--out",
                path(&dir.path().join("p.json")),
            ],
            &["checkpoint.json", wanted],
        );
    }
    // 100000 expert threads
    let threads = write(
        "threads.toml",
        "name = \"t\"\nscenarios = 2\nthreads = 100000\n",
    );
    refused_at_once(
        &["generate", "--config", path(&threads)],
        &["threads.toml", "`threads`", "per core"],
    );
    // an empty module list is not `none`; compare needs two checkpoints
    refused_at_once(
        &[
            "sample",
            "--modules",
            "",
            "--out",
            path(&dir.path().join("p.json")),
        ],
        &["--modules", "`none`"],
    );
    refused_at_once(
        &[
            "compare",
            "checkpoints/ddpm",
            "--out",
            path(&dir.path().join("cmp")),
        ],
        &["compare", "two or more"],
    );
    assert!(!dir.path().join("cmp").exists());
    assert!(!dir.path().join("p.json").exists());
}

/// The printed plan of `cgd sample ARGS --json`.
fn sample_json(args: &[&str]) -> serde_json::Value {
    let mut all = vec!["sample"];
    all.extend_from_slice(args);
    all.push("--json");
    let o = cgd(&all);
    assert!(o.status.success(), "{args:?}: {}", stderr(&o));
    serde_json::from_slice(&o.stdout).unwrap()
}

#[test]
fn sample_uses_every_key_of_its_config_and_flags_only_when_given() {
    let dir = tempfile::tempdir().unwrap();
    let scenario = dir.path().join("s.json");
    write_scenario(3, &scenario);
    let config = dir.path().join("c.toml");
    std::fs::write(
        &config,
        "rollouts = 3\nseed = 5\n[tf_guide]\nenabled = false\n",
    )
    .unwrap();
    let out = |name: &str| dir.path().join(name).to_str().unwrap().to_string();
    let (a, b, c) = (out("a.json"), out("b.json"), out("c.json"));
    let s = path(&scenario);
    let cfg = path(&config);
    let from_config = sample_json(&["--scenario", s, "--config", cfg, "--out", &a]);
    assert_eq!(from_config["rollouts"].as_array().unwrap().len(), 3);
    assert_eq!(from_config["modules"], "goal,collision,qp,safe");
    // a guide without a start step in the file takes the default (1); one it writes, its own
    assert_eq!(from_config["start_step"], 1);
    let step = dir.path().join("step.toml");
    std::fs::write(&step, "[goal_conditioning]\nstart_step = 2\n").unwrap();
    let stepped = sample_json(&["--scenario", s, "--config", path(&step), "--out", &c]);
    assert_eq!(stepped["start_step"], 2);
    let flagged = sample_json(&[
        "--scenario",
        s,
        "--config",
        path(&step),
        "--start-step",
        "3",
        "--out",
        &c,
    ]);
    assert_eq!(flagged["start_step"], 3);
    // the same plan from flags alone: the config's seed 5 was used
    let from_flags = sample_json(&[
        "--scenario",
        s,
        "--rollouts",
        "3",
        "--seed",
        "5",
        "--modules",
        "goal,collision,qp,safe",
        "--out",
        &b,
    ]);
    assert_eq!(from_config["trajectory"], from_flags["trajectory"]);
    let seed_zero = sample_json(&[
        "--scenario",
        s,
        "--rollouts",
        "3",
        "--modules",
        "goal,collision,qp,safe",
        "--out",
        &c,
    ]);
    assert_ne!(from_config["rollouts"], seed_zero["rollouts"]);
    // a flag given overrides its key
    let overridden = sample_json(&[
        "--scenario",
        s,
        "--config",
        cfg,
        "--rollouts",
        "2",
        "--modules",
        "all",
        "--out",
        &c,
    ]);
    assert_eq!(overridden["rollouts"].as_array().unwrap().len(), 2);
    assert_eq!(overridden["modules"], "goal,tf,collision,qp,safe");
    // rollouts = 0 in the file is refused naming the file and the key, not --rollouts
    let zero = dir.path().join("zero.toml");
    std::fs::write(&zero, "rollouts = 0\n").unwrap();
    let o = cgd(&[
        "sample",
        "--scenario",
        s,
        "--config",
        path(&zero),
        "--out",
        &c,
    ]);
    assert_refused(&o, &["zero.toml", "field `rollouts`", "1..=1024"]);
    assert!(!stderr(&o).contains("--rollouts"));
    // a start step the file writes beyond the denoising steps names the file's field
    let late = dir.path().join("late.toml");
    std::fs::write(&late, "[tf_guide]\nstart_step = 99\n").unwrap();
    let o = cgd(&[
        "sample",
        "--scenario",
        s,
        "--config",
        path(&late),
        "--out",
        &c,
    ]);
    assert_refused(&o, &["late.toml", "tf_guide.start_step"]);
}
