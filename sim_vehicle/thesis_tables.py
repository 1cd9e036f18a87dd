"""The thesis' published numbers, keyed as printed, for side-by-side reports.

Only values the thesis prints; blanks in the thesis are absent here (Table 3.2's
"H∞ + d1" row prints q1 only).
"""

# Table 3.2: quaternion RMSE under H∞ (attitude stabilisation, Section 3.3.1).
TABLE_3_2 = {
    "H∞": {"q0": 0.0055, "q1": 0.0012, "q2": 0.0034, "q3": 0.0011},
    "H∞ + d1": {"q1": 0.0012},
    "H∞ + d2": {"q0": 0.0059, "q1": 0.0012, "q2": 0.0034, "q3": 0.0014},
    "H∞ + 30%": {"q0": 0.0092, "q1": 0.0011, "q2": 0.0037, "q3": 0.0045},
    "H∞ − 30%": {"q0": 0.0110, "q1": 0.0013, "q2": 0.0031, "q3": 0.0068},
}

# Table 3.3: position and q3 RMSE, quaternion H∞, paths of Section 3.3.2.
TABLE_3_3 = {
    "H∞": {"Path 1 x(m)": 0.019, "Path 1 y(m)": 0.0062, "Path 1 z(m)": 0.0088, "Path 1 q3": 0.00003,
           "Path 2 x(m)": 0.0266, "Path 2 y(m)": 0.0061, "Path 2 z(m)": 0.0013, "Path 2 q3": 0.0005},
    "H∞ + d": {"Path 1 x(m)": 0.0221, "Path 1 y(m)": 0.0419, "Path 1 z(m)": 0.0255, "Path 1 q3": 0.0018,
               "Path 2 x(m)": 0.0132, "Path 2 y(m)": 0.0112, "Path 2 z(m)": 0.0384, "Path 2 q3": 0.0005},
    "H∞ + 30%": {"Path 1 x(m)": 0.019, "Path 1 y(m)": 0.0062, "Path 1 z(m)": 0.0088, "Path 1 q3": 0.00003,
                 "Path 2 x(m)": 0.0324, "Path 2 y(m)": 0.0102, "Path 2 z(m)": 0.0136, "Path 2 q3": 0.0017},
    "H∞ − 30%": {"Path 1 x(m)": 0.019, "Path 1 y(m)": 0.0062, "Path 1 z(m)": 0.0088, "Path 1 q3": 0.00003,
                 "Path 2 x(m)": 0.0319, "Path 2 y(m)": 0.0088, "Path 2 z(m)": 0.0062, "Path 2 q3": 0.0006},
}

# Table 3.4: maximum errors, same runs.
TABLE_3_4 = {
    "H∞": {"Path 1 x(m)": 0.0258, "Path 1 y(m)": 0.0241, "Path 1 z(m)": 0.0530, "Path 1 q3": 0.0296,
           "Path 2 x(m)": 0.0416, "Path 2 y(m)": 0.0022, "Path 2 z(m)": 0.0405, "Path 2 q3": 0.0764},
    "H∞ + d": {"Path 1 x(m)": 0.2705, "Path 1 y(m)": 0.1136, "Path 1 z(m)": 0.0575, "Path 1 q3": 0.0992,
               "Path 2 x(m)": 0.4354, "Path 2 y(m)": 0.4218, "Path 2 z(m)": 0.0408, "Path 2 q3": 0.0017},
    "H∞ + 30%": {"Path 1 x(m)": 0.0276, "Path 1 y(m)": 0.0240, "Path 1 z(m)": 0.0530, "Path 1 q3": 0.0973,
                 "Path 2 x(m)": 0.0848, "Path 2 y(m)": 0.0081, "Path 2 z(m)": 0.1597, "Path 2 q3": 0.0007},
    "H∞ − 30%": {"Path 1 x(m)": 0.0256, "Path 1 y(m)": 0.0242, "Path 1 z(m)": 0.0530, "Path 1 q3": 0.0337,
                 "Path 2 x(m)": 0.0447, "Path 2 y(m)": 0.0025, "Path 2 z(m)": 0.0283, "Path 2 q3": 2e-5},
}

CONDITION_ROWS = {"nominal": "H∞", "disturbed": "H∞ + d", "d1": "H∞ + d1", "d2": "H∞ + d2",
                  "plus30": "H∞ + 30%", "minus30": "H∞ − 30%"}


def thesis_values(scenario: str, condition: str) -> dict[str, dict[str, float]]:
    """{'rmse': {key: value}, 'max': {...}} in the results-JSON keys, for what the thesis prints."""
    row = CONDITION_ROWS.get(condition)
    out: dict[str, dict[str, float]] = {"rmse": {}, "max": {}}
    if row is None:
        return out
    if scenario == "hinf-quat-attitude":
        out["rmse"] = dict(TABLE_3_2.get(row, {}))
        return out
    path = {"hinf-quat-path1": "Path 1", "hinf-quat-path2": "Path 2"}.get(scenario)
    if path is None:
        return out
    columns = {"x_m": "x(m)", "y_m": "y(m)", "z_m": "z(m)", "q3": "q3"}
    for table, key in ((TABLE_3_3, "rmse"), (TABLE_3_4, "max")):
        values = table.get(row, {})
        for k, col in columns.items():
            if f"{path} {col}" in values:
                out[key][k] = values[f"{path} {col}"]
    return out
