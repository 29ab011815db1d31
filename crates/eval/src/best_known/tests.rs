//! Tests of the best known reference: the best is the cheapest feasible result of every
//! source, a row that matches it has gap 0 and is 100 % within, failures count as not within,
//! the columns and the note appear only when it is on, and its config is parsed strictly.

use std::path::Path;

use proptest::prelude::*;

use super::*;
use crate::config::{EvalConfig, RowConfig};
use crate::report::{EvalReport, RowReport};
use crate::stats::summarize;

fn record(seed: u64, status: QueryStatus, cost: Option<f64>) -> QueryRecord {
    QueryRecord {
        seed,
        status,
        cost,
        collision: status == QueryStatus::NoFeasibleRollout,
        dynamic_violation: false,
        computation_ms: 1.0,
        rollouts: 1,
        feasible_rollouts: usize::from(status == QueryStatus::Feasible),
        modes: 1,
        note: None,
        certified: false,
        min_clearance_m: None,
        max_penetration_m: None,
    }
}

fn high(seed: u64, cost: Option<f64>) -> HighEffortQuery {
    HighEffortQuery {
        seed,
        cost,
        start: cost.map(|_| "base".to_string()),
        computation_ms: 10.0 + seed as f64,
        note: None,
    }
}

/// A row's result: feasible with a cost, infeasible with a (possibly cheap) cost, or none.
fn outcome() -> impl Strategy<Value = (QueryStatus, Option<f64>)> {
    prop_oneof![
        (1.0..100.0f64).prop_map(|c| (QueryStatus::Feasible, Some(c))),
        (0.1..100.0f64).prop_map(|c| (QueryStatus::NoFeasibleRollout, Some(c))),
        Just((QueryStatus::Error, None)),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(128))]
    #[test]
    fn the_best_known_is_the_cheapest_feasible_result_of_every_source(
        rows in proptest::collection::vec(proptest::collection::vec(outcome(), 6), 1..4),
        experts in proptest::collection::vec(proptest::option::of(1.0..100.0f64), 6),
    ) {
        let records: Vec<Vec<QueryRecord>> = rows
            .iter()
            .map(|row| {
                row.iter()
                    .enumerate()
                    .map(|(i, (status, cost))| record(i as u64, *status, *cost))
                    .collect()
            })
            .collect();
        let labels: Vec<String> = (0..records.len()).map(|i| format!("row {i}")).collect();
        let labelled: Vec<(&str, &[QueryRecord])> = labels
            .iter()
            .zip(&records)
            .map(|(l, r)| (l.as_str(), r.as_slice()))
            .collect();
        let queries: Vec<HighEffortQuery> =
            experts.iter().enumerate().map(|(i, c)| high(i as u64, *c)).collect();
        let best = best_known(&labelled, queries);
        prop_assert_eq!(best.len(), 6);
        for (i, scenario) in best.iter().enumerate() {
            prop_assert_eq!(scenario.seed, i as u64);
            let feasible: Vec<(f64, &str)> = records
                .iter()
                .zip(&labels)
                .filter(|(r, _)| r[i].status == QueryStatus::Feasible)
                .map(|(r, l)| (r[i].cost.unwrap(), l.as_str()))
                .chain(experts[i].map(|c| (c, HIGH_EFFORT_SOURCE)))
                .collect();
            match scenario.cost {
                None => prop_assert!(feasible.is_empty()),
                Some(cost) => {
                    // at most every feasible cost (an infeasible cheaper one does not count)
                    for (c, _) in &feasible {
                        prop_assert!(cost <= *c);
                    }
                    let source = scenario.source.as_deref().unwrap();
                    prop_assert!(feasible.contains(&(cost, source)), "{} from {}", cost, source);
                    // a tie goes to the first source
                    let first = feasible.iter().find(|(c, _)| *c == cost).unwrap();
                    prop_assert_eq!(first.1, source);
                }
            }
        }
        // each row: the gap is never negative, the within share counts every scenario
        // with a best known
        let with_best = best.iter().filter(|s| s.cost.is_some()).count();
        for row in &records {
            let gap = row_gap(row, &best);
            if let Some(g) = gap.gap_mean_percent {
                prop_assert!(g >= 0.0);
            }
            match gap.within_1_percent {
                None => prop_assert_eq!(with_best, 0),
                Some(w) => {
                    let within = best
                        .iter()
                        .zip(row)
                        .filter(|(s, r)| {
                            r.status == QueryStatus::Feasible
                                && s.cost.is_some_and(|b| r.cost.unwrap() <= 1.01 * b)
                        })
                        .count();
                    prop_assert!((w - 100.0 * within as f64 / with_best as f64).abs() < 1e-9);
                }
            }
        }
    }
}

