#!/usr/bin/env bash
# Create the throw-away POGEMA 1.4.0 virtual environment used only by the parity test and by
# `python -m cramp.bench env --pogema`. POGEMA pins pydantic<2 and numpy<=1.26, which clash with
# cramp's own environment, so it lives apart and is never a project dependency.
#
# Usage: tests/pogema_parity/make_venv.sh [VENV_DIR]   (default: <repo>/.pogema-venv, gitignored)
# Idempotent: exits at once when the venv already imports pogema 1.4.0.
set -euo pipefail

repo_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
venv_dir="${1:-${POGEMA_VENV:-$repo_root/.pogema-venv}}"
python_bin="${POGEMA_PYTHON:-python3}"

if [ -x "$venv_dir/bin/python" ] \
    && "$venv_dir/bin/python" -c 'import pogema, sys; sys.exit(pogema.__version__ != "1.4.0")' \
        2>/dev/null; then
    echo "pogema venv ready: $venv_dir"
    exit 0
fi

"$python_bin" -m venv "$venv_dir"
"$venv_dir/bin/python" -m pip install --quiet --disable-pip-version-check "pogema==1.4.0"
"$venv_dir/bin/python" -c 'import pogema; print("pogema", pogema.__version__, "installed")'
echo "pogema venv ready: $venv_dir"
