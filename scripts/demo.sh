#!/usr/bin/env bash
# Install rfc into .venv (created if missing), run the paper's experiment with the
# comparison, and print where its figures and scene are.
source "$(dirname "$0")/_env.sh"
"$ROOT/.venv/bin/rfc" paper --compare --out "${1:-runs}"
