#!/usr/bin/env bash
# One site's round: annotate the site's logs (resumable: only new logs are classified), train one local
# round from the current global checkpoint, and put the update where the server collects it.
# Usage: pipelines/site-round.sh [--logs DIR] [--triplets DIR] [--global PATH] [--client NAME]
#                                [--labels FILE] SITE_DIR UPLOAD_DIR [-- LOCAL-ROUND OPTIONS...]
#   SITE_DIR    the site's folder; its forgevla.toml maps the log topics ([ingest]), names the
#               classifier ([annotate] classifier) and the global checkpoint ([federation] global)
#   UPLOAD_DIR  the update goes to UPLOAD_DIR/round-NNNN/CLIENT.pt (NNNN: the global round)
#   --logs DIR (default SITE_DIR/logs), --triplets DIR (default SITE_DIR/triplets), --labels FILE:
#   true tasks, to report the annotation accuracy; options after -- go to `forgevla local-round`.
# Example: pipelines/site-round.sh sites/site-a server/updates -- --epochs 2
# A re-run after a crash continues: annotation resumes, and a round already uploaded is skipped.
set -euo pipefail
usage() { awk 'NR > 1 && /^#/ { sub(/^# ?/, ""); print; next } NR > 1 { exit }' "$0"; }
die() { echo "site-round: $*" >&2; exit 1; }
logs="" triplets="" global="" client="" labels="" args=() extra=()
while [[ $# -gt 0 ]]; do
  case "$1" in
    -h|--help) usage; exit 0 ;;
    --logs) logs="$2"; shift 2 ;;
    --triplets) triplets="$2"; shift 2 ;;
    --global) global="$2"; shift 2 ;;
    --client) client="$2"; shift 2 ;;
    --labels) labels="$2"; shift 2 ;;
    --) shift; extra=("$@"); break ;;
    -*) usage >&2; die "unknown option $1" ;;
    *) args+=("$1"); shift ;;
  esac
done
[[ ${#args[@]} -eq 2 ]] || { usage >&2; exit 2; }
abs() { (mkdir -p "$1" && cd "$1" && pwd); }
site="$(cd "${args[0]}" 2>/dev/null && pwd)" || die "${args[0]}: no such site folder"
upload="$(abs "${args[1]}")"
[[ -n "$labels" ]] && labels="$(cd "$(dirname "$labels")" && pwd)/$(basename "$labels")"
[[ -n "$global" ]] && global="$(cd "$(dirname "$global")" && pwd)/$(basename "$global")"
cd "$site"
logs="${logs:-logs}" triplets="${triplets:-triplets}"
step() { local name="$1"; shift; echo "== site-round ($(basename "$site")): $name" >&2; "$@" || die "step '$name' failed: $*"; }

annotate=(forgevla annotate "$logs" --out "$triplets")
[[ -n "$labels" ]] && annotate+=(--labels "$labels")
step annotate "${annotate[@]}"
round=(forgevla local-round "$triplets" --out "$upload/round-{round}/{client}.pt" --skip-existing)
[[ -n "$global" ]] && round+=(--global "$global")
[[ -n "$client" ]] && round+=(--client "$client")
step local-round "${round[@]}" ${extra[@]+"${extra[@]}"}
