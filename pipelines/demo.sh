#!/usr/bin/env bash
# The main job on the bundled samples: inspect each site's logs, ingest them into episodes (each site
# from its own folder, so its forgevla.toml maps the topics), then inspect the episodes and the seed set.
# Usage: pipelines/demo.sh [OUT]   (default OUT: build/demo; re-running resumes and skips what is done)
set -euo pipefail
if [[ "${1:-}" == "-h" || "${1:-}" == "--help" ]]; then sed -n '2,4p' "$0"; exit 0; fi
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
out="$(mkdir -p "${1:-$repo/build/demo}" && cd "${1:-$repo/build/demo}" && pwd)"
step() { echo; echo "== $*"; }
run() { "$@" || { echo "demo: step failed: $*" >&2; exit 1; }; }

for site in site-a site-b site-c; do
  cd "$repo/samples/sites/$site"
  step "$site: forgevla inspect logs/"
  run forgevla inspect logs/
  step "$site: forgevla ingest logs/ --out $out/$site/episodes"
  run forgevla ingest logs/ --out "$out/$site/episodes"
done
cd "$repo"
for ds in "$out"/site-a/episodes "$out"/site-b/episodes "$out"/site-c/episodes "$repo/samples/seed"; do
  step "forgevla inspect ${ds#"$repo"/}"
  run forgevla inspect "$ds"
done
