#!/usr/bin/env bash
# The main job on the bundled samples, end to end, every step a forgevla command:
#   the server trains the instruction classifier on the public seed set (samples/seed) and initialises
#   the global policy; each of the three sites (ROS1 bags, ROS2 sqlite3, ROS2 mcap; 3 tasks each)
#   inspects and ingests its logs, annotates them with the classifier and trains local rounds; the
#   server aggregates each round (pipelines/federation.sh); every round's global model gets a few
#   rollouts and the final one more; a table sums it up (annotation accuracy per site, losses and
#   success per round, the final success rate).
# Usage: pipelines/demo.sh [OUT]   (default OUT: build/demo; a re-run resumes and skips what is done)
# Settings (environment): ROUNDS (10), EPOCHS (1, local epochs per round),
# PRETRAIN_EPOCHS (20, the server's warm start on the seed set), EVAL_EPISODES (5 per task),
# ROUND_EVAL (1 rollout per task for each round's model), CLASSIFIER_EPOCHS (20), THREADS (torch threads
# per command; default: one per core), AGGREGATE (the server's options, "--strategy forgevla --seed-set
# samples/seed": the adaptive aggregation, then 2 epochs of the server's own training on the seed set).
set -euo pipefail
if [[ "${1:-}" == "-h" || "${1:-}" == "--help" ]]; then
  awk 'NR > 1 && /^#/ { sub(/^# ?/, ""); print; next } NR > 1 { exit }' "$0"; exit 0
fi
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
out="$(mkdir -p "${1:-$repo/build/demo}" && cd "${1:-$repo/build/demo}" && pwd)"
# the recipe (pipelines/experiments/RESULTS.md, "The recipe on the demo's data"): a warm start on the seed
# set, short local rounds, each site keeping its optimiser state, adaptive aggregation, and the server
# training each aggregate on the seed set it holds
rounds="${ROUNDS:-10}" epochs="${EPOCHS:-1}" pretrain="${PRETRAIN_EPOCHS:-20}"
aggregate="${AGGREGATE:---strategy forgevla --seed-set $repo/samples/seed}"
eval_episodes="${EVAL_EPISODES:-5}" round_eval="${ROUND_EVAL:-1}"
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
    --out global/global-0000.pt --classifier classifier.pt --pretrain-epochs "$pretrain" ${threads[@]+"${threads[@]}"}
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
local=(--epochs "$epochs" --lr-encoder 1e-3 --lr-decoder 1e-3 --warmup-steps 20 --optimizer-state .forgevla/optimizer.pt)
step "pipelines/federation.sh --rounds $rounds --aggregate \"$aggregate\" server ${sites[*]/#/sites/} -- ${local[*]}"
run "$repo/pipelines/federation.sh" --rounds "$rounds" --labels-name labels.json --aggregate "$aggregate" "$server" \
  "${sites[@]/#/$out/sites/}" -- "${local[@]}" ${threads[@]+"${threads[@]}"}

# --- a few rollouts of every round's global model (1 per task by default), so the table shows it learn
step "server: forgevla evaluate global-NNNN.pt -n $round_eval, every round"
for ckpt in "$server"/global/global-[0-9][0-9][0-9][0-9].pt; do
  name="$(basename "$ckpt" .pt)"
  [[ -f "$server/eval-rounds/$name.json" ]] && continue
  run forgevla -q evaluate "$ckpt" --suite tabletop-reach --tasks 0,1,2,3,4,5,6,7,8 --episodes-per-task "$round_eval" \
    --seed 1 --out "$server/eval-rounds/$name.json" > /dev/null
done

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
rounds = out / "server" / "eval-rounds"
def success(name):
    path = rounds / f"{name}.json"
    if not path.is_file():
        return "-"
    ev = json.loads(path.read_text())
    return f"{sum(t['successes'] for t in ev['per_task'])}/{ev['episodes']}"
print(f"{'round':<6} " + " ".join(f"{s:>10}" for s in sites) + f" {'mean':>10}   (local task loss)  {'success':>8}")
print(f"{0:<6} " + " ".join(f"{'':>10}" for s in sites) + f" {'':>10}   {'':>16}  {success('global-0000'):>8}")
reports = sorted((out / "server" / "global").glob("global-[0-9][0-9][0-9][0-9].json"))
for path in reports:
    rep = json.loads(path.read_text())
    loss = {c["client"]: c["metrics"]["task_loss"] for c in rep["clients"]}
    n = {c["client"]: c["num_samples"] for c in rep["clients"]}
    mean = sum(loss[c] * n[c] for c in loss) / sum(n.values())
    print(f"{rep['round']:<6} " + " ".join(f"{loss.get(s, float('nan')):>10.4f}" for s in sites) + f" {mean:>10.4f}"
          f"   {'':>16}  {success(path.stem):>8}")
ev = json.loads((out / "server" / "eval.json").read_text())
pk = ", ".join(f"Pass@{k} {v:.2f}" for k, v in ev["pass_at_k"].items())
print()
print(f"final checkpoint {Path(ev['policy']).name}: success rate {100 * ev['success_rate']:.1f}% "
      f"({ev['episodes']} episodes, tasks 0-8), {pk}")
PY
