#!/usr/bin/env bash
# Run the test suite (bootstraps .venv first). Extra arguments go to pytest.
#   scripts/test.sh           every test (what .ci/run calls)
#   scripts/test.sh --fast    skips the tests marked slow (torchrun, Ray, whole retrains): pytest -m "not slow"
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$root/scripts/bootstrap.sh"
cd "$root"
args=()
for arg in "$@"; do
  if [ "$arg" = "--fast" ]; then args+=(-m "not slow"); else args+=("$arg"); fi
done
exec "$root/.venv/bin/python" -m pytest -q ${args[@]+"${args[@]}"}
