# Shared by demo.sh and test.sh: make .venv if missing and install rfc into it.
# Sourced, not run. Leaves PY pointing at the venv's python.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
if [[ ! -x .venv/bin/python ]]; then
    echo "[rfc] creating .venv"
    python3 -m venv .venv
fi
PY="$ROOT/.venv/bin/python"
stamp=".venv/.rfc-installed"
if [[ ! -f "$stamp" || pyproject.toml -nt "$stamp" ]]; then
    echo "[rfc] installing rfc and its dependencies into .venv"
    "$PY" -m pip install -q --upgrade pip
    "$PY" -m pip install -q -e ".[test,mujoco]"  # the mujoco extra: CI runs tests/test_plants.py
    touch "$stamp"
fi
"$PY" -m rfc.native.build || true  # rfc.native over Pinocchio's C++, cached per source and pin version; if it cannot build, one warning and the Python path
