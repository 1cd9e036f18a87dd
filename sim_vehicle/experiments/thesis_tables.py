"""The thesis' published numbers, keyed as printed, and the flights behind each table.

Only values the thesis prints; blanks in the thesis are absent here (Table 3.2's
"H∞ + d1" row prints q1 only). Labels are the printed ones with the LaTeX removed:
$H_{\\infty}$ → H∞, $PD^2$ → PD², $+ \\mathbf{d}$ → + d, $\\psi(deg.)$ → ψ(deg.), $q_3$ → q3;
a LaTeX minus ("$H_{\\infty} - 30\\%$") is written −, plain-text rows keep theirs ("IBS-15%").
ψ(deg.) values are in degrees as printed; `thesis_values` converts them to the results
JSON's radians.

`TABLES` says, for every table, which scenario, condition and iLQR iteration count fly
each row (sim_vehicle/experiments/reproduce.py flies them; `thesis_values` serves `sim_vehicle fly`).
"""

from __future__ import annotations

import dataclasses
import math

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


def _paths(row: tuple[float, ...], last: str) -> dict[str, float]:
    """A printed path row: x, y, z, `last` of Path 1 then of Path 2."""
    cols = [f"{p} {c}" for p in ("Path 1", "Path 2") for c in ("x(m)", "y(m)", "z(m)", last)]
    assert len(row) == len(cols)
    return dict(zip(cols, row))


# Table 3.5: position and ψ RMSE, Euler-angle H∞ (Section 3.5).
TABLE_3_5 = {
    "H∞": _paths((0.0004, 0.0028, 0.0857, 0.0004, 0.0004, 0.0004, 0.0857, 0), "ψ(deg.)"),
    "H∞ + d": _paths((0.0030, 0.0106, 0.0857, 0.0004, 0.0071, 0.0108, 0.0868, 6e-6), "ψ(deg.)"),
    "H∞ + 30%": _paths((0.0004, 0.0028, 0.0857, 0.0004, 0.0020, 0.0081, 0.0857, 0), "ψ(deg.)"),
    "H∞ − 30%": _paths((0.0004, 0.0028, 0.0857, 0.0004, 0.0020, 0.0081, 0.0857, 0), "ψ(deg.)"),
}

# Table 5.1: quaternion RMSE under PD² (attitude stabilisation, Section 5.3.1.1). The thesis
# prints no disturbed row: "the system is unstable in this circumstance".
TABLE_5_1 = {
    "PD²": {"q0": 0.1207, "q1": 0.0226, "q2": 0.0794, "q3": 0.0188},
    "PD² + 30%": {"q0": 0.1315, "q1": 0.0219, "q2": 0.0934, "q3": 0.0163},
    "PD² − 30%": {"q0": 0.1128, "q1": 0.0246, "q2": 0.0643, "q3": 0.0240},
}

# Table 5.2: position and q3 RMSE, quaternion IBS, the paths of Section 3.3.2 (5.3.1.2).
TABLE_5_2 = {
    "IBS": _paths((0.0199, 0.0129, 0.1276, 0.0213, 0.1581, 0.0219, 0.1307, 0.0839), "q3"),
    "IBS + d": _paths((0.0672, 0.0790, 0.1294, 0.0673, 0.2142, 0.0888, 0.1311, 0.0457), "q3"),
    "IBS+15%": _paths((0.0187, 0.0128, 0.1274, 0.0199, 0.1652, 0.0180, 0.1288, 0.0463), "q3"),
    "IBS-15%": _paths((0.0195, 0.0126, 0.1293, 0.0291, 0.1602, 0.0185, 0.1325, 0.0517), "q3"),
}

# Table 5.3: position and ψ RMSE, Euler-angle IBS (Section 5.3.2.1).
TABLE_5_3 = {
    "IBS": _paths((0.0005, 0.0040, 0.0936, 0.0004, 0.0030, 0.0248, 0.0936, 0), "ψ(deg.)"),
    "IBS + d": _paths((0.0112, 0.0772, 0.0943, 0.0004, 0.1046, 1.1018, 0.3108, 7e-6), "ψ(deg.)"),
    "IBS+30%": _paths((0.0005, 0.0040, 0.0936, 0.0004, 0.0030, 0.0248, 0.0936, 0), "ψ(deg.)"),
    "IBS-30%": _paths((0.0005, 0.0040, 0.0936, 0.0004, 0.0030, 0.0248, 0.0936, 0), "ψ(deg.)"),
}

