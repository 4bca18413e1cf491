#!/usr/bin/env bash
# The main job on the bundled samples, end to end, every step a forgevla command:
#   the server trains the instruction classifier on the public seed set (samples/seed) and initialises
#   the global policy; each of the three sites (ROS1 bags, ROS2 sqlite3, ROS2 mcap; 3 tasks each)
#   inspects and ingests its logs, annotates them with the classifier and trains local rounds; the
#   server aggregates each round (pipelines/federation.sh); the final checkpoint is rolled out in
#   simulation; a table sums it up (annotation accuracy per site, losses per round, success rate).
# Usage: pipelines/demo.sh [OUT]   (default OUT: build/demo; a re-run resumes and skips what is done)
# Settings (environment): ROUNDS (4), EPOCHS (15, local epochs per round), EVAL_EPISODES (5 per task),
# CLASSIFIER_EPOCHS (20), THREADS (torch threads per command; default: one per core).
set -euo pipefail
if [[ "${1:-}" == "-h" || "${1:-}" == "--help" ]]; then
  awk 'NR > 1 && /^#/ { sub(/^# ?/, ""); print; next } NR > 1 { exit }' "$0"; exit 0
fi
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
out="$(mkdir -p "${1:-$repo/build/demo}" && cd "${1:-$repo/build/demo}" && pwd)"
rounds="${ROUNDS:-4}" epochs="${EPOCHS:-15}" eval_episodes="${EVAL_EPISODES:-5}"
threads=()
[[ -n "${THREADS:-}" ]] && threads=(--workers "$THREADS")
sites=(site-a site-b site-c)
step() { echo; echo "== $*"; }
run() { "$@" || { echo "demo: step failed: $*" >&2; exit 1; }; }
started=$SECONDS

# --- each site: look at the logs, ingest them (the sites' own forgevla.toml maps the topics)
for site in "${sites[@]}"; do
  cd "$repo/samples/sites/$site"
  step "$site: forgevla inspect logs/"
  run forgevla inspect logs/
  step "$site: forgevla ingest logs/ --out $out/$site/episodes"
  run forgevla ingest logs/ --out "$out/$site/episodes"
done

# --- the server: classifier on the public seed set, then the round-0 global checkpoint
server="$out/server"
mkdir -p "$server/global"
cd "$server"
if [[ ! -f classifier.pt ]]; then
  step "server: forgevla train-classifier $repo/samples/seed --out classifier.pt"
  run forgevla train-classifier "$repo/samples/seed" --out classifier.pt --instructions "$repo/samples/instructions.txt" \
    --epochs "${CLASSIFIER_EPOCHS:-20}" --plot plots/ ${threads[@]+"${threads[@]}"}
fi
if [[ ! -f global/global-0000.pt ]]; then
  step "server: forgevla init --seed-set samples/seed --out global/global-0000.pt"
  run forgevla init --instructions "$repo/samples/instructions.txt" --seed-set "$repo/samples/seed" \
    --out global/global-0000.pt --classifier classifier.pt
fi

# --- the site folders the federation runs in: the logs, and a forgevla.toml naming the server's files
for site in "${sites[@]}"; do
  dir="$out/sites/$site"
  mkdir -p "$dir"
  ln -sfn "$repo/samples/sites/$site/logs" "$dir/logs"
  cp "$repo/samples/sites/$site/labels.json" "$dir/labels.json"
  { cat "$repo/samples/sites/$site/forgevla.toml"
    printf '\n[annotate]\nclassifier = "../../server/classifier.pt"\n'
    printf '\n[federation]\nglobal = "../../server/global"\nclient = "%s"\n' "$site"; } > "$dir/forgevla.toml"
done

# --- the rounds: every site annotates and trains, the server aggregates
step "pipelines/federation.sh --rounds $rounds server ${sites[*]/#/sites/} -- --epochs $epochs"
run "$repo/pipelines/federation.sh" --rounds "$rounds" --labels-name labels.json "$server" \
  "${sites[@]/#/$out/sites/}" -- --epochs "$epochs" --lr-encoder 1e-3 --lr-decoder 1e-3 ${threads[@]+"${threads[@]}"}

# --- evaluate the final checkpoint in simulation on the tasks the sites hold (0-8)
final="$(ls "$server"/global/global-[0-9]*.pt | tail -n1)"
step "server: forgevla evaluate ${final#"$out"/} --suite tabletop-reach --tasks 0-8 -n $eval_episodes"
run forgevla evaluate "$final" --suite tabletop-reach --tasks 0,1,2,3,4,5,6,7,8 --episodes-per-task "$eval_episodes" \
  --out "$server/eval.json" > /dev/null

# --- the summary
step "summary ($((SECONDS - started)) s)"
python3 - "$out" "${sites[@]}" <<'PY'
import json, sys
from pathlib import Path

out, sites = Path(sys.argv[1]), sys.argv[2:]
print(f"{'site':<8} {'episodes':>8} {'annotated':>9} {'accuracy':>8}")
for site in sites:
    r = json.loads((out / "sites" / site / "triplets" / "annotate-report.json").read_text())
    acc = r.get("accuracy")
    print(f"{site:<8} {r['episodes']:>8} {r['accepted']:>9} {'-' if acc is None else f'{100 * acc:.1f}%':>8}")
print()
print(f"{'round':<6} " + " ".join(f"{s:>10}" for s in sites) + f" {'mean':>10}   (local task loss)")
reports = sorted((out / "server" / "global").glob("global-[0-9][0-9][0-9][0-9].json"))
for path in reports:
    rep = json.loads(path.read_text())
    loss = {c["client"]: c["metrics"]["task_loss"] for c in rep["clients"]}
    n = {c["client"]: c["num_samples"] for c in rep["clients"]}
    mean = sum(loss[c] * n[c] for c in loss) / sum(n.values())
    print(f"{rep['round']:<6} " + " ".join(f"{loss.get(s, float('nan')):>10.4f}" for s in sites) + f" {mean:>10.4f}")
ev = json.loads((out / "server" / "eval.json").read_text())
pk = ", ".join(f"Pass@{k} {v:.2f}" for k, v in ev["pass_at_k"].items())
print()
print(f"final checkpoint {Path(ev['policy']).name}: success rate {100 * ev['success_rate']:.1f}% "
      f"({ev['episodes']} episodes, tasks 0-8), {pk}")
PY
