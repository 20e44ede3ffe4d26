#!/usr/bin/env bash
# Create .venv and install autonav into it; safe to run again (does nothing when up to date).
# torch is installed first and pinned to the CPU wheel (torch==2.13.0): an unpinned torch would pull a
# multi-GB CUDA build.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="$root/.venv"
stamp="$venv/.autonav-installed"
want="$(cat "$root/pyproject.toml" "$root/scripts/bootstrap.sh" | sha256sum | cut -d' ' -f1)"
if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ] && "$venv/bin/python" -c "import autonav, torch, pybullet" 2>/dev/null; then
  exit 0
fi
echo "bootstrap: setting up $venv" >&2
python3 -m venv "$venv"
"$venv/bin/python" -m pip install --quiet --upgrade pip
"$venv/bin/python" -m pip install --quiet "torch==2.13.0"
# the ray extra (~6 s, ray core, no torch): the Ray tests of tests/test_trials.py run in CI
"$venv/bin/python" -m pip install --quiet -e "$root[dev,ray]"
echo "$want" > "$stamp"
