#!/usr/bin/env bash
# The server's round: aggregate the updates that arrived for the current global checkpoint and publish
# the next one (SERVER_DIR/global/global-NNNN.pt, with its report global-NNNN.json beside it).
# Usage: pipelines/server-round.sh [--skip-invalid] [--min-updates N] SERVER_DIR [-- AGGREGATE OPTIONS...]
#   SERVER_DIR  holds global/ (the checkpoints) and updates/round-NNNN/*.pt (what the sites uploaded)
#   --skip-invalid    aggregate the valid updates and list the others (default: an invalid update stops
#                     the round, nothing is written, exit 1)
#   --min-updates N   refuse a round with fewer updates (default 1)
#   options after -- go to `forgevla aggregate` (e.g. --strategy fedavg, --alpha-ag 0.2).
# Example: pipelines/server-round.sh server/ -- --strategy forgevla
#          pipelines/server-round.sh server/ -- --seed-set server/seed-triplets --server-epochs 2
# Two server rounds at once on one folder are refused (a lock file); a killed run leaves the last
# checkpoint intact and a re-run aggregates again.
set -euo pipefail
usage() { awk 'NR > 1 && /^#/ { sub(/^# ?/, ""); print; next } NR > 1 { exit }' "$0"; }
die() { echo "server-round: $*" >&2; exit 1; }
skip="" min=1 args=() extra=()
while [[ $# -gt 0 ]]; do
  case "$1" in
    -h|--help) usage; exit 0 ;;
    --skip-invalid) skip=1; shift ;;
    --min-updates) min="$2"; shift 2 ;;
    --) shift; extra=("$@"); break ;;
    -*) usage >&2; die "unknown option $1" ;;
    *) args+=("$1"); shift ;;
  esac
done
[[ ${#args[@]} -eq 1 ]] || { usage >&2; exit 2; }
server="$(cd "${args[0]}" 2>/dev/null && pwd)" || die "${args[0]}: no such server folder"
exec 9>>"$server/.server-round.lock"
flock -n 9 || die "$server: another server round is running here (lock $server/.server-round.lock); refused"

shopt -s nullglob
checkpoints=("$server"/global/global-[0-9][0-9][0-9][0-9].pt)
[[ ${#checkpoints[@]} -gt 0 ]] || die "$server/global: no global-NNNN.pt (run forgevla init first)"
current="${checkpoints[-1]}"
round="${current##*/global-}" round="${round%.pt}"
next="$server/global/global-$(printf '%04d' $((10#$round + 1))).pt"
updates=("$server/updates/round-$round"/*.pt)
[[ ${#updates[@]} -ge $min ]] || die "round $((10#$round)): ${#updates[@]} update(s) in $server/updates/round-$round, need $min"
echo "== server-round: aggregate ${#updates[@]} update(s) of round $((10#$round))" >&2
cmd=(forgevla aggregate "${updates[@]}" --global "$current" --out "$next")
[[ -n "$skip" ]] && cmd+=(--skip-invalid)
status=0
"${cmd[@]}" ${extra[@]+"${extra[@]}"} || status=$?
if [[ $status -ne 0 ]]; then
  # with --skip-invalid, aggregate exits 1 after writing the checkpoint when it left updates out
  if [[ -n "$skip" && $status -eq 1 && -f "$next" ]]; then
    echo "server-round: round $((10#$round)): some updates were left out (listed above); published $next" >&2
  else
    die "step 'aggregate' failed (exit $status): ${cmd[*]}"
  fi
fi
echo "$next"
