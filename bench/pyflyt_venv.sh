#!/usr/bin/env bash
# Idempotently create bench/.venv-pyflyt with PyFlyt (the peer simulator for
# the RTF benchmark) and print the path of its python.
# Usage: bash bench/pyflyt_venv.sh   (PYFLYT_SPEC overrides the pip spec)
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
venv="$here/.venv-pyflyt"
py="$venv/bin/python"
spec="${PYFLYT_SPEC:-pyflyt~=0.29.0}"

if [[ ! -x "$py" ]]; then
    echo "creating $venv" >&2
    python3 -m venv "$venv" || { echo "error: python3 -m venv $venv failed" >&2; exit 1; }
fi

if ! "$py" -c 'import PyFlyt.core' >/dev/null 2>&1; then
    echo "installing $spec into $venv" >&2
    if ! "$py" -m pip install --quiet --disable-pip-version-check "$spec" >&2; then
        echo "error: pip install '$spec' into $venv failed (is PyPI reachable?)" >&2
        exit 1
    fi
    if ! "$py" -c 'import PyFlyt.core' >/dev/null 2>&1; then
        echo "error: $spec installed but 'import PyFlyt.core' fails in $venv" >&2
        exit 1
    fi
fi

echo "$py"
