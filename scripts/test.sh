#!/usr/bin/env bash
# Install rfc into .venv (created if missing), then run the whole test suite.
# Extra arguments go to pytest. pytest's exit code 5 (no tests collected) is a failure.
source "$(dirname "$0")/_env.sh"
set +e
"$PY" -m pytest "$@"
rc=$?
set -e
if [[ $rc -eq 5 ]]; then
    echo "[rfc] pytest collected no tests: failing" >&2
    exit 1
fi
exit $rc
