//! End-to-end test of `cgd eval`'s "best known" reference (issue #27): a tiny table with
//! `best_known = true` writes the two new columns, the note under the table and
//! `best_known.csv`, whose costs are at most every row's feasible cost; the same table without
//! it has neither and removes the earlier `best_known.csv`; a bad value is refused by name.

use std::path::Path;

mod common;

use common::{assert_refused, cgd, json, names, path, stderr};

/// Two scenarios, the expert and the shipped MLP with the safe QP (2 rollouts).
fn config(out: &Path, best_known: &str) -> String {
    format!(
        "distribution = \"id\"\nfirst_seed = 3\nscenarios = 2\nrollouts = 2\noutput = \"{}\"\n{best_known}\n\
         [[rows]]\nkind = \"expert\"\nlabel = \"Expert\"\n\
         [[rows]]\nkind = \"student\"\nlabel = \"MLP + safe QP\"\ncheckpoint = \"checkpoints/mlp\"\nmodules = \"qp,safe\"\n",
        path(out)
    )
}

#[test]
fn eval_with_best_known_writes_the_gap_columns_and_the_best_known_file() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("eval.toml");
    let out = dir.path().join("table");
    std::fs::write(&file, config(&out, "best_known = true")).unwrap();
    let o = cgd(&["eval", "--config", path(&file), "--quiet"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(
        names(&out),
        [
            "best_known.csv",
            "plans",
            "summary.json",
            "table.csv",
            "table.md"
        ]
    );
    let md = std::fs::read_to_string(out.join("table.md")).unwrap();
    assert!(md.contains("| Gap to best [%] | Within 1 % [%] |"), "{md}");
    assert!(md.contains("\nBest known: "), "{md}");
    assert!(md.contains("High-effort expert: median "), "{md}");
    assert!(String::from_utf8_lossy(&o.stdout).contains(&md));
    let csv = std::fs::read_to_string(out.join("table.csv")).unwrap();
    let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
    assert_eq!(
        header[header.len() - 2..],
        ["best_known_gap_mean_percent", "best_known_within_1_percent"]
    );

    // best_known.csv: one line per scenario, the best at most every row's feasible cost
    let summary = json(&out.join("summary.json"));
    let rows = summary["rows"].as_array().unwrap();
    let best = std::fs::read_to_string(out.join("best_known.csv")).unwrap();
    let lines: Vec<Vec<&str>> = best.lines().map(|l| l.split(',').collect()).collect();
    assert_eq!(
        lines[0],
        [
            "seed",
            "best_cost",
            "source",
            "high_effort_cost",
            "high_effort_start",
            "high_effort_ms"
        ]
    );
    assert_eq!(lines.len(), 3, "{best}");
    for (i, line) in lines[1..].iter().enumerate() {
        assert_eq!(line[0], (3 + i).to_string());
        let best_cost: f64 = line[1].parse().unwrap_or_else(|_| panic!("{best}"));
        assert!(
            ["Expert", "MLP + safe QP", "high-effort expert"].contains(&line[2]),
            "{best}"
        );
        for row in rows {
            let query = &row["queries"][i];
            assert_eq!(query["seed"], 3 + i as u64);
            if query["status"] == "feasible" {
                let cost = query["cost"].as_f64().unwrap();
                assert!(
                    best_cost <= cost,
                    "{best_cost} > {cost} of {}",
                    row["label"]
                );
            }
        }
        // the high-effort expert starts from the expert row's config: never costlier
        let expert = rows[0]["queries"][i]["cost"].as_f64().unwrap();
        let high: f64 = line[3].parse().unwrap();
        assert!(high <= expert && best_cost <= high, "{best}");
    }
    for row in rows {
        let within = row["best_known"]["within_1_percent"].as_f64().unwrap();
        assert!((0.0..=100.0).contains(&within), "{within}");
    }
    assert_eq!(rows[0]["best_known"]["within_1_percent"].as_f64(), {
        // the expert row is within 1 % wherever the best is within 1 % of its cost
        let within = lines[1..]
            .iter()
            .enumerate()
            .filter(|(i, l)| {
                let cost = rows[0]["queries"][*i]["cost"].as_f64().unwrap();
                cost <= 1.01 * l[1].parse::<f64>().unwrap()
            })
            .count();
        Some(50.0 * within as f64)
    });
    assert_eq!(
        summary["best_known"]["scenarios"].as_array().unwrap().len(),
        2
    );

    // without the option: no new column, no note, and the earlier best_known.csv is gone
    std::fs::write(&file, config(&out, "")).unwrap();
    let o = cgd(&["eval", "--config", path(&file), "--quiet"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(
        names(&out),
        ["plans", "summary.json", "table.csv", "table.md"]
    );
    let md = std::fs::read_to_string(out.join("table.md")).unwrap();
    assert!(
        !md.contains("Gap to best") && !md.contains("Best known"),
        "{md}"
    );
    assert!(!std::fs::read_to_string(out.join("summary.json"))
        .unwrap()
        .contains("best_known"));

    // a bad value: one line naming the file and the field, nothing written
    let fresh = dir.path().join("fresh");
    for bad in [
        "best_known = \"yes\"",
        "[best_known.expert]\nguess_directions = 5",
    ] {
        std::fs::write(&file, config(&fresh, bad)).unwrap();
        let o = cgd(&["eval", "--config", path(&file), "--quiet"]);
        assert_refused(&o, &[path(&file), "best_known"]);
        assert!(!fresh.exists());
    }
}
