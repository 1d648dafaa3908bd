#!/usr/bin/env python3
"""One line from `pickcell eval --json` on stdin: precision, recall, counts,
angle, the parts at least half visible that were found, and the figure per
visible fraction (and the refinement's counts with --refine)."""
import json
import sys

r = json.load(sys.stdin)
bins = r.get("by_visible", [])
half = [b for b in bins if b["from"] >= 0.5]
objects = sum(b["objects"] for b in half)
found = sum(b["found"] for b in half)
line = (f"P {100 * r['precision']:.2f} R {100 * r['recall']:.2f} det {r['detections']} "
        f"correct {r['correct']} objects {r['objects']} angle {r['mean_angle_err_deg']} "
        f"| half-visible {found}/{objects} "
        + " ".join(f"[{b['from']}-{b['to']}: {b['found']}/{b['objects']}]" for b in bins))
if "refine" in r:
    line += f" | correct refined {r.get('correct_refined')} refine {r['refine']}"
print(line)
