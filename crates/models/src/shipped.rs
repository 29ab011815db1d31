//! The shipped checkpoints compiled into the binary: for each of `checkpoints/ddpm`, `mlp`,
//! `ddpm-flight` and `mlp-flight`, its `checkpoint.json`, `envelope.json` and inference weights
//! (2.4 MB together; the training weights, optimiser state and loss plots stay on disk), so
//! that `cgd` and the Python package plan without the repository. Their weights are checked
//! against the SHA-256 their `checkpoint.json` records on every load, as a directory's are
//! (`CheckpointSource`), and the tests below tie this table to the folders.

/// One shipped checkpoint, as compiled in.
#[derive(Debug, PartialEq, Eq, Hash)]
pub struct ShippedCheckpoint {
    /// Its short name, the folder's name under `checkpoints/`.
    pub name: &'static str,
    /// The text of its `checkpoint.json`.
    pub checkpoint_json: &'static str,
    /// The text of its `envelope.json`.
    pub envelope_json: &'static str,
    /// The file name of its inference weights (`files.inference_weights`).
    pub inference_weights_file: &'static str,
    /// The bytes of its inference weights.
    pub inference_weights: &'static [u8],
}

impl ShippedCheckpoint {
    /// The bytes of one of its files by name (`checkpoint.json`, `envelope.json` or the
    /// inference weights); `None` for a file not compiled in.
    pub fn file(&self, name: &str) -> Option<&'static [u8]> {
        match name {
            crate::checkpoint::CHECKPOINT_FILE => Some(self.checkpoint_json.as_bytes()),
            crate::checkpoint::ENVELOPE_FILE => Some(self.envelope_json.as_bytes()),
            n if n == self.inference_weights_file => Some(self.inference_weights),
            _ => None,
        }
    }
}

macro_rules! shipped {
    ($name:literal, $weights:literal) => {
        ShippedCheckpoint {
            name: $name,
            checkpoint_json: include_str!(concat!(
                "../../../checkpoints/",
                $name,
                "/checkpoint.json"
            )),
            envelope_json: include_str!(concat!("../../../checkpoints/", $name, "/envelope.json")),
            inference_weights_file: $weights,
            inference_weights: include_bytes!(concat!(
                "../../../checkpoints/",
                $name,
                "/",
                $weights
            )),
        }
    };
}

/// Every shipped checkpoint. The flight students are here too (1.2 MB of the 2.4) because
/// the shipped simulation configs (`configs/sim/*.toml`) fly them.
pub static SHIPPED: [ShippedCheckpoint; 4] = [
    shipped!("ddpm", "inference-e0110.bpk"),
    shipped!("mlp", "inference-e0300.bpk"),
    shipped!("ddpm-flight", "inference-e0050.bpk"),
    shipped!("mlp-flight", "inference-e0300.bpk"),
];

/// The shipped checkpoint called `name`, if there is one.
pub fn shipped(name: &str) -> Option<&'static ShippedCheckpoint> {
    SHIPPED.iter().find(|s| s.name == name)
}

/// The shipped names, comma-separated, for messages.
pub fn shipped_names() -> String {
    SHIPPED
        .iter()
        .map(|s| s.name)
        .collect::<Vec<_>>()
        .join(", ")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::checkpoint::parse_checkpoint_meta;
    use std::path::Path;

    fn checkpoints_dir() -> std::path::PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../checkpoints")
    }

    /// A checkpoint retrained into `checkpoints/NAME` names new weight files in its
    /// checkpoint.json: the table must follow it, or the old file would stay compiled in.
    #[test]
    fn the_table_names_the_weights_each_checkpoint_json_names_with_their_hash() {
        for s in &SHIPPED {
            let meta =
                parse_checkpoint_meta(s.checkpoint_json, Path::new("checkpoint.json")).unwrap();
            assert_eq!(
                meta.files.inference_weights, s.inference_weights_file,
                "{}",
                s.name
            );
            let recorded = meta.files.sha256.get(s.inference_weights_file);
            assert_eq!(
                recorded,
                Some(&cgd_io::sha256_bytes(s.inference_weights)),
                "{}: the compiled-in weights differ from the SHA-256 checkpoint.json records",
                s.name
            );
        }
    }

    /// Every folder of `checkpoints/` that holds a checkpoint is compiled in, and nothing else.
    #[test]
    fn every_shipped_folder_is_compiled_in() {
        let mut on_disk: Vec<String> = std::fs::read_dir(checkpoints_dir())
            .unwrap()
            .filter_map(|e| e.ok())
            .filter(|e| e.path().join(crate::checkpoint::CHECKPOINT_FILE).is_file())
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .collect();
        on_disk.sort();
        let mut compiled: Vec<String> = SHIPPED.iter().map(|s| s.name.to_string()).collect();
        compiled.sort();
        assert_eq!(on_disk, compiled);
        assert_eq!(shipped_names(), "ddpm, mlp, ddpm-flight, mlp-flight");
        assert!(shipped("nope").is_none());
    }
}
