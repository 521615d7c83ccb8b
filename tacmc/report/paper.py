"""The paper's published figures, for the report to show beside a cell that is the paper's.

Table 1 of the reference paper (§7: moored, sway pitch 10°/6 s, roll 12.5°/12 s, yaw 5°/8 s,
velocity + angular-rate matching, Kalman filter, 600 s): the final estimation errors of one
run, in arcmin (the table's header says degrees; its text says arcmin), with the lever arm
not compensated and with the rigid lever arm compensated.
"""

from __future__ import annotations

import math

DURATION_S = 600.0  # the paper's alignment time
TABLE1 = {  # lever-arm compensation -> quantity -> arcmin
    False: {"mu_x": 39.5, "mu_y": 5.5, "mu_z": 12.8, "theta_x": 42.6, "theta_y": 3.4,
            "theta_z": 13.7},
    True: {"mu_x": 2.4, "mu_y": 3.8, "mu_z": 0.02, "theta_x": 0.34, "theta_y": 1.7,
           "theta_z": 1.4},
}


def _set(v) -> bool:
    return v is not None and not (isinstance(v, float) and math.isnan(v))


def table1(cell: dict) -> dict | None:
    """The paper's Table 1 row (quantity -> arcmin) for a cell that is the paper's case —
    the moored scenario, vel_rate matching, the KF, the default chain (no overridden
    ``chain__…`` key, but for a duration of the paper's 600 s) — chosen by its lever-arm
    compensation; None for any other cell."""
    if (cell.get("scenario") != "moored" or cell.get("matching") != "vel_rate"
            or cell.get("filter") != "kf"):
        return None
    for k, v in cell.items():
        if k.startswith("chain__") and _set(v) and not (k == "chain__duration_s"
                                                        and float(v) == DURATION_S):
            return None
    lac = cell.get("lever_arm_compensation")
    if not isinstance(lac, (bool,)) and lac not in (0, 1):
        return None
    return TABLE1[bool(lac)]