# Table 6.1: quaternion RMSE, iLQR after 1 and 5 iterations vs LQR (Section 6.5.1).
TABLE_6_1 = {
    "iLQR (1)": {"q0": 0.0047, "q1": 0.0046, "q2": 0.0067, "q3": 0.0051},
    "iLQR (5)": {"q0": 0.0047, "q1": 0.0046, "q2": 0.0066, "q3": 0.0051},
    "LQR": {"q0": 0.0053, "q1": 0.0069, "q2": 0.0072, "q3": 0.0075},
}

# Table 6.2: position and q3 RMSE, iLQR vs LQR on two paths (Section 6.5.2).
TABLE_6_2 = {
    "iLQR(1)": _paths((0.0041, 0.0016, 0.0041, 2.02e-6, 0.0370, 0.0129, 0.0025, 6.04e-6), "q3"),
    "iLQR(5)": _paths((0.0040, 0.0016, 0.0039, 2.01e-6, 0.0370, 0.0129, 0.0017, 6.03e-6), "q3"),
    "LQR": _paths((0.0178, 0.0045, 0.0250, 1.06e-4, 0.0272, 0.0106, 0.0261, 1.5e-4), "q3"),
}

# Kept for callers of the first version of this module.
CONDITION_ROWS = {"nominal": "H∞", "disturbed": "H∞ + d", "d1": "H∞ + d1", "d2": "H∞ + d2",
                  "plus30": "H∞ + 30%", "minus30": "H∞ − 30%"}

DEG_PER_RAD = 180.0 / math.pi


@dataclasses.dataclass(frozen=True)
class Column:
    label: str                 # as printed, "Path 1 x(m)" or "q0"
    path: str | None           # "Path 1" / "Path 2"; None in attitude tables
    key: str                   # the results JSON's error key
    scale: float = 1.0         # results-JSON unit → printed unit (rad → deg for ψ)


@dataclasses.dataclass(frozen=True)
class Row:
    label: str                                   # as printed
    condition: str                               # the scenario condition that flies it
    scenarios: tuple[tuple[str | None, str], ...]  # (path or None, scenario name)
    iterations: int | None = None                # iLQR iterations (Scenario.iterations)

    def scenario_for(self, path: str | None) -> str:
        return dict(self.scenarios)[path]


@dataclasses.dataclass(frozen=True)
class TableSpec:
    id: str                    # "3.3"
    chapter: int
    title: str                 # the caption, LaTeX removed
    metric: str                # "rmse" or "max"
    kind: str                  # "attitude" or "path"
    rows: tuple[Row, ...]
    columns: tuple[Column, ...]
    values: dict               # row label → column label → printed value

    def thesis(self, row: str, column: str) -> float | None:
        return self.values.get(row, {}).get(column)


ATTITUDE_COLUMNS = tuple(Column(f"q{i}", None, f"q{i}") for i in range(4))


def _path_columns(last: str) -> tuple[Column, ...]:
    key, scale = ("yaw_rad", DEG_PER_RAD) if last == "ψ(deg.)" else ("q3", 1.0)
    return tuple(Column(f"{p} {label}", p, k, s) for p in ("Path 1", "Path 2")
                 for label, k, s in (("x(m)", "x_m", 1.0), ("y(m)", "y_m", 1.0), ("z(m)", "z_m", 1.0),
                                     (last, key, scale)))


def _att(scenario: str) -> tuple[tuple[None, str]]:
    return ((None, scenario),)


def _pair(prefix: str) -> tuple[tuple[str, str], ...]:
    return (("Path 1", f"{prefix}-path1"), ("Path 2", f"{prefix}-path2"))


def _rows(labels_conditions, scenarios, iterations=None) -> tuple[Row, ...]:
    return tuple(Row(label, cond, scenarios, iterations) for label, cond in labels_conditions)


_HINF_PATH_ROWS = (("H∞", "nominal"), ("H∞ + d", "disturbed"), ("H∞ + 30%", "plus30"), ("H∞ − 30%", "minus30"))

