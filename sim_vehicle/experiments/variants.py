"""One flight's variant of a scenario: the factors a campaign sweeps, applied to the Scenario
and its condition (dataclasses.replace), so that `sim_vehicle fly` and `sim_vehicle sweep`
build exactly the same flight from the same values.

    apply_factors(scenario, "nominal", {"mass_factor": 1.2, "push_n": 3.0, "link_loss": 0.1})

Where each factor lives (configs/campaigns/README.md has the table):

* ``mass_factor``, ``inertia_factor`` multiply the condition's own (the truth only; the
  controller keeps the nominal model, Section 3.3);
* ``push_n`` adds the scenario's ``disturbed`` force pulses (their axes, signs and times)
  with magnitude ``push_n`` each; a scenario without them gets one +x pulse of 0.25 s at
  half its duration;
* ``torque_disturbance`` = ``none`` | ``d1`` (3.27) | ``d2`` (3.28) sets the condition's torque;
* ``mocap_noise_m`` the Vicon position noise ([sensors.mocap] position_noise_m);
* ``link_loss``, ``link_delay_ms``, ``link_jitter_ms``, ``link_burst_s`` the team's MAVLink
  links ([mavlink_link], sim_vehicle/links/impairment.py) — formations only;
* ``d_m``, ``rho_deg``, ``sigma_deg`` every follower's distance, incidence and bearing
  (thesis 4.2.1) — formations only;
* ``controller``, ``gains``, ``iterations`` the law of every vehicle that flies the
  scenario's own; ``duration_s`` the flight's length.

Every refusal is a VariantError naming the factor and the reason.
"""

from __future__ import annotations

import dataclasses
import math

from sim_vehicle.experiments.scenario import ForcePulseSpec, Scenario

DEFAULT_PUSH_S = 0.25
TORQUE_CHOICES = ("none", "d1", "d2")
LINK_FIELDS = {"link_loss": "loss", "link_delay_ms": "delay_ms", "link_jitter_ms": "jitter_ms",
               "link_burst_s": "burst_s"}
FORMATION_FIELDS = ("d_m", "rho_deg", "sigma_deg")
VARIANT_FACTORS = ("controller", "gains", "iterations", "duration_s", "mass_factor", "inertia_factor",
                   "push_n", "torque_disturbance", "mocap_noise_m", *LINK_FIELDS, *FORMATION_FIELDS)


class VariantError(ValueError):
    """A factor cannot be applied to this scenario; carries the factor and the reason."""

    def __init__(self, factor: str, reason: str):
        self.factor, self.reason = factor, reason
        super().__init__(f"{factor}: {reason}")


def push_pulses(scenario: Scenario, push_n: float) -> tuple[ForcePulseSpec, ...]:
    """The pulses `push_n` stands for: the scenario's `disturbed` ones at magnitude push_n."""
    if push_n == 0.0:
        return ()
    template = scenario.conditions.get("disturbed")
    if template is not None and template.force_pulses:
        return tuple(dataclasses.replace(p, magnitude_n=math.copysign(push_n, p.magnitude_n))
                     for p in template.force_pulses)
    return (ForcePulseSpec("x", push_n, scenario.duration_s / 2.0, DEFAULT_PUSH_S),)


