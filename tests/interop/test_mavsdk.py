"""MAVSDK (the native `mavsdk` >= 4 binding, asyncio API) flies the SITL vehicle.

MAVSDK listens on the vehicle's API port (`udpin://0.0.0.0:<port>`, the vehicle speaks
first) and must see a healthy PX4 multicopter; then arm, take off, offboard, a 3-waypoint
mission, return to launch, landing and disarm; then parameter get/set round trips.
Every await has a timeout, so a misbehaving vehicle fails the test fast instead of
hanging it. Each test makes its own Mavsdk instance (and thread pool) in `asyncio.run`.
"""

from __future__ import annotations

import asyncio
import math
import time

import pytest

mavsdk = pytest.importorskip("mavsdk", minversion="4")

from mavsdk.asyncio import Autopilot, ComponentType, Configuration, Mavsdk, Vehicle  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.mission import MissionAsync, MissionItem, MissionPlan  # noqa: E402
from mavsdk.asyncio.plugins.offboard import OffboardAsync, PositionNedYaw  # noqa: E402
from mavsdk.asyncio.plugins.param import ParamAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync  # noqa: E402

pytestmark = pytest.mark.processes

TAKEOFF_ALT_M = 1.5
EARTH_R_M = 6378137.0


async def _t(aw, timeout_s: float = 5.0):
    """`aw` with a timeout: a failure fails fast, never hangs."""
    return await asyncio.wait_for(aw, timeout_s)


async def _until(what: str, probe, ok, timeout_s: float, period_s: float = 0.1):
    """Poll `probe()` (a coroutine function) until `ok(value)`; the last value."""
    deadline = time.monotonic() + timeout_s
    value = None
    while True:
        value = await _t(probe(), 5.0)
        if ok(value):
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"{what}: not within {timeout_s:g} s (last: {value!r})")
        await asyncio.sleep(period_s)


class Drone:
    def __init__(self, mav: Mavsdk, system):
        self.mav, self.system = mav, system
        self.telemetry = TelemetryAsync(system)
        self.action = ActionAsync(system)
        self.offboard = OffboardAsync(system)
        self.mission = MissionAsync(system)
        self.param = ParamAsync(system)

    def close(self) -> None:
        """Destroy the plugins here, before the Mavsdk instance: left to the garbage
        collector, a plugin may be destroyed on an executor thread while Mavsdk.destroy()
        runs on this one, and the native library aborts the process (seen with 4.1.0)."""
        for plugin in (self.telemetry, self.action, self.offboard, self.mission, self.param):
            plugin.destroy()


async def _connect(port: int, body):
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as mav:
        await _t(mav.add_any_connection(f"udpin://0.0.0.0:{port}"))
        system = await _t(mav.first_autopilot(timeout_s=10.0), 12.0)
        assert system is not None, "no autopilot heartbeat within 10 s"
        assert await _t(system.is_connected())
        drone = Drone(mav, system)
        try:
            await body(drone)
        finally:
            drone.close()


def _run(sitl, body, timeout_s: float):
    async def main():
        await asyncio.wait_for(_connect(sitl.api_port, body), timeout_s)
    try:
        asyncio.run(main())
    except BaseException:
        print(sitl.logs())
        raise


def _healthy(h) -> bool:
    return (h.is_gyrometer_calibration_ok and h.is_accelerometer_calibration_ok and h.is_magnetometer_calibration_ok
            and h.is_local_position_ok and h.is_global_position_ok and h.is_home_position_ok and h.is_armable)


def _offset(lat_deg: float, lon_deg: float, north_m: float, east_m: float) -> tuple[float, float]:
    dlat = math.degrees(north_m / EARTH_R_M)
    dlon = math.degrees(east_m / (EARTH_R_M * math.cos(math.radians(lat_deg))))
    return lat_deg + dlat, lon_deg + dlon


