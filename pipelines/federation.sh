#!/usr/bin/env bash
# N simulated sites and a server on one machine, exchanging files through folders: each round runs
# site-round.sh in every site, then server-round.sh, until the server holds ROUNDS rounds.
# Usage: pipelines/federation.sh [--rounds R] [--labels-name FILE] [--skip-invalid] SERVER_DIR SITE_DIR...
#                                [-- LOCAL-ROUND OPTIONS...]
#   SERVER_DIR   holds global/global-0000.pt (from `forgevla init`); updates/ is filled in here
#   SITE_DIR...  each with logs/ and a forgevla.toml ([ingest], [annotate] classifier,
#                [federation] global = path to SERVER_DIR/global, client)
#   --rounds R         total rounds (default 2; rounds already done are not run again)
#   --labels-name FILE a file in each site folder with the true tasks (accuracy in the annotate report)
#   --skip-invalid     passed to server-round.sh
# Example: pipelines/federation.sh --rounds 3 server/ sites/site-a sites/site-b -- --epochs 2
set -euo pipefail
usage() { awk 'NR > 1 && /^#/ { sub(/^# ?/, ""); print; next } NR > 1 { exit }' "$0"; }
die() { echo "federation: $*" >&2; exit 1; }
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
rounds=2 labels="" skip=() args=() extra=()
while [[ $# -gt 0 ]]; do
  case "$1" in
    -h|--help) usage; exit 0 ;;
    --rounds) rounds="$2"; shift 2 ;;
    --labels-name) labels="$2"; shift 2 ;;
    --skip-invalid) skip=(--skip-invalid); shift ;;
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
while (( $(latest) < rounds )); do
  r=$(latest)
  echo "== federation: round $((r + 1)) of $rounds" >&2
  for site in "${sites[@]}"; do
    opts=()
    [[ -n "$labels" ]] && opts=(--labels "$site/$labels")
    "$here/site-round.sh" ${opts[@]+"${opts[@]}"} "$site" "$server/updates" -- ${extra[@]+"${extra[@]}"} \
      || die "site $site failed in round $((r + 1))"
  done
  "$here/server-round.sh" ${skip[@]+"${skip[@]}"} "$server" >/dev/null || die "server failed in round $((r + 1))"
done
echo "== federation: $rounds round(s) done; latest checkpoint: $(ls "$server"/global/global-[0-9]*.pt | tail -n1)" >&2
