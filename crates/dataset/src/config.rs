//! The data-set config (TOML): name, output, scenario distribution and count, seed, shard,
//! threads, the scenario sampler's numbers and the expert's. Defaults live in [`DatasetConfig::default`]
//! only; unknown keys and bad values are refused naming the file and the field. The ranges:
//! `scenarios` 1 to 4294967295, `seed` 0 to 2^63 − 1, `threads` 1 to 4 × the cores, every
//! `[scenario]` number finite and within ±1e6, the `[expert]` table's as `ExpertConfig` says;
//! the file itself at most 64 MiB and a `queries` file at most 2 GiB (docs/formats.md, "Valid
//! ranges").

use std::path::{Path, PathBuf};

use cgd_expert::ExpertConfig;
use cgd_scenario::{Distribution, DistributionConfig};
use serde::{Deserialize, Serialize};

use crate::shard::{shard_path, DatasetPart, Shard};
use crate::DatasetError;

/// Everything that defines a data set. Two configs that differ only in `threads` or `output`
/// make the same bytes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DatasetConfig {
    /// Name of the data set (also the default file name).
    pub name: String,
    /// Output file; `datasets/<name>.mcap` when absent.
    pub output: Option<PathBuf>,
    /// Scenario distribution: `id`, `ood-goal`, `ood-tight`, `id-multi-3`, `id-multi-5`,
    /// `id-forest`, or
    /// `flight` (the scenarios are read from `queries`).
    pub distribution: Distribution,
    /// `flight` only: a JSON-lines file of agent-frame scenarios, one scenario file per line
    /// (`cgd simulate --record-queries` writes `queries.jsonl`); scenario `i` of `n` is line
    /// `⌊i · lines / n⌋`, so `n` may be fewer than the lines (spread over the whole file).
    pub queries: Option<PathBuf>,
    /// Number of scenarios (planning queries), 1 to 4294967295.
    pub scenarios: usize,
    /// Master seed, 0 to 2^63 − 1; scenario `i` uses [`crate::scenario_seed`]`(seed, i)`.
    pub seed: u64,
    /// Write only shard `K/N` of the data set: scenarios `⌊K·n/N⌋..⌊(K+1)·n/N⌋` of the
    /// `scenarios = n`, into `<output stem>.shard-K-of-N.mcap` (see [`crate::shard`]); the
    /// whole data set when absent. `cgd generate --shard K/N` sets it.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub shard: Option<Shard>,
    /// Worker threads for the expert, 1 to [`THREADS_PER_CORE`] × the machine's cores; all
    /// cores when absent.
    pub threads: Option<usize>,
    /// The scenario sampler's numbers.
    pub scenario: DistributionConfig,
    /// The expert's numbers.
    pub expert: ExpertConfig,
}

impl Default for DatasetConfig {
    fn default() -> Self {
        Self {
            name: "train".to_string(),
            output: None,
            distribution: Distribution::Id,
            queries: None,
            scenarios: 1000,
            seed: 0,
            shard: None,
            threads: None,
            scenario: DistributionConfig::default(),
            expert: ExpertConfig::default(),
        }
    }
}

impl DatasetConfig {
    /// Reads and validates a TOML config; errors name `path` and the offending field.
    pub fn load(path: &Path) -> Result<Self, DatasetError> {
        let shown = path.display().to_string();
        let text = cgd_io::read_to_string_limited(path, cgd_io::MAX_INPUT_BYTES).map_err(|e| {
            DatasetError::Io {
                path: shown.clone(),
                source: e,
            }
        })?;
        Self::parse(&text, &shown)
    }

    /// Parses and validates TOML text; `source` names it in errors.
    pub fn parse(text: &str, source: &str) -> Result<Self, DatasetError> {
        let config: Self =
            cgd_io::parse_toml(text, source).map_err(|e| DatasetError::Toml(e.to_string()))?;
        config.validate(source)?;
        Ok(config)
    }

