"""Building one simulated vehicle from a scenario and a condition.

Shared by the in-process runner and the `sim_vehicle serve` process, so that both fly the
same plant, the same firmware settings and the same sensor models.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from onboard.model.airframe import Airframe, load_airframe
from onboard.node import mocap_object_name
from sim_vehicle.vehicle.firmware import FirmwareSettings
from sim_vehicle.vehicle.firmware.settings import HlpSettings, SensorSettings
from sim_vehicle.links.serial_link import LinkParams
from sim_vehicle.vehicle.plant import Disturbances, ForcePulse, initial_state
from sim_vehicle.experiments.scenario import Condition, Scenario, VehicleSpec
from sim_vehicle.vehicle.hummingbird import SimulatedHummingbird
from sim_vehicle.vehicle.vicon import ViconEmulator


@dataclasses.dataclass
class VehicleSetup:
    spec: VehicleSpec
    airframe_nominal: Airframe
    airframe_truth: Airframe
    disturbances: Disturbances
    x0: np.ndarray
    firmware: FirmwareSettings


def disturbances_for(condition: Condition, airframe_truth: Airframe) -> Disturbances:
    # d as an angular acceleration acts on the body as the torque J·d (docs/errata.md E10).
    axes = (tuple(float(j) for j in airframe_truth.inertia_kg_m2) if condition.torque_units == "rad/s2"
            else (1.0, 1.0, 1.0))
    return Disturbances(
        force_pulses=tuple(ForcePulse(p.axis, p.magnitude_n, p.start_s, p.duration_s)
                           for p in condition.force_pulses),
        torque=condition.torque,
        torque_axes=axes,
    )


def vehicle_setup(scenario: Scenario, condition: Condition, spec: VehicleSpec) -> VehicleSetup:
    if not condition.acts_on(spec.id):
        condition = Condition("nominal")        # e.g. leader-disturbed: the followers fly undisturbed
    nominal = load_airframe(spec.airframe_path)
    # Parameter uncertainty lives in the truth only; the firmware and the controller keep
    # the nominal model (Section 3.3: "±30% model parameter uncertainties").
    truth = nominal.scaled(condition.mass_factor, condition.inertia_factor)
    airborne = spec.start == "airborne"
    x0 = initial_state(truth, position_m=spec.position_m, quaternion=spec.quaternion,
                       rotors="hover" if airborne else "off")
    imu = scenario.imu
    firmware = FirmwareSettings(
        hlp=HlpSettings(),
        sensors=dataclasses.replace(SensorSettings(), gyro_noise_rad_s=imu.gyro_noise_rad_s,
                                    accel_noise_m_s2=imu.accel_noise_m_s2,
                                    gyro_bias_rad_s=(imu.gyro_bias_rad_s,) * 3),
    )
    return VehicleSetup(spec, nominal, truth, disturbances_for(condition, truth), x0, firmware)


def make_vehicle(setup: VehicleSetup, seed: int) -> SimulatedHummingbird:
    return SimulatedHummingbird(setup.airframe_truth, setup.x0, disturbances=setup.disturbances,
                                firmware_settings=setup.firmware, seed=seed,
                                airframe_firmware=setup.airframe_nominal,
                                airborne=setup.spec.start == "airborne")


def make_vicon(scenario: Scenario, spec: VehicleSpec, seed: int) -> ViconEmulator:
    m = scenario.mocap
    outage = None if m.outage_start_s is None else (m.outage_start_s, m.outage_start_s + m.outage_duration_s)
    return ViconEmulator(m.rate_hz, position_noise_m=m.position_noise_m, rotation_noise_rad=m.rotation_noise_rad,
                         latency_s=m.latency_s, dropout=m.dropout, outage_s=outage, seed=seed,
                         object_name=mocap_object_name(spec.id))


def link_params(scenario: Scenario) -> LinkParams:
    return LinkParams(baud=scenario.link.baud, latency_s=scenario.link.latency_s, loss=scenario.link.loss)


def seeds(scenario: Scenario, vehicle_id: int, seed: int | None) -> dict[str, int]:
    """Independent, reproducible seeds per component."""
    base = np.random.SeedSequence([scenario.seed if seed is None else seed, vehicle_id])
    firmware, vicon, link = (int(s.generate_state(1)[0]) for s in base.spawn(3))
    return {"firmware": firmware, "vicon": vicon, "link": link}
