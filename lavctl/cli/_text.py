"""Output more than one command prints: JSON, the axes in order, the pose in words."""

from __future__ import annotations

import json
import sys

import numpy as np

#: The attitude axes in the order the commands print them.
AXES_ORDER = ("pitch", "roll", "yaw")


def print_json(data) -> None:
    from ..fileio import json_ready

    json.dump(json_ready(data), sys.stdout, indent=2, allow_nan=False)
    sys.stdout.write("\n")




def pose_text(pose) -> str:
    """The linearization pose in words, e.g. ``roll joints lowered 30 deg``."""
    deg = np.degrees(np.asarray(pose, dtype=float))
    yaw, roll = deg[:4], deg[4:]
    if np.allclose(yaw, 0.0, atol=1e-9) and np.allclose(roll, roll[0], atol=1e-9):
        r = float(roll[0])
        if abs(r) < 1e-9:
            return "level pose: every joint at 0 deg"
        return f"roll joints {'lowered' if r < 0 else 'raised'} {abs(r):g} deg, yaw joints at 0"
    return ("joints (yaw FL,FR,RL,RR, roll FL,FR,RL,RR) at " + ", ".join(f"{v:g}" for v in deg) + " deg")


def pose_dict(pose) -> dict:
    deg = np.degrees(np.asarray(pose, dtype=float))
    return {"description": pose_text(pose), "yaw_joints_deg": deg[:4].tolist(), "roll_joints_deg": deg[4:].tolist()}
