//! Data sets past one machine: shard K of N ([`Shard`], written `"K/N"`) of a data set, and
//! putting shards back together for training ([`expand_dataset_paths`] for globs of shard
//! files, [`order_dataset_parts`] to check that the files given hold every scenario of each
//! data set exactly once).
//!
//! Shard `K` of `N` of a data set of `n` scenarios holds the scenario indices
//! `⌊K·n/N⌋ ≤ i < ⌊(K+1)·n/N⌋`: contiguous blocks, disjoint, which together are `0..n`. Each
//! scenario keeps its index in the whole data set, so its seed (or its line of a queries file)
//! and its message are those of the unsharded run, byte for byte. A shard's config identity
//! (the `config_toml` of its metadata) holds `shard = "K/N"`, so a resumed or finished shard is
//! never mistaken for another shard or for the whole data set.

use std::collections::HashMap;
use std::fmt;
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use serde::{Deserialize, Deserializer, Serialize, Serializer};

use crate::DatasetError;

/// Shard `index` of `count` (`index < count`), numbered from 0.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Shard {
    pub index: u32,
    pub count: u32,
}

impl Shard {
    /// Shard `index` of `count`; the reason is the text of the error.
    pub fn new(index: u32, count: u32) -> Result<Self, String> {
        if count == 0 {
            return Err(format!("`{index}/{count}`: N must be at least 1"));
        }
        if index >= count {
            return Err(format!(
                "`{index}/{count}`: K must be less than N (the shards of N are numbered 0 to N-1)"
            ));
        }
        Ok(Self { index, count })
    }

    /// The scenario indices of this shard in a data set of `scenarios`:
    /// `⌊K·n/N⌋..⌊(K+1)·n/N⌋`.
    pub fn scenario_range(&self, scenarios: usize) -> Range<u64> {
        let n = scenarios as u128;
        let bound = |k: u32| (k as u128 * n / self.count as u128) as u64;
        bound(self.index)..bound(self.index + 1)
    }

    /// Refuses more shards than scenarios (a shard would be empty).
    pub fn fits(&self, scenarios: usize) -> Result<(), String> {
        if self.count as usize > scenarios {
            return Err(format!(
                "{} shards of {scenarios} scenarios: N must be at most the number of scenarios \
                 (`scenarios`), so that no shard is empty",
                self.count
            ));
        }
        Ok(())
    }

    /// What a shard adds to its data set's file name: `shard-K-of-N`.
    pub fn file_tag(&self) -> String {
        format!("shard-{}-of-{}", self.index, self.count)
    }
}

impl fmt::Display for Shard {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

impl FromStr for Shard {
    type Err = String;

    /// `"K/N"`: two decimal integers, K below N.
    fn from_str(text: &str) -> Result<Self, String> {
        let malformed = || format!("`{text}` is not K/N (shard K of N, K from 0 to N-1), e.g. 0/4");
        let (k, n) = text.trim().split_once('/').ok_or_else(malformed)?;
        let number = |part: &str| -> Result<u32, String> {
            if part.is_empty() || !part.bytes().all(|b| b.is_ascii_digit()) {
                return Err(malformed());
            }
            part.parse::<u32>()
                .map_err(|_| format!("`{text}`: {part} is too large (at most {})", u32::MAX))
        };
        Self::new(number(k)?, number(n)?)
    }
}

impl Serialize for Shard {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.serialize_str(&self.to_string())
    }
}

impl<'de> Deserialize<'de> for Shard {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        let text = String::deserialize(deserializer)?;
        text.parse().map_err(serde::de::Error::custom)
    }
}

/// Scenario indices for a message, both ends included: `scenario 3`, `scenarios 3-4`.
pub fn describe_range(range: &Range<u64>) -> String {
    match range.end.saturating_sub(range.start) {
        0 => "no scenario".to_string(),
        1 => format!("scenario {}", range.start),
        _ => format!("scenarios {}-{}", range.start, range.end - 1),
    }
}

