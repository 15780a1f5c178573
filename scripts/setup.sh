#!/usr/bin/env bash
# Create .venv with a Python 3.12 interpreter and install the project (editable) with its
# test dependencies. Idempotent: a second run only re-checks the install.
set -euo pipefail
cd "$(dirname "$0")/.."

find_python312() {
    local candidate
    for candidate in "${PYTHON:-}" python3.12 "$HOME/.pyenv/versions/3.12."*/bin/python3.12 \
                     /usr/local/bin/python3.12 /usr/bin/python3.12; do
        [ -n "$candidate" ] || continue
        if command -v "$candidate" >/dev/null 2>&1 &&
           "$candidate" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 12))' 2>/dev/null; then
            command -v "$candidate"; return 0
        fi
    done
    if command -v pyenv >/dev/null 2>&1; then
        local version
        version=$(pyenv versions --bare 2>/dev/null | grep -E '^3\.12(\.|$)' | sort -V | tail -n 1 || true)
        if [ -n "$version" ]; then
            echo "$(pyenv root)/versions/$version/bin/python3.12"; return 0
        fi
    fi
    return 1
}

if [ ! -x .venv/bin/python ] || ! .venv/bin/python -c 'import sys; sys.exit(sys.version_info[:2] != (3, 12))'; then
    python312=$(find_python312) || {
        echo "setup: no Python 3.12 found (tried \$PYTHON, python3.12, pyenv). Install one, e.g. 'pyenv install 3.12'." >&2
        exit 1
    }
    echo "setup: creating .venv with $python312"
    rm -rf .venv
    PYENV_VERSION=3.12 "$python312" -m venv .venv
fi
.venv/bin/python -m pip install --quiet --upgrade pip
.venv/bin/python -m pip install --quiet -e ".[dev]"
echo "setup: ready ($(.venv/bin/python --version))"
