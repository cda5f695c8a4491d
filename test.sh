#!/usr/bin/env bash
# The test command (README, and .ci/run calls it): Rust tests, benches in test
# mode, and the Python tests of the exporter and the MCAP reader snippet.
set -euo pipefail
cd "$(dirname "$0")"
# The samplers crate must stay free of IO crates.
if cargo tree -p musclespace-samplers -e normal -i mcap >/dev/null 2>&1; then
  echo "samplers depends on mcap: forbidden (it must do no IO)"; exit 1
fi
python3 -m pip install --quiet --disable-pip-version-check --root-user-action=ignore -r tools/requirements.txt
cargo test --workspace --all-targets
python3 -m pytest tests/tools -q -p no:cacheprovider
# The Python package: its wheel built by maturin, installed into a fresh
# venv, tested against the CLI's release binary (same draws bit for bit).
cargo build --release --bin musclespace
rm -rf target/pyvenv target/wheels
python3 -m venv target/pyvenv
target/pyvenv/bin/pip install --quiet --disable-pip-version-check -r python/requirements-test.txt
target/pyvenv/bin/maturin build --release -m python/Cargo.toml -o target/wheels
target/pyvenv/bin/pip install --quiet --disable-pip-version-check target/wheels/musclespace-*.whl
target/pyvenv/bin/python -m pytest tests/python -q -p no:cacheprovider
# prepare as a user installs it: the wheel with its [opensim] extra in a
# fresh venv, from a subject folder to a converged run (tests/prepare).
rm -rf target/prepvenv
python3 -m venv target/prepvenv
wheel=$(ls target/wheels/musclespace-*.whl)
target/prepvenv/bin/pip install --quiet --disable-pip-version-check "${wheel}[opensim]" pytest==9.2.0
target/prepvenv/bin/python -m pytest tests/prepare -q -p no:cacheprovider
# The fixed-cost bench once (benches/overhead/overhead.py): fails if a
# command fails, never on timings.
python3 benches/overhead/overhead.py --reps 3
# The peer benchmark at CI size (benches/peers/README.md): 4000 draws at
# 5x43 and 13x92 against hopsy; fails if a run fails or a draw is infeasible,
# never on timings (its figures go to target/peers/quick/peers.md).
[ -x target/peersvenv/bin/python ] || python3 -m venv target/peersvenv
target/peersvenv/bin/pip install --quiet --disable-pip-version-check -r benches/peers/requirements.txt
target/peersvenv/bin/python benches/peers/peers.py --quick