def test_mavsdk_sees_a_healthy_px4_multicopter(sitl):
    async def body(d: Drone):
        assert await d.system.get_system_id() == sitl.sysid
        assert await d.system.autopilot_type() == Autopilot.PX4
        assert await d.system.vehicle_type() == Vehicle.MULTICOPTER
        health = await _until("health", d.telemetry.health, _healthy, 15.0)
        assert health.is_global_position_ok and health.is_home_position_ok and health.is_local_position_ok
        assert await _until("health_all_ok", d.telemetry.health_all_ok, bool, 5.0)
        assert not await _t(d.telemetry.armed())
        assert not await _t(d.telemetry.in_air())
        assert await _t(d.telemetry.flight_mode()) == FlightMode.HOLD
        home = await _until("home", d.telemetry.home, lambda h: math.isfinite(h.latitude_deg), 5.0)
        assert abs(home.relative_altitude_m) < 0.05
    _run(sitl, body, 40.0)


def _takeoff_offboard_mission_and_return(sitl):
    """The flight of the interop test, as a body for _run (any command mode)."""
    async def body(d: Drone):
        t0 = time.monotonic()
        laps = []

        def lap(what):
            laps.append(f"{what} {time.monotonic() - t0:.1f}s")
            print(laps[-1])

        # on the ground, disarmed, healthy
        await _until("health", d.telemetry.health, _healthy, 15.0)
        assert not await _t(d.telemetry.armed()) and not await _t(d.telemetry.in_air())
        home = await _t(d.telemetry.home())

        # take-off
        await _t(d.action.set_takeoff_altitude(TAKEOFF_ALT_M))
        assert await _t(d.action.get_takeoff_altitude()) == pytest.approx(TAKEOFF_ALT_M)
        await _t(d.action.arm())
        assert await _until("armed", d.telemetry.armed, bool, 3.0)
        await _t(d.action.takeoff())
        await _until("in air", d.telemetry.in_air, bool, 10.0)
        await _until("take-off altitude", d.telemetry.position,
                     lambda p: abs(p.relative_altitude_m - TAKEOFF_ALT_M) < 0.2, 20.0)
        # PX4 goes to Hold once the take-off altitude is reached, and stays there
        await _until("hold after take-off", d.telemetry.flight_mode, lambda m: m == FlightMode.HOLD, 15.0)
        await asyncio.sleep(1.0)
        pos = await _t(d.telemetry.position())
        assert abs(pos.relative_altitude_m - TAKEOFF_ALT_M) < 0.2, pos
        assert await _t(d.telemetry.in_air())
        lap(f"holding at {pos.relative_altitude_m:.2f} m")

        # offboard: a local NED position 1 m north, 0.5 m east at the take-off altitude
        target = PositionNedYaw(1.0, 0.5, -TAKEOFF_ALT_M, 0.0)
        await _t(d.offboard.set_position_ned(target))
        await _t(d.offboard.start())
        assert await _t(d.offboard.is_active())
        await _until("offboard mode", d.telemetry.flight_mode, lambda m: m == FlightMode.OFFBOARD, 5.0)

        def there(pv):
            p = pv.position
            return math.dist((p.north_m, p.east_m, p.down_m), (target.north_m, target.east_m, target.down_m)) < 0.15
        pv = await _until("offboard target", d.telemetry.position_velocity_ned, there, 20.0)
        lap(f"offboard at {pv.position.north_m:.2f}, {pv.position.east_m:.2f}, {pv.position.down_m:.2f}")
        await _t(d.offboard.stop())
        await _until("hold after offboard", d.telemetry.flight_mode, lambda m: m == FlightMode.HOLD, 5.0)

        # mission: 3 waypoints around home, 1.5 m above it
        corners = [(0.0, 1.0), (1.0, 1.0), (0.0, 0.0)]
        items = []
        for north, east in corners:
            lat, lon = _offset(home.latitude_deg, home.longitude_deg, north, east)
            items.append(MissionItem(latitude_deg=lat, longitude_deg=lon, relative_altitude_m=TAKEOFF_ALT_M,
                                     speed_m_s=0.8, is_fly_through=False, acceptance_radius_m=0.15,
                                     yaw_deg=0.0, loiter_time_s=0.0,
                                     vehicle_action=MissionItem.VehicleAction.NONE))
        await _t(d.mission.set_return_to_launch_after_mission(False))
        await _t(d.mission.upload_mission(MissionPlan(items)), 10.0)
        await _t(d.mission.start_mission())
        await _until("mission mode", d.telemetry.flight_mode, lambda m: m == FlightMode.MISSION, 5.0)
        progress = await _until("mission finished", d.mission.mission_progress,
                                lambda p: p.current == p.total == len(items), 40.0, 0.2)
        assert await _t(d.mission.is_mission_finished())
        lap(f"mission {progress.current}/{progress.total}")

        # return to launch, land, disarm
        await _t(d.action.return_to_launch())
        await _until("return mode", d.telemetry.flight_mode,
                     lambda m: m in (FlightMode.RETURN_TO_LAUNCH, FlightMode.LAND), 5.0)
        await _until("landed", d.telemetry.in_air, lambda v: not v, 40.0, 0.2)
        await _until("disarmed", d.telemetry.armed, lambda v: not v, 15.0, 0.2)
        pos = await _t(d.telemetry.position_velocity_ned())
        lap(f"landed at {pos.position.north_m:.2f}, {pos.position.east_m:.2f}, {pos.position.down_m:.2f}")
        assert math.hypot(pos.position.north_m - home.local_north_m, pos.position.east_m - home.local_east_m) < 0.3
    return body


