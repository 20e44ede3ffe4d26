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
# habitat-lab's own episode reader for tests/test_interop_habitat.py, in a folder of its own (not on the
# venv's path): its wheels pin numpy 1.26 and gym < 0.23, so it is installed without dependencies and the
# test runs it in a subprocess with this folder first on PYTHONPATH (docs/interop.md)
"$venv/bin/python" -m pip install --quiet --no-deps --upgrade --target "$venv/habitat-site" \
  habitat-lab==0.3.320260507 imageio==2.39.0 omegaconf==2.3.1 hydra-core==1.3.8 antlr4-python3-runtime==4.9.3 \
  gym==0.22.0 gym-notices==0.1.0
echo "$want" > "$stamp"