/// `path` with `.shard-K-of-N` before its `.mcap` extension (or at its end when it has
/// another one): `datasets/id-train.mcap` → `datasets/id-train.shard-1-of-4.mcap`.
pub fn shard_path(path: &Path, shard: Shard) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tagged = match name.strip_suffix(".mcap") {
        Some(stem) => format!("{stem}.{}.mcap", shard.file_tag()),
        None => format!("{name}.{}", shard.file_tag()),
    };
    path.with_file_name(tagged)
}

/// Whether a `datasets` entry is a glob pattern rather than a file name.
fn is_pattern(entry: &str) -> bool {
    entry.contains(['*', '?', '['])
}

/// The files a list of data-set entries names: a plain path stays as it is (even if it does not
/// exist: the reader names it), a glob pattern (`*`, `?`, `[…]`) becomes the files it matches,
/// in lexicographic order. A pattern that matches no file, or is malformed, is refused.
pub fn expand_dataset_paths(entries: &[PathBuf]) -> Result<Vec<PathBuf>, DatasetError> {
    let mut files = Vec::new();
    for entry in entries {
        let text = entry.to_string_lossy();
        if !is_pattern(&text) {
            files.push(entry.clone());
            continue;
        }
        let matches = glob::glob(&text).map_err(|e| DatasetError::Pattern {
            pattern: text.to_string(),
            reason: e.to_string(),
        })?;
        let mut matched = Vec::new();
        for m in matches {
            matched.push(m.map_err(|e| DatasetError::Io {
                path: e.path().display().to_string(),
                source: std::io::Error::new(e.error().kind(), e.error().to_string()),
            })?);
        }
        if matched.is_empty() {
            return Err(DatasetError::Pattern {
                pattern: text.to_string(),
                reason: "matches no file; generate the shards first (`cgd generate --config \
                         CONFIG --shard K/N` for each K)"
                    .into(),
            });
        }
        matched.sort();
        files.extend(matched);
    }
    Ok(files)
}

/// Which scenarios of which data set one file says it holds, from its config identity.
#[derive(Clone, Debug, PartialEq)]
pub struct DatasetPart {
    /// The data set's name (`name` of its config).
    pub name: String,
    /// The identity of the whole data set: the config without its shard, with any comment
    /// lines (a flight data set's queries hash). Files of one data set have the same.
    pub set_identity: String,
    /// Scenarios of the whole data set (`scenarios` of its config).
    pub scenarios: usize,
    /// The shard this file is; `None` for a whole data set.
    pub shard: Option<Shard>,
}

impl DatasetPart {
    /// The scenario indices this file holds.
    pub fn scenario_range(&self) -> Range<u64> {
        match self.shard {
            Some(shard) => shard.scenario_range(self.scenarios),
            None => 0..self.scenarios as u64,
        }
    }
}

