"""benches/peers/summary.py: the target ratios from peers.py CSVs.

Run with ``python3 -m pytest tests/tools -q``.
"""
from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
SUMMARY = REPO / "benches" / "peers" / "summary.py"
FIELDS = ["instance", "sampler", "ok", "d", "draws", "min_ess_per_cpu_s", "max_rhat"]


def write(path: Path, rows):
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=FIELDS)
        w.writeheader()
        for inst, sampler, ok, value in rows:
            w.writerow({"instance": inst, "sampler": sampler, "ok": ok, "d": 38,
                        "draws": 1000, "min_ess_per_cpu_s": value, "max_rhat": 1.001})


def table(md: str):
    """Rows of the summary table as {instance: [cells]}."""
    out = {}
    for line in md.splitlines():
        cells = [c.strip() for c in line.strip("|").split("|")]
        if line.startswith("| ") and not line.startswith("| instance") and len(cells) > 8:
            name = cells[0].rsplit(" (", 1)[0]
            assert name not in out, f"{name} listed twice"
            out[name] = cells
    return out


def test_an_instance_in_two_files_comes_from_the_last_and_ratios_are_one_runs(tmp_path):
    first = tmp_path / "first.csv"
    second = tmp_path / "second.csv"
    # "real" in the first file has no hopsy (failed); the second has all.
    write(first, [
        ("syn", "engine billiard", "True", 900.0),
        ("syn", "engine coordinate-hit-and-run", "True", 300.0),
        ("syn", "engine auto", "True", 810.0),
        ("syn", "hopsy chrr", "True", 100.0),
        ("real", "engine billiard", "True", 5000.0),
        ("real", "hopsy chrr", "False", 0.0),
    ])
    write(second, [
        ("real", "engine billiard", "True", 400.0),
        ("real", "engine coordinate-hit-and-run", "True", 800.0),
        ("real", "hopsy chrr", "True", 50.0),
    ])
    out = tmp_path / "peers.md"
    subprocess.run([sys.executable, str(SUMMARY), str(first), str(second), "--out", str(out)],
                   check=True, capture_output=True, text=True)
    rows = table(out.read_text())
    assert sorted(rows) == ["real", "syn"]
    syn, real = rows["syn"], rows["real"]
    # syn: best billiard 900, / hopsy CHRR 9, / coordinate 3, auto / best 0.9.
    assert syn[2] == "billiard" and float(syn[4]) == 9 and float(syn[6]) == 3
    assert float(syn[7]) == 0.9 and syn[-1] == "`first.csv`"
    # real: only the second file's run (its best walk is coordinate HR, 800 / 50).
    assert real[2] == "coordinate-hit-and-run" and float(real[3]) == 800
    assert float(real[4]) == 16 and real[-1] == "`second.csv`"
