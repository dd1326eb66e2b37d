#!/usr/bin/env python3
"""Writes the awkward-map fixtures of tests/data/awkward/ (issue 17): slope grids on which the
paper's tri-circular arc alone cannot re-plan Case 1's route (34 m lane, 10 m-radius U-turn,
34 m return lane at y = 20 m). Deterministic: run it again and the files are byte-identical.

  python3 scripts/make-awkward-grids.py            # rewrites tests/data/awkward/*.asc

Each grid: 0.5 m cells over x -15..65 m, y -15..40 m (the survey's extent; detours stay on it),
depth -4800 m with a 1 % slope, plus steep mounds (Gaussian, 3 m high, sigma 1.5 m: about 3.3 m
of flank steeper than 10 degrees) or a NODATA patch.
"""
import math
import os

CELL = 0.5
X0, Y0, NCOLS, NROWS = -15.0, -15.0, 160, 110

GRIDS = {
    # Mound where the first lane meets the turn: the arc detour would run into the turn.
    "lane-end": {"mounds": [(33.0, 0.5)]},
    # Mound on the U-turn itself (the tri-circular arc re-plans straight lanes only).
    "in-turn": {"mounds": [(44.0, 10.5)]},
    # Mound beside the lane at the survey's south edge: only the north side is on the map.
    "survey-edge": {"mounds": [(17.0, -2.0)], "south_edge": -7.5},
    # A ridge of three mounds across the return lane, one circle longer than the lane allows.
    "ridge-return-lane": {"mounds": [(13.0, 20.0), (17.0, 21.0), (21.0, 20.0)]},
    # NODATA where the return lane ends: the route is shortened before it.
    "nodata-lane-end": {"nodata": (-3.0, 3.0, 17.0, 23.0)},
    # Two mounds crowding the first lane from both sides.
    "crowded-lane": {"mounds": [(19.0, 1.5), (24.0, -2.0)]},
}


def depth(x, y, g):
    z = -4800.0 + 0.01 * x
    for (mx, my) in g.get("mounds", []):
        r2 = (x - mx) ** 2 + (y - my) ** 2
        z += 3.0 * math.exp(-r2 / (2 * 1.5 ** 2))
    return z


def write(name, g):
    south = g.get("south_edge", Y0)
    nrows = NROWS - int(round((south - Y0) / CELL))
    lines = [
        f"ncols {NCOLS}",
        f"nrows {nrows}",
        f"xllcorner {X0}",
        f"yllcorner {south}",
        f"cellsize {CELL}",
        "NODATA_value -9999",
    ]
    for row in range(nrows):
        y = south + (nrows - row - 0.5) * CELL
        vals = []
        for col in range(NCOLS):
            x = X0 + (col + 0.5) * CELL
            nd = g.get("nodata")
            if nd and nd[0] <= x <= nd[1] and nd[2] <= y <= nd[3]:
                vals.append("-9999")
            else:
                vals.append(f"{depth(x, y, g):.3f}")
        lines.append(" ".join(vals))
    here = os.path.dirname(os.path.abspath(__file__))
    out = os.path.join(here, "..", "tests", "data", "awkward", f"{name}.asc")
    with open(out, "w") as f:
        f.write("\n".join(lines) + "\n")


for name, g in GRIDS.items():
    write(name, g)
