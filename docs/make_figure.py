"""Draw the README's figure, docs/images/table4_flights.png: two of Table 4's flights.

    python docs/make_figure.py

Patterns 1 (pitch 5 deg) and 6 (roll 25 deg), 10 s each, with the NLP allocation and
Table 3's gains, each axis against its reference (dashed). The image is committed because
it is documentation; this script is how it is regenerated after the model or the
controller changes.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import lavctl  # noqa: E402
from lavctl import TABLE4, ClosedLoop  # noqa: E402
from lavctl.plotting import plot_flight, save_figure  # noqa: E402

OUT = Path(__file__).resolve().parent / "images" / "table4_flights.png"
PATTERNS = (1, 6)
DURATION_S = 10.0


def main() -> Path:
    loop = ClosedLoop(lavctl.load_vehicle())
    fig, axes = plt.subplots(1, len(PATTERNS), figsize=(9.0, 3.2), layout="constrained", sharey=False)
    for ax, p in zip(axes, PATTERNS):
        pitch, roll, yaw = TABLE4[p]
        plot_flight(loop.fly(np.radians(TABLE4[p]), DURATION_S), f"Table 4 pattern {p}: pitch {pitch:g}, "
                    f"roll {roll:g}, yaw {yaw:g} deg", ax=ax)
    # 90 dpi keeps the committed image small (about 40 KB; the limit is 100 KB).
    return save_figure(fig, OUT, dpi=90)


if __name__ == "__main__":
    print(main())
