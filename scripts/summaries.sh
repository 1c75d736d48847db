#!/usr/bin/env bash
# Seeded summaries of the main commands on fig3 and office, timings dropped, one JSON a line:
# run it before and after a change of structure and diff the two files.
#   bash scripts/summaries.sh OUT.jsonl [DIKTIOMETRIC]
set -euo pipefail
out=${1:?usage: summaries.sh OUT.jsonl [DIKTIOMETRIC]}
cli=${2:-.venv/bin/diktiometric}
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
: > "$out"
run() {  # name, then the command's arguments
  local name=$1; shift
  "$cli" "$@" --out "$tmp/$name" > /dev/null
  python3 - "$tmp/$name/summary.json" "$name" >> "$out" <<'PY'
import json, re, sys
timing = re.compile(r"(time|_ms|_s$|wall|per_s|speed)")
def strip(x):
    if isinstance(x, dict):
        return {k: strip(v) for k, v in sorted(x.items()) if not timing.search(k)}
    if isinstance(x, list):
        return [strip(v) for v in x]
    return x
def r(x):
    if isinstance(x, float):
        return float(f"{x:.9g}")
    if isinstance(x, dict):
        return {k: r(v) for k, v in x.items()}
    if isinstance(x, list):
        return [r(v) for v in x]
    return x
print(json.dumps({"run": sys.argv[2], "summary": r(strip(json.load(open(sys.argv[1]))))}, sort_keys=True))
PY
}
for w in fig3 office; do
  run "simulate-$w" simulate --world "$w" --seed 1 --no-figure
  run "features-$w" features --world "$w" --seed 1
  run "match-eval-$w" match-eval --world "$w" --seed 1 --pairs-per-band 20
  run "occupancy-$w" occupancy --world "$w" --seed 1
done
run compare-merge compare-merge --trials 20 --route-trials 2 --feature-trials 2 --seed 0 --worlds fig3 office
echo "wrote $out"