    /// Checks the values serde cannot; `source` names the config in errors.
    pub fn validate(&self, source: &str) -> Result<(), DatasetError> {
        let invalid = |field: &str, reason: String| DatasetError::InvalidConfig {
            path: source.to_string(),
            field: field.to_string(),
            reason,
        };
        if self.name.is_empty()
            || self
                .name
                .chars()
                .any(|c| !(c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.')))
        {
            return Err(invalid(
                "name",
                format!(
                    "`{}` must be non-empty and use only letters, digits, `-`, `_` and `.`",
                    self.name
                ),
            ));
        }
        if self.scenarios == 0 {
            return Err(invalid("scenarios", "must be at least 1".into()));
        }
        match (self.distribution, &self.queries) {
            (Distribution::Flight, None) => {
                return Err(invalid(
                    "queries",
                    "distribution `flight` reads its scenarios from a file: give `queries` (e.g. results/sim/single/queries.jsonl from `cgd simulate --record-queries`)".into(),
                ))
            }
            (Distribution::Flight, Some(q)) if q.as_os_str().is_empty() => {
                return Err(invalid("queries", "must not be empty".into()))
            }
            (d, Some(_)) if d != Distribution::Flight => {
                return Err(invalid(
                    "queries",
                    format!("only distribution `flight` reads a queries file; `{d}` is drawn from `seed`"),
                ))
            }
            _ => {}
        }
        if let Some(shard) = self.shard {
            shard
                .fits(self.scenarios)
                .map_err(|reason| invalid("shard", reason))?;
        }
        if self.scenarios as u64 > u32::MAX as u64 {
            return Err(invalid(
                "scenarios",
                format!("must be at most {}", u32::MAX),
            ));
        }
        if self.seed > i64::MAX as u64 {
            return Err(invalid(
                "seed",
                format!("must be at most {} (TOML integers are signed)", i64::MAX),
            ));
        }
        if let Some(threads) = self.threads {
            let max = max_threads();
            if threads == 0 || threads > max {
                return Err(invalid(
                    "threads",
                    format!(
                        "must be in 1..={max} ({THREADS_PER_CORE} per core of this machine; leave it out to use every core), got {threads}"
                    ),
                ));
            }
        }
        if self.expert.max_modes == 0 {
            return Err(invalid("expert.max_modes", "must be at least 1".into()));
        }
        if let Err(cgd_expert::ExpertError::Config { field, reason }) = self.expert.validate() {
            return Err(invalid(&format!("expert.{field}"), reason));
        }
        check_distribution_numbers(&self.scenario)
            .map_err(|(field, reason)| invalid(&format!("scenario.{field}"), reason))?;
        if let Some(output) = &self.output {
            if output.as_os_str().is_empty() {
                return Err(invalid("output", "must not be empty".into()));
            }
        }
        Ok(())
    }

    /// The whole data set's file: `output`, else `datasets/<name>.mcap`.
    pub fn whole_output_path(&self) -> PathBuf {
        self.output
            .clone()
            .unwrap_or_else(|| PathBuf::from("datasets").join(format!("{}.mcap", self.name)))
    }

    /// The file this config writes: [`Self::whole_output_path`], or for a shard that path
    /// with `.shard-K-of-N` before `.mcap` (`datasets/id-train.shard-1-of-4.mcap`).
    pub fn output_path(&self) -> PathBuf {
        let whole = self.whole_output_path();
        match self.shard {
            Some(shard) => shard_path(&whole, shard),
            None => whole,
        }
    }

    /// The scenario indices this config writes: `0..scenarios`, or its shard's block.
    pub fn scenario_range(&self) -> std::ops::Range<u64> {
        match self.shard {
            Some(shard) => shard.scenario_range(self.scenarios),
            None => 0..self.scenarios as u64,
        }
    }

    /// The partial file written while generating: `<output>.partial`.
    pub fn partial_path(&self) -> PathBuf {
        let output = self.output_path();
        let mut name = output
            .file_name()
            .map(|n| n.to_os_string())
            .unwrap_or_default();
        name.push(".partial");
        output.with_file_name(name)
    }

    /// The scenarios of a `flight` config, read from `queries` (one scenario per line, each
    /// validated; errors name the file and line), and the file's SHA-256 (hex); `None` for a
    /// drawn distribution.
    pub fn load_queries(
        &self,
    ) -> Result<Option<(Vec<cgd_scenario::Scenario>, String)>, DatasetError> {
        let Some(path) = &self.queries else {
            return Ok(None);
        };
        let shown = path.display().to_string();
        let bytes =
            cgd_io::read_limited(path, cgd_io::MAX_DATA_BYTES).map_err(|e| DatasetError::Io {
                path: shown.clone(),
                source: e,
            })?;
        let sha = cgd_io::sha256_bytes(&bytes);
        let text = String::from_utf8(bytes).map_err(|_| DatasetError::Config {
            path: shown.clone(),
            message: "not UTF-8 text".into(),
        })?;
        let mut scenarios = Vec::new();
        for (n, line) in text.lines().enumerate() {
            if line.trim().is_empty() {
                continue;
            }
            let source = format!("{shown}:{}", n + 1);
            let scenario = cgd_scenario::file::parse_scenario(line, &source).map_err(|e| {
                DatasetError::Config {
                    path: shown.clone(),
                    message: e.to_string(),
                }
            })?;
            scenarios.push(scenario);
        }
        if scenarios.len() < self.scenarios {
            return Err(DatasetError::InvalidConfig {
                path: shown,
                field: "scenarios".into(),
                reason: format!(
                    "{} scenarios asked, the queries file holds {}",
                    self.scenarios,
                    scenarios.len()
                ),
            });
        }
        Ok(Some((scenarios, sha)))
    }

    /// The whole config as TOML text.
    pub fn to_toml(&self) -> Result<String, DatasetError> {
        toml::to_string(self).map_err(|e| DatasetError::Config {
            path: "<dataset config>".to_string(),
            message: e.to_string(),
        })
    }

    /// TOML of what determines the file's content (the config without `threads` and
    /// `output`; with `shard` when there is one): two runs with equal identities write the
    /// same bytes.
    pub fn identity_toml(&self) -> Result<String, DatasetError> {
        Self {
            threads: None,
            output: None,
            ..self.clone()
        }
        .to_toml()
    }
}

/// `threads` may be at most this many per core of the machine.
pub const THREADS_PER_CORE: usize = 4;

/// Most worker threads a config may ask for: [`THREADS_PER_CORE`] × the cores available.
pub fn max_threads() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get()) * THREADS_PER_CORE
}

