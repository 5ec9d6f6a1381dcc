#!/usr/bin/env bash
# Creates .venv beside the project (once) and installs exoconsole into it, with
# the test extra when called with --test. Safe to run again: pip skips what is there.
set -euo pipefail
cd "$(dirname "$0")/.."
if [ ! -x .venv/bin/python ]; then
  python3 -m venv .venv
fi
extra=""
[ "${1:-}" = "--test" ] && extra="[test]"
.venv/bin/python -m pip install -q --disable-pip-version-check -e ".${extra}"
