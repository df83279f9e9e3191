#!/usr/bin/env bash
# Probe (#11): what setup_env.sh would do with the Python 3.12 lock: a fresh venv, the pinned install, the
# --no-deps extras; prints the time, the bytes received on eth0 (whole sandbox: approximate) and the venv size.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
venv=${1:-/root/.cache/gift-probe/venv312-fresh}
rm -rf "$venv"
rx0=$(awk '/eth0/{print $2}' /proc/net/dev); t0=$(date +%s)
PYENV_VERSION=3.12.1 "${PYTHON312:-$HOME/.pyenv/versions/3.12.1/bin/python3.12}" -m venv "$venv"
"$venv/bin/pip" install -q --upgrade pip==25.3
"$venv/bin/pip" install -q -r "$root/requirements/lock-py312.txt"
"$venv/bin/pip" install -q --no-deps -r "$root/requirements/nodeps.txt"
t1=$(date +%s); rx1=$(awk '/eth0/{print $2}' /proc/net/dev)
echo "fresh install: $((t1 - t0)) s, eth0 rx $(((rx1 - rx0) / 1000000)) MB, venv $(du -sh "$venv" | cut -f1)"
