"""Every path scenario of every law in both command modes: caught, after-capture RMSE per axis.

    python benchmarks/command_mode_compare.py [--scenario NAME ...] [--condition nominal] [--json FILE]

Flies `fly_in_process(load_scenario(name).with_command_mode(mode), condition)` for mode
thrust-torque (CONTROL_THRUST_TORQUE, the law's torques mixed by the HLP) and attitude
(CONTROL_LL: the law's q_d and f to the emulated LLP's own attitude controller), and prints
the markdown table of docs/results.md ("Command modes"): per scenario and mode, whether the
flight was caught (`caught_s` not null), the capture time and the after-capture RMSE of x,
y, z (m). The scenarios default to every single-vehicle `kind = "path"` scenario in
configs/scenarios. Deterministic (seeded); one flight per cell. `--link-latency-s L` flies
them with the serial link's latency replaced by L (each way): how much delay each mode takes.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sim_vehicle.flights.runner import fly_in_process  # noqa: E402
from sim_vehicle.experiments.scenario import available_scenarios, load_scenario  # noqa: E402

MODES = ("thrust-torque", "attitude")


def path_scenarios() -> list[str]:
    out = []
    for name in available_scenarios():
        sc = load_scenario(name)
        if sc.kind == "path" and len(sc.vehicles) == 1 and sc.formation is None:
            out.append(name)
    return out


def fly(name: str, mode: str, condition: str, link_latency_s: float | None = None) -> dict:
    sc = load_scenario(name).with_command_mode(mode)
    if link_latency_s is not None:
        import dataclasses
        sc = dataclasses.replace(sc, link=dataclasses.replace(sc.link, latency_s=link_latency_s))
    d = fly_in_process(sc, condition).to_json()
    v = d["vehicles"]["1"]
    r = v["rmse_after_capture"]
    return {"scenario": name, "mode": mode, "controller": d["controller"], "caught_s": d["caught_s"],
            "x_m": r["x_m"], "y_m": r["y_m"], "z_m": r["z_m"],
            "command_timeouts": v["link"]["command_timeouts"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", action="append", default=None)
    ap.add_argument("--condition", default="nominal")
    ap.add_argument("--link-latency-s", type=float, default=None,
                    help="replace the scenario's serial-link latency (each way), e.g. 0.04")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    names = args.scenario or path_scenarios()
    rows = []
    print("| scenario | law | thrust-torque caught (s) | x / y / z RMSE (m) | attitude caught (s) | x / y / z RMSE (m) |")
    print("|---|---|---|---|---|---|")
    for name in names:
        cells = {m: fly(name, m, args.condition, args.link_latency_s) for m in MODES}
        rows += list(cells.values())

        def fmt(c):
            caught = "not caught" if c["caught_s"] is None else f"{c['caught_s']:.2f}"
            return caught, f"{c['x_m']:.4f} / {c['y_m']:.4f} / {c['z_m']:.4f}"
        a, b = fmt(cells["thrust-torque"]), fmt(cells["attitude"])
        print(f"| {name} | {cells['attitude']['controller']} | {a[0]} | {a[1]} | {b[0]} | {b[1]} |", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps({"condition": args.condition, "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
