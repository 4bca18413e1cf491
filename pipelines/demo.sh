#!/usr/bin/env bash
# The main job on the bundled samples, end to end, every step a forgevla command:
#   the server trains the instruction classifier on the public seed set (samples/seed, 1 episode of each
#   of the 10 tasks) and initialises the global policy; each of the three sites (ROS1 bags, ROS2 sqlite3,
#   ROS2 mcap; 30 logs of 3 tasks each, 9 times the seed set together) inspects and ingests its logs,
#   annotates them with the classifier and trains local rounds; the server aggregates each round
#   (pipelines/federation.sh). Beside it the server alone runs the same rounds without any site (its
#   seed-set step only, `forgevla aggregate --seed-set` with no update): what the seed set gives by
#   itself. Every federated round's model gets a few rollouts; both final models get the same rollouts
#   (tasks 0-8, same seeds); a table sums it up (annotation accuracy per site, losses and success per
#   round, then the server-alone and the federated success rates side by side).
# Usage: pipelines/demo.sh [OUT]   (default OUT: build/demo; a re-run resumes and skips what is done)
# Settings (environment): ROUNDS (3), EPOCHS (1, local epochs per round),
# PRETRAIN_EPOCHS (40, the server's warm start on the seed set), EVAL_EPISODES (5 per task),
# EVAL_SEED (0, seeds the final rollouts of both models), ROUND_EVAL (1 rollout per task for each
# round's model; 0: none), CLASSIFIER_EPOCHS (40), THREADS (torch threads per command; default: one per
# core), AGGREGATE (the server's options, "--strategy forgevla --seed-set samples/seed": the adaptive
# aggregation, then 2 epochs of the server's own training on the seed set; the server-alone rounds run
# with the same options).
set -euo pipefail
if [[ "${1:-}" == "-h" || "${1:-}" == "--help" ]]; then
  awk 'NR > 1 && /^#/ { sub(/^# ?/, ""); print; next } NR > 1 { exit }' "$0"; exit 0
fi
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
out="$(mkdir -p "${1:-$repo/build/demo}" && cd "${1:-$repo/build/demo}" && pwd)"
# the recipe (pipelines/experiments/RESULTS.md, "The recipe on the demo's data"): a warm start on the seed
# set, short local rounds, each site keeping its optimiser state, adaptive aggregation, and the server
# training each aggregate on the seed set it holds
rounds="${ROUNDS:-3}" epochs="${EPOCHS:-1}" pretrain="${PRETRAIN_EPOCHS:-40}"
aggregate="${AGGREGATE:---strategy forgevla --seed-set $repo/samples/seed}"
eval_episodes="${EVAL_EPISODES:-5}" round_eval="${ROUND_EVAL:-1}" eval_seed="${EVAL_SEED:-0}"
read -r -a server_opts <<< "$aggregate"
[[ " $aggregate " == *" --seed-set "* ]] \
  || { echo "demo: AGGREGATE must name the seed set (--seed-set DIR): the server-alone rounds train on it" >&2; exit 2; }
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
    --epochs "${CLASSIFIER_EPOCHS:-40}" --plot plots/ ${threads[@]+"${threads[@]}"}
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

# --- the control: the server alone, the same rounds from the same round-0 checkpoint with no site, only its
# seed-set step (the same aggregate options and server epochs as above)
alone="$out/server-alone"
mkdir -p "$alone/global" "$alone/logs"
for f in global-0000.pt global-0000.pt.sha256; do
  [[ -f "$alone/global/$f" ]] || cp "$server/global/$f" "$alone/global/$f"
done
step "server alone: forgevla aggregate $aggregate --global server-alone/global (no update), $rounds rounds"
for ((r = 1; r <= rounds; r++)); do
  ckpt="$alone/global/global-$(printf '%04d' "$r").pt" log="$alone/logs/round-$(printf '%04d' "$r").log"
  [[ -f "$ckpt" ]] && continue
  forgevla aggregate "${server_opts[@]}" --global "$alone/global" --out "$ckpt" > "$log" 2>&1 \
    || { tail -n 20 "$log" >&2; echo "demo: step failed: the server-alone round $r (log: $log)" >&2; exit 1; }
  sed -n 's/^round /  round /p' "$log"
done

# --- a few rollouts of every federated round's global model (1 per task by default), so the table shows it learn
if (( round_eval > 0 )); then
  step "server: forgevla evaluate global-NNNN.pt -n $round_eval, every round"
  for ckpt in "$server"/global/global-[0-9][0-9][0-9][0-9].pt; do
    name="$(basename "$ckpt" .pt)"
    [[ -f "$server/eval-rounds/$name.json" ]] && continue
    run forgevla -q evaluate "$ckpt" --suite tabletop-reach --tasks 0,1,2,3,4,5,6,7,8 --episodes-per-task "$round_eval" \
      --seed 1 --out "$server/eval-rounds/$name.json" > /dev/null
  done
