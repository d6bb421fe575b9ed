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
# The stamp records what was installed: this checkout's path (the editable install points at it) and the
# hash of its pyproject.toml. A fresh clone's new mtime alone does not reinstall; a changed pyproject.toml, or a
# .venv installed for another checkout, does (so one .venv shared by two checkouts is repointed each time:
# give each checkout its own .venv).
stamp=".venv/.rfc-installed"
want="$ROOT $(sha256sum pyproject.toml | cut -d' ' -f1)"
if [[ ! -f "$stamp" || "$(cat "$stamp")" != "$want" ]]; then
    echo "[rfc] installing rfc and its dependencies into .venv"
    "$PY" -m pip install -q --upgrade pip
    "$PY" -m pip install -q -e ".[test,mujoco]"  # the mujoco extra: CI runs tests/test_plants.py
    echo "$want" > "$stamp"
fi
"$PY" -m rfc.native.build || true  # rfc.native over Pinocchio's C++, cached per source and pin version; if it cannot build, one warning and the Python path
