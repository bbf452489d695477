//! Every committed corpus entry (`fuzz/corpus/TARGET/*`) and every fixed finding
//! (`fuzz/regressions/TARGET/*`) runs through its target without
//! a panic. Fails if a target has no corpus or its reader accepts none of it,
//! so a lost corpus, or a reader that refuses everything, cannot pass as a
//! clean replay.

use std::path::Path;

use empose_fuzz_targets::TARGETS;

fn entries(dir: &Path) -> Vec<std::path::PathBuf> {
    let Ok(read) = std::fs::read_dir(dir) else { return Vec::new() };
    let mut files: Vec<_> = read.filter_map(|e| e.ok()).map(|e| e.path()).filter(|p| p.is_file()).collect();
    files.sort();
    files
}

#[test]
fn every_corpus_entry_replays_without_a_panic() {
    let fuzz = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fuzz");
    for (name, target) in TARGETS {
        let corpus = entries(&fuzz.join("corpus").join(name));
        assert!(corpus.len() >= 2, "fuzz/corpus/{name} holds {} entries; expected the committed corpus", corpus.len());
        let mut accepted = 0;
        for path in corpus.iter().chain(&entries(&fuzz.join("regressions").join(name))) {
            let data = std::fs::read(path).unwrap();
            match std::panic::catch_unwind(|| target(&data)) {
                Ok(ok) => accepted += usize::from(ok),
                Err(cause) => {
                    let message = cause.downcast_ref::<String>().cloned().unwrap_or_default();
                    panic!("{name}: {} panics: {message}", path.display());
                }
            }
        }
        assert!(accepted > 0, "{name}: the reader accepts none of the {} corpus entries", corpus.len());
    }
}

#[test]
fn every_target_has_a_libfuzzer_entry_point() {
    let fuzz = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fuzz");
    let manifest = std::fs::read_to_string(fuzz.join("Cargo.toml")).unwrap();
    for (name, _) in TARGETS {
        let source = std::fs::read_to_string(fuzz.join("fuzz_targets").join(format!("{name}.rs")))
            .unwrap_or_else(|e| panic!("fuzz/fuzz_targets/{name}.rs: {e}"));
        assert!(
            source.contains(&format!("empose_fuzz_targets::{name}(")),
            "fuzz/fuzz_targets/{name}.rs must call the shared body"
        );
        assert!(manifest.contains(&format!("name = \"{name}\"")), "fuzz/Cargo.toml lacks [[bin]] {name}");
    }
}