def test_mavsdk_flies_takeoff_offboard_mission_and_return(sitl):
    _run(sitl, _takeoff_offboard_mission_and_return(sitl), 150.0)


@pytest.mark.slow
def test_mavsdk_flies_the_same_flight_in_the_attitude_command_mode(tmp_path):
    """The same flight with TDM_CMD_MODE = 1: CONTROL_LL to the LLP's own attitude
    controller, the packet of the stock ETH firmware; the vehicle took no Tandem
    thrust/torque packet."""
    import json
    from tests.support.sitl_run import sitl as start
    with start(1, "--param", "TDM_CMD_MODE=1", tmp=tmp_path) as s:
        inner = _takeoff_offboard_mission_and_return(s)

        async def body(d: Drone):
            assert await _t(d.param.get_param_int("TDM_CMD_MODE")) == 1
            await inner(d)
        _run(s, body, 150.0)
        work = s.work
    summary = next(work.glob("vehicle*.json"))     # written when the launcher stopped its vehicle
    counters = json.loads(summary.read_text())
    assert counters["thrust_torque_packets"] == 0 and counters["control_ll_packets"] > 1000, counters


def test_mavsdk_parameters_round_trip(sitl):
    async def body(d: Drone):
        assert await _t(d.param.get_param_int("MAV_SYS_ID")) == sitl.sysid
        old_alt = await _t(d.param.get_param_float("MIS_TAKEOFF_ALT"))
        await _t(d.param.set_param_float("MIS_TAKEOFF_ALT", 2.0))
        assert await _t(d.param.get_param_float("MIS_TAKEOFF_ALT")) == 2.0
        await _t(d.param.set_param_float("MIS_TAKEOFF_ALT", old_alt))
        assert await _t(d.param.get_param_float("MIS_TAKEOFF_ALT")) == old_alt

        old_path = await _t(d.param.get_param_int("TDM_PATH"))
        new_path = 0 if old_path != 0 else 1
        await _t(d.param.set_param_int("TDM_PATH", new_path))
        assert await _t(d.param.get_param_int("TDM_PATH")) == new_path
        await _t(d.param.set_param_int("TDM_PATH", old_path))
        assert await _t(d.param.get_param_int("TDM_PATH")) == old_path

        # wrong type and out of range are refused, the value stays
        with pytest.raises(Exception):
            await _t(d.param.set_param_float("TDM_PATH", 1.0), 10.0)
        with pytest.raises(Exception):
            await _t(d.param.set_param_float("MIS_TAKEOFF_ALT", 99.0), 10.0)
        assert await _t(d.param.get_param_float("MIS_TAKEOFF_ALT")) == old_alt

        params = await _t(d.param.get_all_params(), 15.0)
        names = {p.name for p in params.int_params} | {p.name for p in params.float_params}
        assert {"MAV_SYS_ID", "MIS_TAKEOFF_ALT", "TDM_PATH", "RTL_RETURN_ALT"} <= names
    _run(sitl, body, 60.0)