TABLES: dict[str, TableSpec] = {t.id: t for t in (
    TableSpec("3.2", 3, "Quaternion Parameter RMSE Values under H∞ Controller", "rmse", "attitude",
              _rows((("H∞", "nominal"), ("H∞ + d1", "d1"), ("H∞ + d2", "d2"), ("H∞ + 30%", "plus30"),
                     ("H∞ − 30%", "minus30")), _att("hinf-quat-attitude")),
              ATTITUDE_COLUMNS, TABLE_3_2),
    TableSpec("3.3", 3, "Position and q3 RMSE Values for the Two Paths under H∞ Controller Based on "
                        "Quaternion Representation", "rmse", "path",
              _rows(_HINF_PATH_ROWS, _pair("hinf-quat")), _path_columns("q3"), TABLE_3_3),
    TableSpec("3.4", 3, "Position and q3 Maximum Error Values for the Two Paths under H∞ Controller Based on "
                        "Quaternion Representation", "max", "path",
              _rows(_HINF_PATH_ROWS, _pair("hinf-quat")), _path_columns("q3"), TABLE_3_4),
    TableSpec("3.5", 3, "Position and ψ RMSE Values for the Two Paths under H∞ Controller Based on Euler "
                        "Angles Representation", "rmse", "path",
              _rows(_HINF_PATH_ROWS, _pair("hinf-euler")), _path_columns("ψ(deg.)"), TABLE_3_5),
    TableSpec("5.1", 5, "Quaternion Parameter RMSE Values under PD² Controller Based on Quaternion "
                        "Representation", "rmse", "attitude",
              _rows((("PD²", "nominal"), ("PD² + 30%", "plus30"), ("PD² − 30%", "minus30")),
                    _att("pd2-quat-attitude")),
              ATTITUDE_COLUMNS, TABLE_5_1),
    TableSpec("5.2", 5, "Position and q3 RMSE Values for the Two Paths under IBS Controller Based on "
                        "Quaternion Representation", "rmse", "path",
              _rows((("IBS", "nominal"), ("IBS + d", "disturbed"), ("IBS+15%", "plus15"), ("IBS-15%", "minus15")),
                    _pair("ibs-quat")), _path_columns("q3"), TABLE_5_2),
    TableSpec("5.3", 5, "Position and ψ RMSE Values for the Two Paths under IBS Controller Based on Euler "
                        "Angles Representation", "rmse", "path",
              _rows((("IBS", "nominal"), ("IBS + d", "disturbed"), ("IBS+30%", "plus30"), ("IBS-30%", "minus30")),
                    _pair("ibs-euler")), _path_columns("ψ(deg.)"), TABLE_5_3),
    TableSpec("6.1", 6, "Quaternion Parameter RMSE Values under iLQR and LQR Controllers", "rmse", "attitude",
              (Row("iLQR (1)", "nominal", _att("ilqr-attitude"), 1),
               Row("iLQR (5)", "nominal", _att("ilqr-attitude"), 5),
               Row("LQR", "nominal", _att("lqr-attitude"))),
              ATTITUDE_COLUMNS, TABLE_6_1),
    TableSpec("6.2", 6, "Position and q3 RMSE Values for the Two Paths under iLQR and LQR Controllers",
              "rmse", "path",
              (Row("iLQR(1)", "nominal", _pair("ilqr"), 1),
               Row("iLQR(5)", "nominal", _pair("ilqr"), 5),
               Row("LQR", "nominal", _pair("lqr"))),
              _path_columns("q3"), TABLE_6_2),
)}


def thesis_values(scenario: str, condition: str, iterations: int | None = None) -> dict[str, dict[str, float]]:
    """{'rmse': {key: value}, 'max': {...}} in the results-JSON keys and units (ψ in rad), for
    what the thesis prints for this flight. Where rows differ only in iLQR iterations,
    `iterations=None` takes the first (iLQR (1))."""
    out: dict[str, dict[str, float]] = {"rmse": {}, "max": {}}
    for spec in TABLES.values():
        rows = [r for r in spec.rows if r.condition == condition and scenario in dict(r.scenarios).values()]
        if iterations is not None:
            rows = [r for r in rows if r.iterations in (iterations, None)]
        if not rows:
            continue
        row = rows[0]
        path = next(p for p, s in row.scenarios if s == scenario)
        for col in spec.columns:
            value = spec.thesis(row.label, col.label)
            if col.path == path and value is not None:
                out[spec.metric][col.key] = value / col.scale
    return out


