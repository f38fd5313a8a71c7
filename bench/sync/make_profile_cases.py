#!/usr/bin/env python3
"""Writes tests/data/sync_profile_midmove.json: positions of moves changed in their middle (any
start speed, both directions, all three cases) computed by the PTU driver's shared model
(services/ptu_driver/profile.py), for sync_test to match in C++."""
import json
import random
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
from tiltmap.ptu_driver.profile import AxisMove  # noqa: E402

rng = random.Random(7)
cases = []
while len(cases) < 300:
    frm, to = rng.uniform(-50, 30), rng.uniform(-50, 30)
    if abs(to - frm) < 0.05:
        continue
    vb = rng.choice([0.0, 2.0, 10.0, 12.86])
    v = rng.uniform(1, 60)
    a = rng.uniform(10, 200)
    u0 = rng.choice([0.0, rng.uniform(-60, 60), rng.uniform(0, vb + 1)])
    m = AxisMove(0.0, frm, to, v, vb, a, u0)
    for tau in sorted(rng.uniform(-0.1, m.duration * 1.1 + 0.1) for _ in range(4)):
        cases.append({"from": frm, "to": to, "v": v, "vb": vb, "a": a, "u0": u0, "tau": tau,
                      "pos": m.position(tau), "duration": m.duration})
out = REPO / "tests" / "data" / "sync_profile_midmove.json"
out.write_text("{\n \"about\": \"positions from services/ptu_driver/profile.py (deg, s)\",\n \"cases\": [\n" +
               ",\n".join("  " + json.dumps(c) for c in cases) + "\n ]\n}\n")
print(f"{out}: {len(cases)} cases")
