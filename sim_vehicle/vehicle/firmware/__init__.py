"""Emulated AscTec Hummingbird microcontrollers (HLP and LLP), 1 kHz, no I/O, no clock."""

from sim_vehicle.vehicle.firmware.board import AutopilotBoard
from sim_vehicle.vehicle.firmware.hlp import Hlp
from sim_vehicle.vehicle.firmware.llp import CommandKind, FusionSample, LlCommand, Llp, LlpMode
from sim_vehicle.vehicle.firmware.settings import FirmwareSettings, HlpSettings, LlpSettings, SensorSettings

__all__ = ["AutopilotBoard", "Hlp", "Llp", "LlpMode", "LlCommand", "CommandKind", "FusionSample",
           "FirmwareSettings", "HlpSettings", "LlpSettings", "SensorSettings"]
