#!/usr/bin/env bash
# Upgrade the tested set: install finhil with its test extras and MAVProxy at the newest versions
# pyproject.toml allows into a fresh virtual environment, run the whole suite there, and only if
# it passes write those exact versions to constraints.txt (what `.ci/run` installs). To move a
# range (say rerun-sdk to the next minor), change its bounds in pyproject.toml, then run this.
#
#   bash scripts/lock.sh
set -euo pipefail
cd "$(dirname "$0")/.."
venv="$(mktemp -d "${TMPDIR:-/tmp}/finhil-lock.XXXXXX")/venv"
trap 'rm -rf "$(dirname "$venv")"' EXIT
python3 -m venv "$venv"
# shellcheck disable=SC1091
source "$venv/bin/activate"
export PIP_DISABLE_PIP_VERSION_CHECK=1
python -m pip install -q -U -e '.[test]'
python -m pip install -q -U --no-deps MAVProxy pyserial
new="$(mktemp)"
{
    echo "# The exact versions CI tested (Python $(python -c 'import sys; print(".".join(map(str, sys.version_info[:2])))'), Debian, $(uname -m)): \`.ci/run\` installs from this file"
    echo "# into a fresh virtual environment. Regenerate with \`bash scripts/lock.sh\` (see the README)."
    python -m pip freeze --all --exclude-editable | grep -v '^pip=='
} > "$new"
FINHIL_CONSTRAINTS="$new" bash scripts/provision.sh
CI=true python -m pytest
mv "$new" constraints.txt
echo "lock: the suite passed; constraints.txt updated (git diff constraints.txt)"