/// Checks that `parts` (each a file's shown path and what it holds) give every data set whole:
/// for each data set (files with one [`DatasetPart::set_identity`]) their scenario ranges tile
/// `0..n` with no gap and no overlap (a missing shard, a shard given twice, a shard beside its
/// whole data set, or shards of one data set for different N that overlap are refused, naming
/// the files or the shards). Returns the order to read them in: each data set at the place of
/// its first file, its files in scenario order, so that shards train exactly as the unsharded
/// file would.
pub fn order_dataset_parts(parts: &[(String, DatasetPart)]) -> Result<Vec<usize>, DatasetError> {
    let mut groups: Vec<Vec<usize>> = Vec::new();
    let mut group_of: HashMap<&str, usize> = HashMap::new();
    for (i, (_, part)) in parts.iter().enumerate() {
        let g = *group_of
            .entry(part.set_identity.as_str())
            .or_insert_with(|| {
                groups.push(Vec::new());
                groups.len() - 1
            });
        groups[g].push(i);
    }
    let mut order = Vec::with_capacity(parts.len());
    for mut members in groups {
        members.sort_by_key(|&i| {
            let r = parts[i].1.scenario_range();
            (r.start, r.end)
        });
        let first = &parts[members[0]].1;
        let n = first.scenarios as u64;
        let mut covered_to = 0u64;
        let mut last_holder: Option<usize> = None;
        let mut gaps: Vec<Range<u64>> = Vec::new();
        for &i in &members {
            let range = parts[i].1.scenario_range();
            if range.start < covered_to {
                let second = &parts[i].0;
                let holder = last_holder.map_or("", |h| parts[h].0.as_str());
                let overlap = format!(
                    "{} of data set `{}`",
                    describe_range(&(range.start..covered_to.min(range.end))),
                    first.name
                );
                return Err(DatasetError::ShardSet(if holder == second {
                    format!("{second} is given twice ({overlap}); name each file once")
                } else {
                    format!(
                        "{second} and {holder} both hold {overlap}; give each shard once, and a data set either whole or as shards"
                    )
                }));
            }
            if range.start > covered_to {
                gaps.push(covered_to..range.start);
            }
            covered_to = range.end;
            last_holder = Some(i);
        }
        if covered_to < n {
            gaps.push(covered_to..n);
        }
        if !gaps.is_empty() {
            return Err(DatasetError::ShardSet(format!(
                "data set `{}` ({} scenarios) is incomplete: {}; generate what is missing \
                 (`cgd generate --config CONFIG --shard K/N`) and name it too",
                first.name,
                first.scenarios,
                describe_gaps(&members, parts, &gaps)
            )));
        }
        order.extend(members);
    }
    Ok(order)
}

