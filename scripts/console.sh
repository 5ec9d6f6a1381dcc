#!/usr/bin/env bash
# Sets up .venv and starts the console (both browser views) on the simulated rig.
# Extra arguments go to `exoconsole serve`.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
exec .venv/bin/exoconsole serve --rig sim "$@"
