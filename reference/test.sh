#!/usr/bin/env bash
# The Python half of the README's test command: makes the pinned reference environment (.venv at
# the repository root, from reference/requirements.txt; reused when it is already complete), then
# runs the trainer's and the reference's tests with pytest.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
venv="$root/.venv"
stamp="$venv/.requirements.sha256"
want="$(sha256sum "$root/reference/requirements.txt" | cut -d' ' -f1)"
if [ ! -x "$venv/bin/python" ] || [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
  echo "== installing the reference environment into $venv (reference/requirements.txt)"
  python3.11 -m venv "$venv"
  "$venv/bin/pip" install --quiet --disable-pip-version-check -r "$root/reference/requirements.txt"
  echo "$want" > "$stamp"
fi
# The Rust tests just built the debug binary; the Python tests that drive `flowssc` use it.
target="${CARGO_TARGET_DIR:-$root/target}"
if [ -z "${FLOWSSC_BIN:-}" ] && [ -x "$target/debug/flowssc" ]; then
  export FLOWSSC_BIN="$target/debug/flowssc"
fi
cd "$root/reference"
exec "$venv/bin/python" -m pytest -q -p no:cacheprovider tests "$@"
