#!/usr/bin/env bash
# Minimises fuzz/corpus/<target> the way the committed corpus was minimised (docs/fuzzing.md):
# the named files (seeds and crash reproducers: any name that is not a 40-digit SHA-1) are
# kept as they are, and of the fuzzer's finds (named by their SHA-1) only a set that covers
# the edges the named files miss is kept (libFuzzer's set-cover merge, hit counts ignored). Plain `cargo fuzz cmin` would also work but renames
# the seeds to hashes and keeps one file per hit-count bucket, several times as many files.
# Usage: fuzz/cmin.sh <target>   (nightly toolchain; CARGO_TARGET_DIR honoured)
set -euo pipefail
t="$1"
cd "$(dirname "$0")"
cargo +nightly fuzz build "$t"
bin="${CARGO_TARGET_DIR:-target}/x86_64-unknown-linux-gnu/release/$t"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
mkdir "$work/out"
for f in "corpus/$t"/*; do
  basename "$f" | grep -qE '^[0-9a-f]{40}$' || cp "$f" "$work/out/"
done
"$bin" -rss_limit_mb=2048 -use_counters=0 -set_cover_merge=1 "$work/out" "corpus/$t"
rm -rf "corpus/$t"
cp -r "$work/out" "corpus/$t"
echo "corpus/$t: $(ls "corpus/$t" | wc -l) files, $(du -sb "corpus/$t" | cut -f1) bytes"
