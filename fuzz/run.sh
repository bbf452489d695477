#!/usr/bin/env bash
# Runs fuzz targets (default: all) for RUNS executions each (default 1,000,000)
# in two lanes, one per core, growing fuzz/corpus/TARGET:
#     fuzz/run.sh [RUNS [TARGET...]]
# then `fuzz/run.sh cmin` minimises every corpus before it is committed. Needs a
# nightly toolchain and cargo-fuzz (`cargo install cargo-fuzz`). Findings land in
# fuzz/artifacts/TARGET/; once fixed, copy them to fuzz/regressions/TARGET/,
# which the replay test (crates/empose-fuzz-targets) runs under `cargo test`
# with every corpus entry.
#
# Without AddressSanitizer (-s none): the code under test forbids `unsafe` or
# keeps it to bounds-checked slices, and what is sought is panics, aborts, hangs
# and runaway allocation, which libFuzzer sees without it at three times the speed.
# With debug assertions and overflow checks (-a), as the replay test runs.
set -euo pipefail
cd "$(dirname "$0")"
all=(npz_recording checkpoint_weights npz_body_model npz_clip npz_amass json_manifest checkpoint_config toml_placement toml_map toml_limits toml_subject toml_profile bvh prior stream_packet stream_record)
log="${FUZZ_LOG:-/tmp/empose-fuzz}"
mkdir -p "$log"
cargo +nightly fuzz build -O -a -s none
if [ "${1:-}" = cmin ]; then
    for t in "${all[@]}"; do
        cargo +nightly fuzz cmin -O -a -s none "$t" > "$log/$t.cmin.log" 2>&1
        echo "$t: $(ls "corpus/$t" | wc -l) entries after cmin"
    done
    exit 0
fi
runs="${1:-1000000}"
shift || true
if [ $# -gt 0 ]; then targets=("$@"); else targets=("${all[@]}"); fi
lane() {
    for t in "$@"; do
        # The binary directly: `cargo fuzz run` would rebuild from a tree being edited.
        target/x86_64-unknown-linux-gnu/release/"$t" -artifact_prefix="artifacts/$t/" -runs="$runs" \
            -rss_limit_mb=4096 -timeout=20 "corpus/$t" > "$log/$t.log" 2>&1 \
            || { echo "$t: FINDING (see $log/$t.log)"; continue; }
        echo "$t: $(grep -E '^#[0-9]+[[:space:]]+DONE' "$log/$t.log" | tail -n 1)"
    done
}
mkdir -p "${targets[@]/#/artifacts/}"
even=() odd=()
for i in "${!targets[@]}"; do
    if (( i % 2 == 0 )); then even+=("${targets[$i]}"); else odd+=("${targets[$i]}"); fi
done
lane "${even[@]}" &
[ ${#odd[@]} -gt 0 ] && lane "${odd[@]}" &
wait