def apply_factors(scenario: Scenario, condition: str, factors: dict) -> Scenario:
    """The scenario whose condition `condition` (and settings) carry `factors`; raises
    VariantError. Factors not given keep the scenario's values, so {} is the scenario itself."""
    unknown = sorted(set(factors) - set(VARIANT_FACTORS))
    if unknown:
        raise VariantError(unknown[0], f"not a flight factor (known: {', '.join(VARIANT_FACTORS)})")
    sc = scenario
    f = {k: v for k, v in factors.items() if v is not None}
    if "controller" in f or "gains" in f:
        from sim_vehicle.experiments.scenario import _build_controller
        ctrl, gains = f.get("controller", sc.controller), f.get("gains", sc.gains)
        vehicles = tuple(dataclasses.replace(v, controller=ctrl, gains=gains)
                         if (v.controller, v.gains) == (sc.controller, sc.gains) else v for v in sc.vehicles)
        iterations = sc.iterations if ctrl == sc.controller else None
        sc = dataclasses.replace(sc, controller=ctrl, gains=gains, vehicles=vehicles, iterations=iterations)
        try:
            _build_controller(ctrl, gains, sc.controller_options)
        except Exception as exc:  # noqa: BLE001 - ConfigError, KeyError, ValueError: the reason
            raise VariantError("gains" if "gains" in f else "controller",
                               f"{ctrl!r} with gains {gains!r}: {getattr(exc, 'reason', exc)}") from None
    if "iterations" in f:
        try:
            sc = sc.with_iterations(int(f["iterations"]))
        except Exception as exc:  # noqa: BLE001
            raise VariantError("iterations", f"{sc.controller!r}: {getattr(exc, 'reason', exc)}") from None
    if "duration_s" in f:
        d = float(f["duration_s"])
        if not d > sc.capture_s:
            raise VariantError("duration_s", f"must be longer than the scenario's capture_s ({sc.capture_s:g} s), got {d:g}")
        sc = dataclasses.replace(sc, duration_s=d)
    cond = sc.condition(condition)
    cond_changes = {}
    if "mass_factor" in f:
        cond_changes["mass_factor"] = cond.mass_factor * float(f["mass_factor"])
    if "inertia_factor" in f:
        cond_changes["inertia_factor"] = cond.inertia_factor * float(f["inertia_factor"])
    if "push_n" in f:
        cond_changes["force_pulses"] = cond.force_pulses + push_pulses(sc, float(f["push_n"]))
    if "torque_disturbance" in f:
        t = f["torque_disturbance"]
        if t not in TORQUE_CHOICES:
            raise VariantError("torque_disturbance", f"must be one of {', '.join(TORQUE_CHOICES)} (got {t!r})")
        cond_changes["torque"] = None if t == "none" else t
    if cond_changes:
        sc = dataclasses.replace(sc, conditions={**sc.conditions,
                                                 condition: dataclasses.replace(cond, **cond_changes)})
    if "mocap_noise_m" in f:
        sc = dataclasses.replace(sc, mocap=dataclasses.replace(sc.mocap, position_noise_m=float(f["mocap_noise_m"])))
    links = {LINK_FIELDS[k]: float(f[k]) for k in LINK_FIELDS if k in f}
    geometry = {k: float(f[k]) for k in FORMATION_FIELDS if k in f}
    if (links or geometry) and sc.formation is None:
        raise VariantError(next(iter([k for k in LINK_FIELDS if k in f] + [k for k in FORMATION_FIELDS if k in f])),
                           f"scenario {sc.name!r} has no [formation]: the team links and geometry are a formation's")
    if links:
        from sim_vehicle.links.impairment import Impairment
        base = sc.mavlink_link or Impairment.none()
        try:
            sc = dataclasses.replace(sc, mavlink_link=dataclasses.replace(base, **links))
        except ValueError as exc:
            key = next(k for k, v in LINK_FIELDS.items() if v in str(exc).split()[0]) if links else "link_loss"
            raise VariantError(key, str(exc)) from None
    if geometry:
        followers = {}
        for vid, fs in sc.formation.followers.items():
            followers[vid] = dataclasses.replace(
                fs,
                distance_m=geometry.get("d_m", fs.distance_m),
                incidence_rad=math.radians(geometry["rho_deg"]) if "rho_deg" in geometry else fs.incidence_rad,
                bearing_rad=math.radians(geometry["sigma_deg"]) if "sigma_deg" in geometry else fs.bearing_rad)
        sc = dataclasses.replace(sc, formation=dataclasses.replace(sc.formation, followers=followers))
    return sc


def fly_arguments(factors: dict) -> list[str]:
    """The `sim_vehicle fly` options that apply `factors` (cli.py adds them; repr() of a float
    reads back to the same float, so the command re-flies the very same flight)."""
    words: list[str] = []
    for name in VARIANT_FACTORS:
        if name not in factors or factors[name] is None:
            continue
        v = factors[name]
        opt = {"d_m": "--distance-m", "rho_deg": "--incidence-deg", "sigma_deg": "--bearing-deg"}.get(
            name, "--" + name.replace("_", "-"))
        words += [opt, v if isinstance(v, str) else repr(int(v) if name == "iterations" else float(v))]
    return words
