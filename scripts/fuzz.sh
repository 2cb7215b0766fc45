#!/usr/bin/env bash
# Fuzzes every parser for a bounded time: scripts/fuzz.sh [SECONDS_PER_TARGET] (default 30).
set -euo pipefail
cd "$(dirname "$0")/.."
cargo run --release --example fuzz_parsers -- "${1:-30}"
