#!/usr/bin/env bash
# Install rfc into .venv (created if missing), run the paper's experiment with its
# comparison, and print where its figures and scene are. A new folder
# runs/paper-YYYYmmdd-HHMMSS each time (or the folder given as $1, which must not exist).
source "$(dirname "$0")/_env.sh"
out=()
if [[ $# -gt 0 ]]; then out=(--out "$1"); fi
"$ROOT/.venv/bin/rfc" paper --compare "${out[@]}"
