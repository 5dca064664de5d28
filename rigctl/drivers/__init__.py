"""Instrument drivers of the shaker rig.

Drivers talk to instruments through adapters (:mod:`.adapters`); settings are
declared once as descriptors (:mod:`.properties`); failures raise the
exceptions of :mod:`.errors`; :mod:`.transcript` records and replays the
bytes exchanged; :mod:`.registry` finds a driver by the name a rig file gives
(built-in table + ``rigctl.drivers`` entry points).
"""

from .adapters import Adapter, SerialAdapter, VisaAdapter
from .amplifier import AmplifierStatus, AsciiPowerAmplifier, ManualAmplifier, PowerAmplifier
from .base import Identity
from .digitizer import DataBlock, Digitizer, DigitizerChannel
from .errors import (
                     ConnectionLost,
                     InstrumentError,
                     InstrumentTimeout,
                     ProtocolError,
                     RigError,
                     SettingOutOfRange,
                     TranscriptMismatch,
)
from .generator import FunctionGenerator
from .laser import LaserHead, LaserReading
from .properties import Measurement, Setting
from .transcript import RecordingAdapter, ReplayAdapter

__all__ = [
    "Adapter", "SerialAdapter", "VisaAdapter", "RecordingAdapter", "ReplayAdapter",
    "FunctionGenerator", "Digitizer", "DigitizerChannel", "DataBlock",
    "PowerAmplifier", "AsciiPowerAmplifier", "ManualAmplifier", "AmplifierStatus", "LaserHead", "LaserReading",
    "Identity", "Setting", "Measurement", "RigError", "ConnectionLost", "InstrumentTimeout", "InstrumentError",
    "ProtocolError", "SettingOutOfRange", "TranscriptMismatch",
]
