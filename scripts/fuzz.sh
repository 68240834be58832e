#!/usr/bin/env bash
# Runs every cargo-fuzz target for a set time (default 600 s each), one after
# another, from seed corpora made of the project's own files. Needs the
# nightly toolchain and cargo-fuzz (`cargo install cargo-fuzz`).
#
#   scripts/fuzz.sh [SECONDS] [TARGET...]
#
# A crash leaves its input in fuzz/artifacts/TARGET/ and stops that target;
# the script goes on with the next and exits 1 at the end. Each crash found
# becomes a regression test (tests/fuzz_regressions.rs).
set -uo pipefail
cd "$(dirname "$0")/.."
secs=${1:-600}
shift || true
targets=("$@")
if [ ${#targets[@]} -eq 0 ]; then
  targets=(recording cdr model_file parquet_table cell_file manifest msg_decode msg_path rosbag1 db3)
fi
seed() { # target files...
  local d="fuzz/corpus/$1"; shift
  mkdir -p "$d"
  for f in "$@"; do [ -f "$f" ] && cp -n "$f" "$d/seed_$(basename "$f")"; done
}
seed recording datasets/paper-cell/A/trial_01/*.mcap datasets/paper-cell/B/trial_11/*.mcap \
  datasets/recorded-cell/A/trial_11.record/*.mcap \
  tests/fixtures/interop/*.mcap tests/fixtures/interop/rosbags_*/*.mcap
seed model_file tests/fixtures/model-v1.json tests/fixtures/golden/model-v1.json
seed parquet_table tests/fixtures/golden/*.parquet
seed cell_file datasets/paper-cell/cell.toml tests/fixtures/golden/cell-v0.toml
seed manifest datasets/paper-cell/manifest.toml tests/fixtures/golden/manifest-v1.toml
seed rosbag1 tests/fixtures/formats/ros1/*.bag
seed db3 tests/fixtures/formats/humble/*/*.db3 tests/fixtures/formats/db3/*/*.db3
seed msg_path scripts/fuzz_seeds/paths/*
# msg_decode seeds: a definition, NUL, a payload (see the target)
mkdir -p fuzz/corpus/msg_decode fuzz/corpus/msg_path
for f in msgs/*/msg/*.msg; do
  [ -f "fuzz/corpus/msg_decode/seed_$(basename "$f")" ] || { cat "$f"; printf '\0\0\1\0\0\5\0\0\0'; } > "fuzz/corpus/msg_decode/seed_$(basename "$f")"
done
mkdir -p fuzz/corpus/cdr
cargo +nightly fuzz build -O || exit 1
failed=0
for t in "${targets[@]}"; do
  echo "== $t for ${secs}s"
  if ! cargo +nightly fuzz run -O "$t" "fuzz/corpus/$t" -- \
      -max_total_time="$secs" -max_len=131072 -rss_limit_mb=2048 -timeout=20 \
      -print_final_stats=1 2>&1 | tee "fuzz/$t.log" | grep -E "^(#[0-9]+ +DONE|==|SUMMARY|stat::number_of_executed_units|stat::peak_rss_mb|Done )|panicked|ERROR"; then
    :
  fi
  if grep -qE "^SUMMARY|panicked|ERROR: libFuzzer" "fuzz/$t.log"; then
    echo "!! $t found a crash: see fuzz/$t.log and fuzz/artifacts/$t/"
    failed=1
  fi
done
exit $failed