fi

# --- evaluate both final checkpoints in simulation on the tasks the sites hold (0-8), the same episodes
final="$server/global/global-$(printf '%04d' "$rounds").pt" final_alone="$alone/global/global-$(printf '%04d' "$rounds").pt"
# a report of these rollouts already there (a re-run) is kept; one of other settings is redone
same_rollouts() {
  python3 - "$@" 2>/dev/null <<'PY'
import json, sys
report, ckpt, seed, per_task = sys.argv[1:]
r = json.loads(open(report).read())
sys.exit(not (r["policy"] == ckpt and r["seed"] == int(seed) and r["episodes_per_task"] == int(per_task)))
PY
}
for pair in "$final:$server/eval.json" "$final_alone:$alone/eval.json"; do
  ckpt="${pair%%:*}" report="${pair#*:}"
  step "forgevla evaluate ${ckpt#"$out"/} --suite tabletop-reach --tasks 0-8 -n $eval_episodes --seed $eval_seed"
  if [[ -f "$report" ]] && same_rollouts "$report" "$ckpt" "$eval_seed" "$eval_episodes"; then
    echo "  done before: ${report#"$out"/}"
    continue
  fi
  run forgevla evaluate "$ckpt" --suite tabletop-reach --tasks 0,1,2,3,4,5,6,7,8 --episodes-per-task "$eval_episodes" \
    --seed "$eval_seed" --out "$report" > /dev/null
done

# --- the summary
step "summary ($((SECONDS - started)) s)"
python3 - "$out" "$rounds" "$eval_seed" "${sites[@]}" <<'PY'
import json, sys
from pathlib import Path

out, rounds_done, seed, sites = Path(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]), sys.argv[4:]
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
def alone_loss(stem):
    """The server-alone round's task loss on the seed set it trains on."""
    path = out / "server-alone" / "global" / f"{stem}.json"
    return json.loads(path.read_text())["server_refine"]["task_loss"] if path.is_file() else float("nan")


print("local task loss per site and their mean; the server alone's on the seed set; the federated model's success")
print(f"{'round':<6} " + " ".join(f"{s:>10}" for s in sites) + f" {'mean':>10} {'alone':>10}  {'success':>8}")
print(f"{0:<6} " + " ".join(f"{'':>10}" for s in sites) + f" {'':>10} {'':>10}  {success('global-0000'):>8}")
reports = sorted((out / "server" / "global").glob("global-[0-9][0-9][0-9][0-9].json"))
for path in reports:
    rep = json.loads(path.read_text())
    loss = {c["client"]: c["metrics"]["task_loss"] for c in rep["clients"]}
    n = {c["client"]: c["num_samples"] for c in rep["clients"]}
    mean = sum(loss[c] * n[c] for c in loss) / sum(n.values())
    print(f"{rep['round']:<6} " + " ".join(f"{loss.get(s, float('nan')):>10.4f}" for s in sites) + f" {mean:>10.4f}"
          f" {alone_loss(path.stem):>10.4f}  {success(path.stem):>8}")


def wilson(k, n, z=1.96):
    """The 95% Wilson interval of k successes in n rollouts (45 rollouts tell 10 points apart only roughly)."""
    p, d = k / n, 1 + z * z / n
    c, h = (p + z * z / (2 * n)) / d, z * (p * (1 - p) / n + z * z / (4 * n * n)) ** 0.5 / d
    return 100 * max(0.0, c - h), 100 * min(1.0, c + h)


def final(label, folder):
    ev = json.loads((out / folder / "eval.json").read_text())
    k, n = sum(t["successes"] for t in ev["per_task"]), ev["episodes"]
    lo, hi = wilson(k, n)
    pk = ", ".join(f"Pass@{p} {v:.2f}" for p, v in ev["pass_at_k"].items())
    print(f"{label:<30} {100 * ev['success_rate']:5.1f}% ({k}/{n})   95% CI [{lo:.0f}, {hi:.0f}], {pk}"
          f"   ({folder}/global/{Path(ev['policy']).name})")
    return ev["success_rate"]


print()
print(f"final checkpoints, {rounds_done} rounds, the same rollouts (tasks 0-8, evaluate --seed {seed}):")
alone = final("server alone (seed set only):", "server-alone")
fed = final("federated (3 sites + server):", "server")
print(f"{'difference (federated - alone):':<30} {100 * (fed - alone):+5.1f} points")
PY