#[test]
fn a_row_that_is_the_best_has_gap_zero_and_is_always_within() {
    let row: Vec<QueryRecord> = (0..4)
        .map(|i| record(i, QueryStatus::Feasible, Some(10.0 + i as f64)))
        .collect();
    let worse: Vec<QueryRecord> = row
        .iter()
        .map(|r| QueryRecord {
            cost: r.cost.map(|c| c * 1.1),
            ..r.clone()
        })
        .collect();
    let best = best_known(
        &[("best", &row), ("worse", &worse)],
        (0..4).map(|i| high(i, Some(50.0))).collect(),
    );
    assert!(best.iter().all(|s| s.source.as_deref() == Some("best")));
    let gap = row_gap(&row, &best);
    assert_eq!(gap.gap_mean_percent, Some(0.0));
    assert_eq!(gap.within_1_percent, Some(100.0));
    let gap = row_gap(&worse, &best);
    assert!((gap.gap_mean_percent.unwrap() - 10.0).abs() < 1e-9);
    assert_eq!(gap.within_1_percent, Some(0.0));
}

#[test]
fn failures_count_as_not_within_and_stay_out_of_the_gap() {
    // scenario 3 has no best at all: it counts for nobody
    let row = vec![
        record(0, QueryStatus::Feasible, Some(10.05)),
        record(1, QueryStatus::NoFeasibleRollout, Some(1.0)),
        record(2, QueryStatus::Error, None),
        record(3, QueryStatus::Error, None),
        record(4, QueryStatus::Feasible, Some(9.0)),
    ];
    let experts = vec![
        high(0, Some(10.0)),
        high(1, Some(20.0)),
        high(2, Some(30.0)),
        high(3, None),
        high(4, Some(10.0)),
    ];
    let best = best_known(&[("row", &row)], experts);
    assert_eq!(best[0].source.as_deref(), Some(HIGH_EFFORT_SOURCE));
    assert_eq!(
        best[1].cost,
        Some(20.0),
        "an infeasible result sets no best"
    );
    assert_eq!((best[3].cost, best[3].source.as_deref()), (None, None));
    assert_eq!(best[4].source.as_deref(), Some("row"));
    let gap = row_gap(&row, &best);
    assert!((gap.gap_mean_percent.unwrap() - 0.25).abs() < 1e-9);
    assert_eq!(gap.within_1_percent, Some(50.0));
    let report = summarize_best_known(ExpertConfig::default(), best);
    assert_eq!(
        (
            report.found,
            report.from_high_effort,
            report.high_effort_failures
        ),
        (4, 3, 1)
    );
    assert_eq!(report.high_effort_median_ms, Some(12.0));
    assert_eq!(
        best_known_csv(&report).lines().collect::<Vec<_>>(),
        [
            "seed,best_cost,source,high_effort_cost,high_effort_start,high_effort_ms",
            "0,10,high-effort expert,10,base,10",
            "1,20,high-effort expert,20,base,11",
            "2,30,high-effort expert,30,base,12",
            "3,,,,,13",
            "4,9,row,10,base,14",
        ]
    );
}

