#!/usr/bin/env bash
# The test command: unit, property, integration and CLI tests, plus one pass of every bench.
set -euo pipefail
cd "$(dirname "$0")/.."
exec cargo test --all-targets "$@"
