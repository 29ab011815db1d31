//! Reading a data set: every whole scenario message (a truncated file is recovered up to its
//! last whole message), the `cgd.dataset` metadata record, and the file's SHA-256.

use std::collections::BTreeMap;
use std::path::Path;

use cgd_scenario::Distribution;

use crate::config::DatasetConfig;
use crate::record::CONFIG_KEY;
use crate::record::{
    ScenarioMessage, ScenarioRecord, DEMONSTRATIONS_TOPIC, SCHEMA_NAME, SCHEMA_VERSION,
};
use crate::shard::DatasetPart;
use crate::DatasetError;

/// Name of the metadata record written when a data set is complete.
pub const METADATA_NAME: &str = "cgd.dataset";

/// The `cgd.dataset` metadata record of a complete data set.
#[derive(Clone, Debug, PartialEq)]
pub struct DatasetMetadata {
    pub name: String,
    pub distribution: Distribution,
    /// The generating config, as TOML text.
    pub config_toml: String,
    pub seed: u64,
    pub scenarios: usize,
    pub solved: usize,
    pub infeasible: usize,
    pub demonstrations: usize,
    /// Version of `cgd-dataset` that wrote the file.
    pub crate_version: String,
    pub schema_version: u32,
}

impl DatasetMetadata {
    /// The key–value pairs of the MCAP metadata record.
    pub fn to_map(&self) -> BTreeMap<String, String> {
        [
            ("name", self.name.clone()),
            ("distribution", self.distribution.name().to_string()),
            ("config_toml", self.config_toml.clone()),
            ("seed", self.seed.to_string()),
            ("scenarios", self.scenarios.to_string()),
            ("solved", self.solved.to_string()),
            ("infeasible", self.infeasible.to_string()),
            ("demonstrations", self.demonstrations.to_string()),
            ("crate_version", self.crate_version.clone()),
            ("schema_name", SCHEMA_NAME.to_string()),
            ("schema_version", self.schema_version.to_string()),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect()
    }

    /// Parses the metadata record; `source` names the file in errors.
    pub fn from_map(map: &BTreeMap<String, String>, source: &str) -> Result<Self, DatasetError> {
        let get = |key: &str| {
            map.get(key).ok_or_else(|| DatasetError::Record {
                path: source.to_string(),
                field: format!("{METADATA_NAME}.{key}"),
                reason: "missing".into(),
            })
        };
        fn number<T: std::str::FromStr>(
            text: &str,
            key: &str,
            source: &str,
        ) -> Result<T, DatasetError>
        where
            T::Err: std::fmt::Display,
        {
            text.parse().map_err(|e: T::Err| DatasetError::Record {
                path: source.to_string(),
                field: format!("{METADATA_NAME}.{key}"),
                reason: format!("`{text}`: {e}"),
            })
        }
        let schema_version: u32 = number(get("schema_version")?, "schema_version", source)?;
        if schema_version > SCHEMA_VERSION {
            return Err(DatasetError::NewerSchema {
                path: source.to_string(),
                found: schema_version as u64,
                supported: SCHEMA_VERSION,
            });
        }
        let distribution_text = get("distribution")?;
        let distribution: Distribution =
            distribution_text
                .parse()
                .map_err(|reason: String| DatasetError::Record {
                    path: source.to_string(),
                    field: format!("{METADATA_NAME}.distribution"),
                    reason,
                })?;
        Ok(Self {
            name: get("name")?.clone(),
            distribution,
            config_toml: get("config_toml")?.clone(),
            seed: number(get("seed")?, "seed", source)?,
            scenarios: number(get("scenarios")?, "scenarios", source)?,
            solved: number(get("solved")?, "solved", source)?,
            infeasible: number(get("infeasible")?, "infeasible", source)?,
            demonstrations: number(get("demonstrations")?, "demonstrations", source)?,
            crate_version: get("crate_version")?.clone(),
            schema_version,
        })
    }

    /// The generating config, parsed from `config_toml`.
    pub fn config(&self) -> Result<DatasetConfig, DatasetError> {
        DatasetConfig::parse(&self.config_toml, &format!("{METADATA_NAME}.config_toml"))
    }

    /// Whether the file was made with the config whose identity TOML is `identity`: the same
    /// text, or a config that reads back to it. A stored config this version cannot read (a
    /// field renamed or dropped since it was written) is another config, not an error: the
    /// expert (or whatever the field set) has changed since.
    pub fn made_with(&self, identity: &str) -> bool {
        self.config_toml == identity
            || self
                .config()
                .and_then(|config| config.identity_toml())
                .is_ok_and(|stored| stored == identity)
    }
}

/// A data set read back.
#[derive(Clone, Debug, PartialEq)]
pub struct Dataset {
    /// Present when the file was finished (the record is written last).
    pub metadata: Option<DatasetMetadata>,
    /// In index order.
    pub records: Vec<ScenarioRecord>,
    /// The file ended in the middle of a record: `records` holds every whole message before.
    pub truncated: bool,
    /// The generating config's identity that its `/demonstrations` channel records (the
    /// metadata's `config_toml` of a finished file); `None` when no message was written.
    pub identity_toml: Option<String>,
}

impl Dataset {
    /// Which data set, and which of its scenarios, this file holds: from its metadata, else
    /// (an unfinished file) its channel's identity; `None` when it records neither.
    pub fn part(&self) -> Option<DatasetPart> {
        let (identity, name, scenarios) = match (&self.metadata, &self.identity_toml) {
            (Some(m), _) => (&m.config_toml, m.name.as_str(), m.scenarios),
            (None, Some(identity)) => (identity, "?", self.records.len()),
            (None, None) => return None,
        };
        Some(DatasetPart::from_identity(identity, name, scenarios))
    }
}

/// One whole `/demonstrations` message of a file, with its raw bytes and its channel's
/// metadata.
pub(crate) struct RawScenarioMessage {
    pub bytes: Vec<u8>,
    pub message: ScenarioMessage,
    pub channel_metadata: BTreeMap<String, String>,
}

/// What a linear pass over a (possibly truncated) data-set file finds.
pub(crate) struct Scan {
    pub messages: Vec<RawScenarioMessage>,
    pub metadata: Option<DatasetMetadata>,
    pub truncated: bool,
}

fn mcap_error(source: &str, e: mcap::McapError) -> DatasetError {
    DatasetError::Mcap {
        path: source.to_string(),
        message: e.to_string(),
    }
}

/// Reads every whole message and the metadata of `bytes`; `source` names the file. With
/// `lenient`, any read error (not only the end of a truncated file) ends the pass as a
/// truncation.
pub(crate) fn scan(bytes: &[u8], source: &str, lenient: bool) -> Result<Scan, DatasetError> {
    if !bytes.starts_with(mcap::MAGIC) {
        if lenient || (bytes.len() < mcap::MAGIC.len() && mcap::MAGIC.starts_with(bytes)) {
            return Ok(Scan {
                messages: Vec::new(),
                metadata: None,
                truncated: true,
            });
        }
        return Err(DatasetError::NotMcap {
            path: source.to_string(),
        });
    }
    let mut truncated = false;
    let mut messages = Vec::new();
    let stream = mcap::MessageStream::new(bytes).map_err(|e| mcap_error(source, e))?;
    for message in stream {
        let message = match message {
            Ok(m) => m,
            Err(mcap::McapError::UnexpectedEof) => {
                truncated = true;
                break;
            }
            Err(_) if lenient => {
                truncated = true;
                break;
            }
            Err(e) => return Err(mcap_error(source, e)),
        };
        if message.channel.topic != DEMONSTRATIONS_TOPIC {
            continue;
        }
        let schema_name = message
            .channel
            .schema
            .as_ref()
            .map(|s| s.name.clone())
            .unwrap_or_default();
        if schema_name != SCHEMA_NAME {
            return Err(DatasetError::ForeignSchema {
                path: source.to_string(),
                found: schema_name,
            });
        }
        let parsed = ScenarioMessage::parse(&message.data, source)?;
        messages.push(RawScenarioMessage {
            bytes: message.data.into_owned(),
            message: parsed,
            channel_metadata: message.channel.metadata.clone(),
        });
    }
    let mut metadata = None;
    let records = mcap::read::LinearReader::new(bytes).map_err(|e| mcap_error(source, e))?;
    for record in records {
        match record {
            Ok(mcap::records::Record::Metadata(m)) if m.name == METADATA_NAME => {
                metadata = Some(DatasetMetadata::from_map(&m.metadata, source)?);
            }
            Ok(_) => {}
            Err(_) => break,
        }
    }
    Ok(Scan {
        messages,
        metadata,
        truncated,
    })
}

/// Most bytes a data set file may have (16 GiB).
pub const MAX_DATASET_BYTES: u64 = 16 << 30;

/// Reads a data set. A truncated file gives every whole scenario before the cut
/// (`truncated = true`); a missing file, a file that is not an MCAP, one whose
/// `/demonstrations` schema is foreign, or one written with a newer schema version is refused
/// naming the file.
pub fn read_dataset(path: &Path) -> Result<Dataset, DatasetError> {
    let source = path.display().to_string();
    // a regular file of at most 16 GiB: a device (/dev/zero) or a FIFO is refused at once
    let bytes = cgd_io::read_limited(path, MAX_DATASET_BYTES).map_err(|e| DatasetError::Io {
        path: source.clone(),
        source: e,
    })?;
    let scan = scan(&bytes, &source, false)?;
    if scan.messages.is_empty() && scan.metadata.is_none() && !scan.truncated {
        return Err(DatasetError::NotADataset {
            path: source,
            reason: format!("no `{DEMONSTRATIONS_TOPIC}` message and no `{METADATA_NAME}` record"),
        });
    }
    let records = scan
        .messages
        .iter()
        .map(|m| m.message.to_record(&source))
        .collect::<Result<Vec<_>, _>>()?;
    let identity_toml = scan
        .messages
        .first()
        .and_then(|m| m.channel_metadata.get(CONFIG_KEY).cloned());
    Ok(Dataset {
        metadata: scan.metadata,
        records,
        truncated: scan.truncated,
        identity_toml,
    })
}

/// SHA-256 of a file, lower-case hex (checkpoints record which data set trained them).
pub fn file_hash(path: &Path) -> Result<String, DatasetError> {
    cgd_io::sha256_file(path).map_err(|e| DatasetError::Io {
        path: path.display().to_string(),
        source: e,
    })
}
