#!/usr/bin/env bash
# Fails when a dev-dependency changes the features of a dependency that the
# library or binary also uses: then `cargo build --release` and
# `cargo test --release` compile that dependency (and everything above it,
# polars and the crate among them) twice. Fix it by naming the feature in
# Cargo.toml's [dependencies] (see the comment there).
set -euo pipefail
cd "$(dirname "$0")/.."
tree() { cargo tree --locked -e "$1" -f '{p} [{f}]' --prefix none | sed 's/ (\*)//; s/ (proc-macro)//' | sort -u; }
dir=$(mktemp -d)
trap 'rm -rf "$dir"' EXIT
tree normal,build >"$dir/normal"
tree normal,build,dev >"$dir/dev"
python3 - "$dir/normal" "$dir/dev" <<'PY'
import collections, re, sys

def load(path):
    seen = collections.defaultdict(set)
    for line in open(path):
        m = re.match(r"(\S+ v\S+).*\[(.*)\]", line.strip())
        if m:
            seen[m.group(1)].add(m.group(2))
    return seen

normal, dev = load(sys.argv[1]), load(sys.argv[2])
bad = [(k, normal[k], dev.get(k)) for k in sorted(normal) if normal[k] != dev.get(k)]
for k, n, d in bad:
    print(f"{k}: features {sorted(n)} without dev-dependencies, {sorted(d or [])} with them")
if bad:
    sys.exit(1)
print(f"{len(normal)} dependencies: the same features with and without dev-dependencies")
PY
