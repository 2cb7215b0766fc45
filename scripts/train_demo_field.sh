#!/usr/bin/env bash
# Regenerates data/demo/tail_field.json, the LiCROM field `romflex demo` loads: full-space runs of
# three motions of the tail's rig (data/demo/tail_{sway,flick,twist}.toml), then training in burn.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo run --release --features train -- train data/demo/train_tail.toml
