#!/usr/bin/env bash
# The main job: a small search on the embedded world (searches/quick.yaml -> runs/quick).
# Bootstraps .venv first; re-running continues an interrupted search. Extra arguments go to autonav search.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$root/scripts/bootstrap.sh"
cd "$root"
exec "$root/.venv/bin/autonav" search --config searches/quick.yaml --out runs/quick --resume "$@"