/// A hand-made table of two expert rows on 3 scenarios, with the best known reference when
/// `on`.
fn table(on: bool) -> EvalReport {
    let text = format!(
        "distribution = \"id\"\nscenarios = 3\noutput = \"out\"\n{}[[rows]]\nkind = \"expert\"\n[[rows]]\nkind = \"expert\"\nlabel = \"Other\"\n",
        if on { "best_known = true\n" } else { "" }
    );
    let config = EvalConfig::parse(&text, Path::new("t.toml")).unwrap();
    let costs = [
        [Some(10.0), Some(12.0), None],
        [Some(11.0), Some(11.0), Some(5.0)],
    ];
    let mut rows: Vec<RowReport> = costs
        .iter()
        .enumerate()
        .map(|(index, costs)| {
            let queries: Vec<QueryRecord> = costs
                .iter()
                .enumerate()
                .map(|(i, c)| {
                    let status = if c.is_some() {
                        QueryStatus::Feasible
                    } else {
                        QueryStatus::ExpertInfeasible
                    };
                    record(i as u64, status, *c)
                })
                .collect();
            RowReport {
                index,
                label: config.rows[index].label().unwrap_or("Expert").to_string(),
                kind: "expert".into(),
                checkpoint: None,
                modules: None,
                start_step: None,
                stats: summarize(&queries),
                best_known: None,
                plans_file: format!("plans/{index:02}-x.json"),
                queries,
            }
        })
        .collect();
    let best_known_report = on.then(|| {
        let labelled: Vec<(&str, &[QueryRecord])> = rows
            .iter()
            .map(|r| (r.label.as_str(), r.queries.as_slice()))
            .collect();
        let experts = vec![high(0, Some(10.5)), high(1, Some(10.0)), high(2, None)];
        summarize_best_known(ExpertConfig::default(), best_known(&labelled, experts))
    });
    if let Some(best) = &best_known_report {
        for row in &mut rows {
            row.best_known = Some(row_gap(&row.queries, &best.scenarios));
        }
    }
    assert!(matches!(config.rows[0], RowConfig::Expert { .. }));
    EvalReport {
        title: "T".into(),
        distribution: config.distribution,
        first_seed: 0,
        scenarios: 3,
        timing: true,
        rows,
        config,
        best_known: best_known_report,
    }
}

/// Markdown `text` without the last two cells of every table line.
fn markdown_without_two_cells(text: &str) -> String {
    text.lines()
        .map(|line| {
            if line.starts_with("|---") {
                line[..line.len() - "---|---|".len()].to_string()
            } else if line.starts_with("| ") {
                let rest = line.rsplitn(3, " | ").nth(2).unwrap_or_default();
                format!("{rest} |")
            } else {
                line.to_string()
            }
        })
        .map(|l| l + "\n")
        .collect()
}

/// CSV `text` without the last two fields of every line.
fn csv_without_two_fields(text: &str) -> String {
    text.lines()
        .map(|line| line.rsplitn(3, ',').nth(2).unwrap_or_default().to_string() + "\n")
        .collect()
}

#[test]
fn the_columns_and_the_note_appear_only_when_on() {
    let (off, on) = (table(false), table(true));
    let (md_off, md_on) = (off.markdown(), on.markdown());
    assert!(!md_off.contains("Gap to best") && !md_off.contains("Best known"));
    assert!(
        md_on.contains("| Gap to best [%] | Within 1 % [%] |"),
        "{md_on}"
    );
    // seed 0: best 10 (Expert); seed 1: best 10 (high-effort); seed 2: best 5 (Other)
    assert!(
        md_on.contains("| 10.00 | 33 |"),
        "Expert: gaps 0 and 20: {md_on}"
    );
    assert!(
        md_on.contains("| 6.67 | 33 |"),
        "Other: gaps 10, 10, 0: {md_on}"
    );
    assert!(md_on.contains("found for 3 of 3 scenarios, 1 of them by the high-effort expert"));
    assert!(md_on.contains("median 11.0 ms per query"), "{md_on}");
    // without the new columns and the note, the table is the table without the option
    let (table_on, note) = md_on.split_at(md_on.find("\nBest known:").unwrap());
    assert!(note.ends_with(".\n") && note.lines().count() == 2, "{note}");
    assert_eq!(markdown_without_two_cells(table_on), md_off);
    let (csv_off, csv_on) = (off.csv(), on.csv());
    assert!(csv_on
        .lines()
        .next()
        .unwrap()
        .ends_with(",best_known_gap_mean_percent,best_known_within_1_percent"));
    assert_eq!(csv_without_two_fields(&csv_on), csv_off);
    // summary.json: nothing new without the option
    let json_off = serde_json::to_string(&off).unwrap();
    assert!(!json_off.contains("best_known"), "{json_off}");
    let json_on: serde_json::Value = serde_json::to_value(&on).unwrap();
    assert_eq!(json_on["config"]["best_known"], serde_json::json!({}));
    assert_eq!(json_on["best_known"]["found"], 3);
    assert_eq!(
        json_on["best_known"]["scenarios"][1]["source"],
        HIGH_EFFORT_SOURCE
    );
    let gap = json_on["rows"][1]["best_known"]["gap_mean_percent"].as_f64();
    assert!(
        gap.is_some_and(|g| (g - 20.0 / 3.0).abs() < 1e-9),
        "{gap:?}"
    );
    assert!(
        md_on.contains("no feasible plan for 1 of 3 scenarios"),
        "{md_on}"
    );
}

