"""Draw the example ROS map shipped with the package (orr_drake/scenarios/maps/two_rooms.*).

Two 6 m x 8 m rooms joined by a 1.1 m door, with a desk, a pillar and a cabinet, at 0.05 m
per cell; a strip of unknown (grey) cells outside the right wall. Rerun to regenerate:

    python examples/make_example_map.py
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

RES = 0.05
W, H = 12.4, 8.4  # m: two rooms plus walls
OUT = Path(__file__).resolve().parents[1] / "orr_drake" / "scenarios" / "maps"


def main() -> None:
    cols, rows = round(W / RES), round(H / RES)
    img = np.full((rows, cols), 254, dtype=np.uint8)  # free

    def fill(x0: float, y0: float, x1: float, y1: float, value: int = 0) -> None:
        # (x, y) in metres from the lower-left corner; image row 0 is the top.
        c0, c1 = round(x0 / RES), round(x1 / RES)
        r0, r1 = rows - round(y1 / RES), rows - round(y0 / RES)
        img[max(r0, 0):r1, max(c0, 0):c1] = value

    t = 0.2  # wall thickness
    fill(0, 0, W, t)
    fill(0, H - t, W, H)
    fill(0, 0, t, H)
    fill(W - t, 0, W, H)
    fill(6.1, 0, 6.3, 3.4)  # partition with a 1.1 m door from y = 3.4 to 4.5
    fill(6.1, 4.5, 6.3, H)
    fill(2.0, 5.0, 3.6, 5.8)  # desk
    fill(8.6, 2.0, 9.0, 2.4)  # pillar
    fill(10.2, 6.0, 11.4, 6.5)  # cabinet
    fill(W - 0.6, 0.6, W - t, 1.4, 180)  # unknown corner (occupancy 0.29: between the thresholds)
    OUT.mkdir(parents=True, exist_ok=True)
    Image.fromarray(img, mode="L").save(OUT / "two_rooms.pgm")
    (OUT / "two_rooms.yaml").write_text(
        "# Example map drawn by examples/make_example_map.py (ROS map_server format).\n"
        "image: two_rooms.pgm\nresolution: 0.05\norigin: [-2.0, -1.0, 0.0]\n"
        "negate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n")


if __name__ == "__main__":
    main()