# ---------------------------------------------------------------- formation (Chapters 4, 5, 6)
# The thesis prints no formation table: its formation results are figures (3-D team paths,
# quaternions or yaw, the leader–follower distance) and qualitative claims. `FORMATION` says
# which scenarios, conditions and iLQR iteration counts fly each formation figure family.


@dataclasses.dataclass(frozen=True)
class FormationRow:
    label: str                                 # "H∞ + d", "iLQR(5)", ...
    condition: str
    scenarios: tuple[tuple[str, str], ...]     # (path, scenario name)
    iterations: int | None = None

    def scenario_for(self, path: str) -> str:
        return dict(self.scenarios)[path]


@dataclasses.dataclass(frozen=True)
class FormationFamily:
    id: str                    # "hinf-quat-formation"
    chapter: str               # "4", "5", "6"
    section: str               # "4.4"
    title: str
    figures: str               # the thesis' figures this family reproduces
    rows: tuple[FormationRow, ...]

    @property
    def paths(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys(p for r in self.rows for p, _ in r.scenarios))

    @property
    def scenario_names(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys(s for r in self.rows for _, s in r.scenarios))


def _team_pair(prefix: str) -> tuple[tuple[str, str], ...]:
    return (("Path 1", f"{prefix}-formation1"), ("Path 2", f"{prefix}-formation2"))


def _team_rows(name: str, pct: int, prefix: str) -> tuple[FormationRow, ...]:
    """Nominal, both disturbed, ±pct % (Sections 4.4: ±20 %, 4.7: ±30 %), the leader only disturbed."""
    s = _team_pair(prefix)
    return (FormationRow(name, "nominal", s), FormationRow(f"{name} + d", "disturbed", s),
            FormationRow(f"{name} + {pct}%", f"plus{pct}", s), FormationRow(f"{name} − {pct}%", f"minus{pct}", s),
            FormationRow(f"{name} + d (leader only)", "leader-disturbed", s))


FORMATION: dict[str, FormationFamily] = {f.id: f for f in (
    FormationFamily("hinf-quat-formation", "4", "4.4", "Leader–follower formation under H∞, quaternion "
                    "representation", "Figures 4.2–4.10", _team_rows("H∞", 20, "hinf-quat")),
    # Section 4.7 flies "+30% / −30% model parameter uncertainty" (Section 4.4 flies ±20 %).
    FormationFamily("hinf-euler-formation", "4", "4.7", "Leader–follower formation under H∞, Euler angles "
                    "representation", "Figures 4.11–4.19", _team_rows("H∞", 30, "hinf-euler")),
    # 5.3.1.3: the same circumstances as Section 4.4 (disturbance, parameter uncertainty, leader only).
    FormationFamily("ibs-quat-formation", "5", "5.3.1.3", "Leader–follower formation under IBS, quaternion "
                    "representation", "Figures 5.14–5.22", _team_rows("IBS", 20, "ibs-quat")),
    # 5.3.2.2: "four different circumstances described in Section 4.7", Figure 5.36 the leader only.
    FormationFamily("ibs-euler-formation", "5", "5.3.2.2", "Leader–follower formation under IBS, Euler angles "
                    "representation", "Figures 5.29–5.36", _team_rows("IBS", 30, "ibs-euler")),
    # 6.5.3: nominal only; iLQR with 1 and 5 iterations as in Tables 6.1, 6.2.
    FormationFamily("ilqr-lqr-formation", "6", "6.5.3", "Leader–follower formation under iLQR and LQR",
                    "Figures 6.8–6.14",
                    (FormationRow("iLQR(1)", "nominal", _team_pair("ilqr"), 1),
                     FormationRow("iLQR(5)", "nominal", _team_pair("ilqr"), 5),
                     FormationRow("LQR", "nominal", _team_pair("lqr")))),
)}
