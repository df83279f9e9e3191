#!/usr/bin/env bash
# Creates (once) the pinned venv outside the clone, keyed by a hash of the lock files,
# so every clone and every CI run on this machine reuses one install. Prints the venv path.
# A venv without its .complete marker is a crashed install and is rebuilt from scratch.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
key=$(cat "$root/requirements/lock.txt" "$root/requirements/nodeps.txt" | sha256sum | cut -c1-12)
venv="${GIFT_VENV_ROOT:-$HOME/.cache/gift}/venv-$key"
if [ -f "$venv/.complete" ]; then echo "$venv"; exit 0; fi
# the lock is for Python 3.12 (lerobot 0.6.1 needs >= 3.12): pyenv's 3.12.1 first, else python3.12 on PATH
python=$HOME/.pyenv/versions/3.12.1/bin/python3.12
[ -x "$python" ] || python=$(command -v python3.12) || {
  echo "[setup] Python 3.12 not found: neither $HOME/.pyenv/versions/3.12.1/bin/python3.12 nor python3.12 on PATH" >&2
  echo "[setup] install it (e.g. pyenv install 3.12.1) and rerun" >&2; exit 1; }
echo "[setup] creating $venv (about 6-8 minutes the first time)" >&2
rm -rf "$venv"
mkdir -p "$(dirname "$venv")"
"$python" -m venv "$venv" >&2
"$venv/bin/pip" install -q --upgrade "pip==25.3" >&2
"$venv/bin/pip" install -q -r "$root/requirements/lock.txt" >&2
"$venv/bin/pip" install -q --no-deps -r "$root/requirements/nodeps.txt" >&2
touch "$venv/.complete"
echo "$venv"