/// The missing shards by number when every file of the data set is a shard of one N, else the
/// missing scenario ranges.
fn describe_gaps(
    members: &[usize],
    parts: &[(String, DatasetPart)],
    gaps: &[Range<u64>],
) -> String {
    let counts: Vec<Option<u32>> = members
        .iter()
        .map(|&i| parts[i].1.shard.map(|s| s.count))
        .collect();
    if let Some(Some(count)) = counts.first().copied() {
        if counts.iter().all(|c| *c == Some(count)) {
            let scenarios = parts[members[0]].1.scenarios;
            let present: Vec<u32> = members
                .iter()
                .filter_map(|&i| parts[i].1.shard.map(|s| s.index))
                .collect();
            let missing: Vec<String> = (0..count)
                .filter(|k| !present.contains(k))
                .filter_map(|k| Shard::new(k, count).ok())
                .filter(|s| !s.scenario_range(scenarios).is_empty())
                .map(|s| s.to_string())
                .collect();
            let noun = if missing.len() == 1 {
                "shard"
            } else {
                "shards"
            };
            return format!("{noun} {} missing", missing.join(", "));
        }
    }
    let ranges: Vec<String> = gaps.iter().map(describe_range).collect();
    format!("{} missing", ranges.join(", "))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn part(name: &str, scenarios: usize, shard: Option<Shard>) -> DatasetPart {
        DatasetPart {
            name: name.into(),
            set_identity: format!("name = \"{name}\"\nscenarios = {scenarios}\n"),
            scenarios,
            shard,
        }
    }

    fn shards(name: &str, scenarios: usize, count: u32) -> Vec<(String, DatasetPart)> {
        (0..count)
            .map(|k| {
                let s = Shard::new(k, count).unwrap();
                (
                    format!("{name}.{}.mcap", s.file_tag()),
                    part(name, scenarios, Some(s)),
                )
            })
            .collect()
    }

    proptest! {
        /// The shards of any N tile 0..n: contiguous, disjoint, in shard order, none empty
        /// when N ≤ n, and their sizes differ by at most one.
        #[test]
        fn shards_tile_the_scenarios(n in 1usize..5000, count in 1u32..200) {
            let mut next = 0u64;
            let mut sizes = Vec::new();
            for k in 0..count {
                let r = Shard::new(k, count).unwrap().scenario_range(n);
                prop_assert_eq!(r.start, next);
                next = r.end;
                sizes.push(r.end - r.start);
            }
            prop_assert_eq!(next, n as u64);
            let (lo, hi) = (sizes.iter().min().unwrap(), sizes.iter().max().unwrap());
            prop_assert!(hi - lo <= 1);
            prop_assert_eq!(*lo > 0, count as usize <= n);
            prop_assert_eq!(Shard::new(0, count).unwrap().fits(n).is_ok(), count as usize <= n);
        }

        /// "K/N" round-trips through its text for every valid pair.
        #[test]
        fn shard_text_round_trips(k in 0u32..10_000, extra in 1u32..10_000) {
            let shard = Shard::new(k, k + extra).unwrap();
            prop_assert_eq!(shard.to_string().parse::<Shard>().unwrap(), shard);
        }

        /// Any order of a whole set of shards is accepted and read in scenario order; the set
        /// with one shard left out, or one given twice, is refused naming that shard.
        #[test]
        fn a_whole_set_in_any_order_is_accepted_and_a_gap_or_a_repeat_refused(
            n in 1usize..300, count in 1u32..12, rotate in 0usize..12, drop in 0u32..12,
        ) {
            let count = count.min(n as u32);
            let mut set = shards("a", n, count);
            let rotate = rotate % set.len();
            set.rotate_left(rotate);
            let order = order_dataset_parts(&set).unwrap();
            let starts: Vec<u64> = order.iter().map(|&i| set[i].1.scenario_range().start).collect();
            let mut sorted = starts.clone();
            sorted.sort();
            prop_assert_eq!(starts, sorted);

            let drop = drop % count;
            let dropped = format!("shard-{drop}-of-{count}");
            let without: Vec<_> = set.iter().filter(|(p, _)| !p.contains(&dropped)).cloned().collect();
            if without.is_empty() {
                // the only shard: nothing left to train on is the caller's refusal
                prop_assert!(order_dataset_parts(&without).unwrap().is_empty());
            } else {
                let e = order_dataset_parts(&without).unwrap_err().to_string();
                prop_assert!(e.contains(&format!("shard {drop}/{count} missing")), "{}", e);
            }
            let mut twice = set.clone();
            let repeated = twice.iter().find(|(p, _)| p.contains(&dropped)).unwrap().clone();
            twice.push(repeated);
            let e = order_dataset_parts(&twice).unwrap_err().to_string();
            prop_assert!(e.contains(&dropped) && e.contains("twice"), "{}", e);
        }
    }

    #[test]
    fn malformed_and_out_of_range_shards_are_refused() {
        for (text, wanted) in [
            ("4/4", "K must be less than N"),
            ("7/3", "K must be less than N"),
            ("0/0", "N must be at least 1"),
            ("1", "is not K/N"),
            ("", "is not K/N"),
            ("a/4", "is not K/N"),
            ("1/b", "is not K/N"),
            ("-1/4", "is not K/N"),
            ("1/+4", "is not K/N"),
            ("1/4/2", "is not K/N"),
            ("1.5/4", "is not K/N"),
            ("1 / 4", "is not K/N"),
            ("0/99999999999", "too large"),
        ] {
            let e = text.parse::<Shard>().unwrap_err();
            assert!(e.contains(wanted), "{text}: {e}");
            assert_eq!(e.lines().count(), 1, "{e}");
        }
        assert_eq!(
            " 2/5 ".parse::<Shard>().unwrap(),
            Shard { index: 2, count: 5 }
        );
        assert_eq!(describe_range(&(3..4)), "scenario 3");
        assert_eq!(describe_range(&(3..5)), "scenarios 3-4");
        let e = Shard::new(0, 6).unwrap().fits(5).unwrap_err();
        assert!(e.contains("at most the number of scenarios"), "{e}");
    }

    #[test]
    fn shard_files_are_named_after_the_data_set() {
        let s = Shard::new(1, 4).unwrap();
        assert_eq!(
            shard_path(Path::new("datasets/id-train.mcap"), s),
            PathBuf::from("datasets/id-train.shard-1-of-4.mcap")
        );
        assert_eq!(
            shard_path(Path::new("out/data"), s),
            PathBuf::from("out/data.shard-1-of-4")
        );
    }

    #[test]
    fn whole_sets_overlaps_and_mixed_shard_counts() {
        // two different data sets, each whole, keep their places; shards gather at the first
        let mut parts = vec![("b.mcap".to_string(), part("b", 5, None))];
        parts.extend(shards("a", 10, 3));
        parts.swap(1, 3);
        let order = order_dataset_parts(&parts).unwrap();
        assert_eq!(order[0], 0);
        let names: Vec<&str> = order[1..].iter().map(|&i| parts[i].0.as_str()).collect();
        assert_eq!(
            names,
            [
                "a.shard-0-of-3.mcap",
                "a.shard-1-of-3.mcap",
                "a.shard-2-of-3.mcap"
            ]
        );
        // the whole file beside one of its shards overlaps
        let mut both = shards("a", 10, 2);
        both.push(("a.mcap".into(), part("a", 10, None)));
        let e = order_dataset_parts(&both).unwrap_err().to_string();
        assert!(e.contains("a.mcap") && e.contains("data set `a`"), "{e}");
        // shards of one data set for different N fit when they tile: 0/2 + 2/4 + 3/4
        let mut mixed = vec![(
            "a.shard-0-of-2.mcap".to_string(),
            part("a", 8, Some(Shard::new(0, 2).unwrap())),
        )];
        mixed.extend(shards("a", 8, 4).into_iter().skip(2));
        assert_eq!(order_dataset_parts(&mixed).unwrap().len(), 3);
        // ... and are refused by range when they do not
        mixed.remove(1);
        let e = order_dataset_parts(&mixed).unwrap_err().to_string();
        assert!(e.contains("scenarios 4-5 missing"), "{e}");
        // a different seed is another data set: its shards do not complete this one's
        let mut other = shards("a", 10, 2);
        other[1].1.set_identity.push_str("seed = 3\n");
        let e = order_dataset_parts(&other).unwrap_err().to_string();
        assert!(e.contains("shard 1/2 missing"), "{e}");
    }

    #[test]
    fn globs_expand_in_order_and_an_empty_match_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        for k in [2, 0, 1, 10] {
            std::fs::write(dir.path().join(format!("d.shard-{k}-of-11.mcap")), b"").unwrap();
        }
        std::fs::write(dir.path().join("d.shard-3-of-11.mcap.partial"), b"").unwrap();
        let pattern = dir.path().join("d.shard-*-of-11.mcap");
        let plain = dir.path().join("absent.mcap");
        let files = expand_dataset_paths(&[plain.clone(), pattern.clone()]).unwrap();
        assert_eq!(files.len(), 5);
        assert_eq!(files[0], plain, "a plain name is kept even when absent");
        let names: Vec<String> = files[1..]
            .iter()
            .map(|f| f.file_name().unwrap().to_string_lossy().into_owned())
            .collect();
        assert_eq!(
            names,
            [
                "d.shard-0-of-11.mcap",
                "d.shard-1-of-11.mcap",
                "d.shard-10-of-11.mcap",
                "d.shard-2-of-11.mcap"
            ]
        );
        let none = dir.path().join("e.shard-*-of-4.mcap");
        let e = expand_dataset_paths(&[none]).unwrap_err().to_string();
        assert!(
            e.contains("e.shard-*-of-4.mcap") && e.contains("matches no file"),
            "{e}"
        );
        let bad = dir.path().join("d.shard-[-of-4.mcap");
        let e = expand_dataset_paths(&[bad]).unwrap_err().to_string();
        assert!(e.contains("d.shard-[-of-4.mcap"), "{e}");
        assert_eq!(e.lines().count(), 1);
    }
}
