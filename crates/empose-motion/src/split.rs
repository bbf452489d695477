//! A deterministic train / validation / test split of clips by file name,
//! stratified by content type.
//!
//! Each clip's split comes from a 64-bit FNV-1a hash of its file name (80 / 10 /
//! 10), so it never depends on which other files exist. Then, per content type
//! with at least three clips, a split left empty takes the clip with the highest
//! hash from the split that holds the most of that type (training on a tie), so
//! every content type appears in every split: a held-out split never takes a
//! type's last training clip, which would leave a motion that training never
//! sees (CMU subject 1's three playground takes did so before 2026-12-24).

use serde::{Deserialize, Serialize};

/// Which part of the data a clip belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    /// Training.
    Train,
    /// Validation.
    Validation,
    /// Test.
    Test,
}

impl Split {
    /// The name used in manifests and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Self::Train => "train",
            Self::Validation => "validation",
            Self::Test => "test",
        }
    }
}

impl std::fmt::Display for Split {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Split {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        [Self::Train, Self::Validation, Self::Test]
            .into_iter()
            .find(|x| x.name() == s)
            .ok_or_else(|| format!("split '{s}': expected train, validation or test"))
    }
}

/// 64-bit FNV-1a.
pub fn name_hash(name: &str) -> u64 {
    name.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3))
}

fn by_hash(h: u64) -> Split {
    match h % 100 {
        0..=79 => Split::Train,
        80..=89 => Split::Validation,
        _ => Split::Test,
    }
}

/// The content type of a clip from its file name: Bandai Namco's
/// `dataset-N_<content>_<style>_<take>` gives `<content>`; CMU's `SSS_TT`
/// (subject, trial) gives `subject-SSS` (a CMU subject's trials share a theme);
/// other names give "all".
pub fn content_of(file_name: &str) -> String {
    let stem = file_name.split('.').next().unwrap_or(file_name);
    let parts: Vec<&str> = stem.split('_').collect();
    let digits = |s: &str| !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit());
    if parts.len() == 4 && parts[0].starts_with("dataset-") {
        parts[1].to_string()
    } else if parts.len() == 2 && digits(parts[0]) && digits(parts[1]) {
        format!("subject-{}", parts[0])
    } else {
        "all".to_string()
    }
}

/// How [`assign`] splits, as the manifest states it.
pub const RULE: &str = "per dataset: FNV-1a hash of the source file name: 80/10/10, then every content type with 3+ clips gets a train, a validation and a test clip";

/// Splits for clips given as (file name, content type).
pub fn assign(clips: &[(String, String)]) -> Vec<Split> {
    let hashes: Vec<u64> = clips.iter().map(|(n, _)| name_hash(n)).collect();
    let mut splits: Vec<Split> = hashes.iter().map(|&h| by_hash(h)).collect();
    let mut contents: Vec<&String> = clips.iter().map(|(_, c)| c).collect();
    contents.sort();
    contents.dedup();
    for content in contents {
        let members: Vec<usize> = (0..clips.len()).filter(|&i| &clips[i].1 == content).collect();
        if members.len() < 3 {
            continue;
        }
        for want in [Split::Train, Split::Validation, Split::Test] {
            let count = |s: Split| members.iter().filter(|&&i| splits[i] == s).count();
            if count(want) > 0 {
                continue;
            }
            // Three or more clips and an empty split: the fullest holds two or more.
            let from = [Split::Train, Split::Validation, Split::Test]
                .into_iter()
                .max_by_key(|&s| (count(s), s == Split::Train))
                .expect("three splits");
            let given = members.iter().copied().filter(|&i| splits[i] == from);
            if let Some(i) = given.max_by_key(|&i| (hashes[i], clips[i].0.clone())) {
                splits[i] = want;
            }
        }
    }
    splits
}