/// Largest magnitude any number of the `[scenario]` table may have.
pub const MAX_DISTRIBUTION_NUMBER: f64 = 1e6;

/// The `[scenario]` table's numbers, whatever its fields: each finite and within
/// ±[`MAX_DISTRIBUTION_NUMBER`], and every two-number range `[lo, hi]` with `lo <= hi`.
fn check_distribution_numbers(
    scenario: &cgd_scenario::DistributionConfig,
) -> Result<(), (String, String)> {
    let value = serde_json::to_value(scenario).map_err(|e| (String::new(), e.to_string()))?;
    let Some(fields) = value.as_object() else {
        return Ok(());
    };
    for (field, v) in fields {
        let numbers: Vec<Option<f64>> = match v {
            serde_json::Value::Array(items) => items.iter().map(|x| x.as_f64()).collect(),
            serde_json::Value::Number(n) => vec![n.as_f64()],
            // a non-finite number serialises as null
            serde_json::Value::Null => vec![None],
            _ => continue,
        };
        for x in &numbers {
            match x {
                Some(x) if x.abs() <= MAX_DISTRIBUTION_NUMBER => {}
                Some(x) => {
                    return Err((
                        field.clone(),
                        format!("{x:e}: out of range (at most {MAX_DISTRIBUTION_NUMBER:e})"),
                    ))
                }
                None => return Err((field.clone(), "must be finite".into())),
            }
        }
        if let [Some(lo), Some(hi)] = numbers[..] {
            if lo > hi {
                return Err((
                    field.clone(),
                    format!("the range [{lo}, {hi}] is reversed: write [low, high]"),
                ));
            }
        }
    }
    Ok(())
}