fn parse(text: &str) -> Result<EvalConfig, String> {
    EvalConfig::parse(text, Path::new("configs/eval/b.toml")).map_err(|e| e.to_string())
}

#[test]
fn the_best_known_switch_is_parsed_strictly() {
    let head = "distribution = \"id\"\noutput = \"out\"\n";
    let rows = "[[rows]]\nkind = \"expert\"\n";
    let config = |middle: &str, tail: &str| format!("{head}{middle}{rows}{tail}");
    let absent = parse(&config("", "")).unwrap();
    assert_eq!(
        (absent.best_known.clone(), absent.best_known_expert()),
        (None, None)
    );
    let off = parse(&config("best_known = false\n", "")).unwrap();
    assert_eq!(off, absent);
    let on = parse(&config("best_known = true\n", "")).unwrap();
    assert_eq!(on.best_known, Some(BestKnownConfig::default()));
    assert_eq!(on.best_known_expert(), Some(ExpertConfig::default()));
    // the table's [expert] is the base, unless [best_known] has its own
    let table_expert = parse(&config("best_known = true\n", "[expert]\nmax_modes = 2\n")).unwrap();
    assert_eq!(table_expert.best_known_expert().unwrap().max_modes, 2);
    let own = parse(&config(
        "",
        "[expert]\nmax_modes = 2\n[best_known.expert]\nmax_modes = 3\n",
    ))
    .unwrap();
    assert_eq!(own.best_known_expert().unwrap().max_modes, 3);
    // without the best known, a row may price plans its own way
    assert!(parse(&config("", "[rows.expert.cost]\ntime_weight = 9.0\n")).is_ok());
    let empty_table = parse(&config("", "[best_known]\n")).unwrap();
    assert_eq!(empty_table.best_known, Some(BestKnownConfig::default()));
    // bad values: one line naming the file and the field
    for (text, needles) in [
        (config("best_known = 3\n", ""), vec!["best_known"]),
        (
            config("", "[best_known]\nexprt = 1\n"),
            vec!["best_known", "exprt"],
        ),
        (
            config("", "[best_known.expert]\nmax_modez = 1\n"),
            vec!["best_known.expert", "max_modez"],
        ),
        (
            config("", "[best_known.expert]\nguess_directions = 5\n"),
            vec!["best_known.expert.guess_directions", "8 or 16"],
        ),
        // one cost for every row and the reference
        (
            config(
                "best_known = true\n",
                "[rows.expert.cost]\ntime_weight = 9.0\n",
            ),
            vec!["rows[0].expert.cost", "best known"],
        ),
    ] {
        let message = parse(&text).unwrap_err();
        assert!(message.starts_with("configs/eval/b.toml"), "{message}");
        assert!(!message.contains('\n'), "{message}");
        for n in needles {
            assert!(message.contains(n), "`{n}` not in: {message}");
        }
    }
}
