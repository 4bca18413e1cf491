#!/usr/bin/env bash
# N simulated sites and a server on one machine, exchanging files through folders: each round runs
# site-round.sh in every site, then server-round.sh, until the server holds ROUNDS rounds.
# Usage: pipelines/federation.sh [--rounds R] [--labels-name FILE] [--skip-invalid] [--aggregate "OPTIONS"]
#                                SERVER_DIR SITE_DIR... [-- LOCAL-ROUND OPTIONS...]
#   SERVER_DIR   holds global/global-0000.pt (from `forgevla init`); updates/ is filled in here
#   SITE_DIR...  each with logs/ and a forgevla.toml ([ingest], [annotate] classifier,
#                [federation] global = path to SERVER_DIR/global, client)
#   --rounds R         total rounds (default 2; rounds already done are not run again)
#   --labels-name FILE a file in each site folder with the true tasks (accuracy in the annotate report)
#   --skip-invalid     passed to server-round.sh
#   --aggregate "OPTS" options of `forgevla aggregate`, one string (e.g. "--server-opt fedavgm --server-lr 1")
#   --verbose          show every step's output (default: one line per site and one for the server each
#                      round; the steps' output goes to SERVER_DIR/logs/round-NNNN/)
# Example: pipelines/federation.sh --rounds 3 server/ sites/site-a sites/site-b -- --epochs 2
set -euo pipefail
usage() { awk 'NR > 1 && /^#/ { sub(/^# ?/, ""); print; next } NR > 1 { exit }' "$0"; }
die() { echo "federation: $*" >&2; exit 1; }
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
rounds=2 labels="" skip=() args=() extra=() server_opts=() verbose=""
while [[ $# -gt 0 ]]; do
  case "$1" in
    -h|--help) usage; exit 0 ;;
    --rounds) rounds="$2"; shift 2 ;;
    --labels-name) labels="$2"; shift 2 ;;
    --skip-invalid) skip=(--skip-invalid); shift ;;
    --aggregate) read -r -a server_opts <<< "$2"; shift 2 ;;
    --verbose) verbose=1; shift ;;
    --) shift; extra=("$@"); break ;;
    -*) usage >&2; die "unknown option $1" ;;
    *) args+=("$1"); shift ;;
  esac
done
[[ ${#args[@]} -ge 2 ]] || { usage >&2; exit 2; }
server="$(cd "${args[0]}" 2>/dev/null && pwd)" || die "${args[0]}: no such server folder"
sites=("${args[@]:1}")
latest() { local c=("$server"/global/global-[0-9][0-9][0-9][0-9].pt); local r="${c[-1]##*/global-}"; echo $((10#${r%.pt})); }
shopt -s nullglob
[[ -f "$server/global/global-0000.pt" ]] || die "$server/global/global-0000.pt: missing (run forgevla init first)"
# one line per site (annotation, local round) and one for the server, from the round's report
summary() {
  python3 - "$1" "$2" "${sites[@]}" <<'PY'
import json, sys
from pathlib import Path
report, log, sites = json.loads(Path(sys.argv[1]).read_text()), sys.argv[2], sys.argv[3:]
by_client = {c["client"]: c for c in report["clients"]}
for site in sites:
    ann = Path(site) / "triplets" / "annotate-report.json"
    a = json.loads(ann.read_text()) if ann.is_file() else {}
    acc = a.get("accuracy")
    toml = Path(site) / "forgevla.toml"
    name = next((line.split("=", 1)[1].strip().strip('"') for line in toml.read_text().splitlines()
                 if line.strip().startswith("client")), Path(site).name) if toml.is_file() else Path(site).name
    c = by_client.get(name)
    line = f"  {name:<10} {a.get('accepted', 0):>4} episodes annotated" + (f" ({100 * acc:.0f}% right)" if acc is not None else "")
    if c:
        m = c["metrics"]
        line += f", {int(m.get('steps', 0))} steps, task loss {m.get('task_loss', float('nan')):.4f}"
    else:
        line += ", no update aggregated"
    print(line)
ratio, cos = report.get("norm_ratio"), report.get("mean_pairwise_cosine")
print(f"  {'server':<10} round {report['round']}: {len(report['clients'])} update(s), {report['strategy']}"
      f" + {report.get('server_opt', 'sgd')}, |step| {report.get('server_step_norm', float('nan')):.3g}"
      + (f", |result|/|mean| {ratio:.2f}" if ratio is not None else "")
      + (f", mean cosine {cos:.2f}" if cos is not None else "") + f" (logs: {log})")
PY
}
while (( $(latest) < rounds )); do
  r=$(latest)
  logdir="$server/logs/round-$(printf '%04d' "$r")"
  mkdir -p "$logdir"
  echo "== federation: round $((r + 1)) of $rounds" >&2
  for site in "${sites[@]}"; do
    opts=()
    [[ -n "$labels" ]] && opts=(--labels "$site/$labels")
    log="$logdir/$(basename "$site").log"
    if [[ -n "$verbose" ]]; then
      "$here/site-round.sh" ${opts[@]+"${opts[@]}"} "$site" "$server/updates" -- ${extra[@]+"${extra[@]}"} 2>&1 | tee "$log" >&2
      status=${PIPESTATUS[0]}
    else
      status=0
      "$here/site-round.sh" ${opts[@]+"${opts[@]}"} "$site" "$server/updates" -- ${extra[@]+"${extra[@]}"} \
        > "$log" 2>&1 || status=$?
    fi
    [[ $status -eq 0 ]] || { [[ -n "$verbose" ]] || tail -n 20 "$log" >&2; die "site $site failed in round $((r + 1)) (log: $log)"; }
  done
  status=0
  "$here/server-round.sh" ${skip[@]+"${skip[@]}"} "$server" -- ${server_opts[@]+"${server_opts[@]}"} \
    > "$logdir/server.log" 2>&1 || status=$?
  [[ -n "$verbose" ]] && cat "$logdir/server.log" >&2
  [[ $status -eq 0 ]] || { [[ -n "$verbose" ]] || tail -n 20 "$logdir/server.log" >&2; die "server failed in round $((r + 1)) (log: $logdir/server.log)"; }
  summary "$server/global/global-$(printf '%04d' $((r + 1))).json" "$logdir" >&2
done
echo "== federation: $rounds round(s) done; latest checkpoint: $(ls "$server"/global/global-[0-9]*.pt | tail -n1)" >&2
