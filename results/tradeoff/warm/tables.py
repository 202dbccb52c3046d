#!/usr/bin/env python3
"""One table of every knob's variants over their copies, both windows
(0.1-0.4 s and 0.25-0.4 s), from results/tradeoff/warm/<knob>/sweep.json and
<knob>/late/sweep.json. Usage: tables.py [DIR] > tables.md"""
import json
import sys
from pathlib import Path

root = Path(sys.argv[1] if len(sys.argv) > 1 else Path(__file__).parent)
print("| knob | variant | CPU s | flux change 0.1-0.4 s | KS max (floor) | flux change 0.25-0.4 s | KS max (floor) |")
print("|---|---|---|---|---|---|---|")
for knob in ["step", "stiffness", "substeps", "switches", "rebuild"]:
    if not (root / knob / "sweep.json").exists():
        continue
    early = json.loads((root / knob / "sweep.json").read_text())
    late = json.loads((root / knob / "late" / "sweep.json").read_text())
    floors = [next(g for g in s["groups"] if g["is_reference"])["ks_max"] for s in (early, late)]
    for ge, gl in zip(early["groups"], late["groups"]):
        def cell(g, floor):
            if g["is_reference"]:
                return f"(ref; flux {g['flux_kg_m_s']['mean']:.4f} +- {g['flux_kg_m_s']['sd']:.4f})", f"floor {floor['mean']:.3f} +- {floor['sd']:.3f}"
            mark = "**" if g["flux_significant"] else ""
            ks = "**" if g["ks_significant"] else ""
            return (f"{mark}{100 * g['flux_rel_change']:+.1f}% +- {100 * g['flux_rel_change_2se']:.1f}%{mark}",
                    f"{ks}{g['ks_max']['mean']:.3f} +- {g['ks_max']['sd']:.3f}{ks}")
        fe, ke = cell(ge, floors[0])
        fl, kl = cell(gl, floors[1])
        print(f"| {knob} | {ge['label']} | {ge['cpu_s']['mean']:.0f} | {fe} | {ke} | {fl} | {kl} |")