/// Reading a part from a config identity lives here, beside the config it parses (the
/// shard module, which the config uses, stays free of it).
impl DatasetPart {
    /// The part a config identity (`config_toml`) describes. An identity this build cannot
    /// parse (an older config layout) is its own whole data set, `fallback_name` of
    /// `fallback_scenarios`.
    pub fn from_identity(text: &str, fallback_name: &str, fallback_scenarios: usize) -> Self {
        match DatasetConfig::parse(text, "config_toml") {
            Ok(config) => {
                let comments: String = text
                    .lines()
                    .filter(|l| l.starts_with('#'))
                    .map(|l| format!("{l}\n"))
                    .collect();
                let whole = DatasetConfig {
                    shard: None,
                    ..config.clone()
                };
                let set_identity = match whole.identity_toml() {
                    Ok(t) => format!("{t}{comments}"),
                    Err(_) => text.to_string(),
                };
                Self {
                    name: config.name,
                    set_identity,
                    scenarios: config.scenarios,
                    shard: config.shard,
                }
            }
            Err(_) => Self {
                name: fallback_name.to_string(),
                set_identity: text.to_string(),
                scenarios: fallback_scenarios,
                shard: None,
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    proptest::proptest! {
        #![proptest_config(proptest::test_runner::Config::with_cases(256))]
        /// Random mutations of the shipped data-set config never panic: each is accepted
        /// (and then valid) or refused with one line naming the file.
        #[test]
        fn mutated_dataset_configs_are_accepted_or_refused(
            operations in proptest::collection::vec((proptest::prelude::any::<usize>(), 0u8..6, proptest::prelude::any::<u8>()), 1..6),
        ) {
            let text = include_str!("../../../configs/dataset.toml");
            let mutated = cgd_io::mutate(text, &operations);
            match DatasetConfig::parse(&mutated, "m.toml") {
                Ok(config) => proptest::prop_assert!(config.validate("m.toml").is_ok()),
                Err(e) => {
                    let e = e.to_string();
                    proptest::prop_assert!(e.starts_with("m.toml"), "{}", e);
                    proptest::prop_assert_eq!(e.lines().count(), 1, "{}", e);
                }
            }
        }
    }

    #[test]
    fn reversed_ranges_and_absurd_numbers_are_refused_by_name() {
        let base = "name = \"r\"\nscenarios = 2\n[scenario]\n";
        for (line, field) in [
            ("goal_distance_m = [4.0, 2.0]", "scenario.goal_distance_m"),
            ("obstacle_side_m = 1e308", "scenario.obstacle_side_m"),
            ("trefoil_period_s = inf", "scenario.trefoil_period_s"),
            (
                "obstacle_fraction = [0.5, nan]",
                "scenario.obstacle_fraction",
            ),
        ] {
            let e = DatasetConfig::parse(&format!("{base}{line}\n"), "r.toml")
                .unwrap_err()
                .to_string();
            assert!(e.contains(field), "{line}: {e}");
        }
    }

    #[test]
    fn defaults_round_trip_through_toml() {
        let config = DatasetConfig::default();
        let text = config.to_toml().unwrap();
        let back = DatasetConfig::parse(&text, "x.toml").unwrap();
        assert_eq!(back, config);
        assert_eq!(config.output_path(), PathBuf::from("datasets/train.mcap"));
        assert_eq!(
            config.partial_path(),
            PathBuf::from("datasets/train.mcap.partial")
        );
    }

    #[test]
    fn partial_config_takes_defaults() {
        let config = DatasetConfig::parse(
            "name = \"tight\"\ndistribution = \"ood-tight\"\nscenarios = 5\n[scenario]\ntight_factor = 0.4\n",
            "x.toml",
        )
        .unwrap();
        assert_eq!(config.distribution, Distribution::OodTight);
        assert_eq!(config.scenarios, 5);
        assert_eq!(config.scenario.tight_factor, 0.4);
        assert_eq!(config.scenario.goal_distance_m, [2.0, 4.0]);
        assert_eq!(config.expert, ExpertConfig::default());
    }

    #[test]
    fn unknown_keys_are_refused_with_file_and_field() {
        for (text, field) in [
            ("scenarioz = 3\n", "scenarioz"),
            ("[scenario]\ngoal_distance = [1.0, 2.0]\n", "goal_distance"),
            ("[expert]\nmax_mode = 3\n", "max_mode"),
            // the violation tolerances are fixed, not settings; a weight must be a sane number
            ("[expert.cost]\ndense_tolerance = 1e9\n", "dense_tolerance"),
            (
                "[expert.cost]\ntime_weight = nan\n",
                "expert.cost.time_weight",
            ),
            (
                "[expert.cost]\ngoal_weight = 1e300\n",
                "expert.cost.goal_weight",
            ),
        ] {
            match DatasetConfig::parse(text, "conf/data.toml") {
                Err(e @ DatasetError::Toml(_)) => {
                    let message = e.to_string();
                    assert!(message.starts_with("conf/data.toml"), "{message}");
                    assert_eq!(message.lines().count(), 1, "{message}");
                    assert!(message.contains(field), "{message}");
                }
                other => panic!("expected a config error for {field}, got {other:?}"),
            }
        }
        let err = DatasetConfig::parse("distribution = \"ood\"\n", "d.toml").unwrap_err();
        assert!(err.to_string().contains("distribution"), "{err}");
    }

    #[test]
    fn bad_values_name_the_field() {
        for (text, field) in [
            ("scenarios = 0\n", "scenarios"),
            ("threads = 0\n", "threads"),
            ("threads = 100000\n", "threads"),
            ("name = \"a/b\"\n", "name"),
            ("[expert]\nmax_modes = 0\n", "expert.max_modes"),
        ] {
            match DatasetConfig::parse(text, "d.toml") {
                Err(DatasetError::InvalidConfig { path, field: f, .. }) => {
                    assert_eq!(path, "d.toml");
                    assert_eq!(f, field);
                }
                other => panic!("expected invalid {field}, got {other:?}"),
            }
        }
    }

    #[test]
    fn a_shard_is_part_of_the_identity_and_of_the_file_name() {
        let whole =
            DatasetConfig::parse("name = \"id-train\"\nscenarios = 10\n", "d.toml").unwrap();
        let shard = DatasetConfig::parse(
            "name = \"id-train\"\nscenarios = 10\nshard = \"1/4\"\n",
            "d.toml",
        )
        .unwrap();
        assert_eq!(shard.shard, Some(Shard::new(1, 4).unwrap()));
        assert_eq!(whole.scenario_range(), 0..10);
        assert_eq!(shard.scenario_range(), 2..5);
        assert_eq!(
            shard.output_path(),
            PathBuf::from("datasets/id-train.shard-1-of-4.mcap")
        );
        assert_eq!(
            shard.partial_path(),
            PathBuf::from("datasets/id-train.shard-1-of-4.mcap.partial")
        );
        assert_eq!(shard.whole_output_path(), whole.output_path());
        // the whole data set's identity has no shard line (files made before shards match)
        let identity = whole.identity_toml().unwrap();
        assert!(!identity.contains("shard"), "{identity}");
        let shard_identity = shard.identity_toml().unwrap();
        assert!(
            shard_identity.contains("shard = \"1/4\""),
            "{shard_identity}"
        );
        assert_eq!(
            DatasetConfig::parse(&shard_identity, "x").unwrap().shard,
            shard.shard
        );
        for (line, wanted) in [
            ("shard = \"4/4\"", "K must be less than N"),
            ("shard = \"0/0\"", "N must be at least 1"),
            ("shard = \"1-4\"", "is not K/N"),
            ("shard = 3", "shard"),
            ("shard = \"0/11\"", "at most the number of scenarios"),
        ] {
            let e = DatasetConfig::parse(&format!("scenarios = 10\n{line}\n"), "d.toml")
                .unwrap_err()
                .to_string();
            assert!(
                e.starts_with("d.toml") && e.contains("shard"),
                "{line}: {e}"
            );
            assert!(e.contains(wanted), "{line}: {e}");
            assert_eq!(e.lines().count(), 1, "{e}");
        }
    }

    /// Each line of a queries file holds exactly one scenario: a line holding two is refused
    /// naming the file and the line, never read as its first.
    #[test]
    fn a_queries_line_holding_two_scenarios_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("queries.jsonl");
        let s = cgd_scenario::DistributionConfig::default()
            .sample(Distribution::Id, 3)
            .unwrap();
        let line = serde_json::to_string(&cgd_scenario::ScenarioJson::from_scenario(&s)).unwrap();
        let config = DatasetConfig {
            distribution: Distribution::Flight,
            queries: Some(path.clone()),
            scenarios: 1,
            ..Default::default()
        };
        std::fs::write(&path, format!("{line}\n{line}\n")).unwrap();
        assert_eq!(config.load_queries().unwrap().unwrap().0.len(), 2);
        std::fs::write(&path, format!("{line}\n{line} {line}\n")).unwrap();
        let e = config.load_queries().unwrap_err().to_string();
        assert!(
            e.contains("queries.jsonl:2") && e.contains("trailing characters"),
            "{e}"
        );
        assert_eq!(e.lines().count(), 1, "{e}");
    }

    #[test]
    fn identity_ignores_threads_and_output() {
        let a = DatasetConfig {
            threads: Some(3),
            output: Some(PathBuf::from("elsewhere.mcap")),
            ..Default::default()
        };
        let b = DatasetConfig::default();
        assert_eq!(a.identity_toml().unwrap(), b.identity_toml().unwrap());
        let c = DatasetConfig {
            seed: 1,
            ..Default::default()
        };
        assert_ne!(c.identity_toml().unwrap(), b.identity_toml().unwrap());
    }
}
