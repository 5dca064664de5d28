"""The declarative Setting descriptor: validation before sending, formatting, parsing."""

import math

import pytest

from rigctl.drivers.errors import ProtocolError, SettingOutOfRange
from rigctl.drivers.generator import FunctionGenerator
from rigctl.drivers.digitizer import Digitizer, DigitizerChannel
from rigctl.drivers.laser import LaserHead
from rigctl.drivers.properties import Setting, settings_of


class Fake:
    """Owner that records what would be sent and answers queries from a dict."""

    resource = "fake"
    level = Setting("LEV", "a level", unit="V", minimum=-1.0, maximum=2.5)
    count = Setting("CNT", "a count", kind=int, minimum=1, maximum=10)
    mode = Setting("MODE", "a mode", kind=str, choices=("LIN", "LOG"),
                   aliases={"LINEAR": "LIN"})
    flag = Setting("FLAG", "a flag", kind=bool)
    period = Setting("PW", "a period", kind=int, choices=(20, 50), set_template="{command},{value}",
                     query="PR")
    name = Setting("NAME", "free text", kind=str, fmt=lambda v: f'"{v}"')
    meas = Setting("MEAS", "read only", readonly=True)

    def __init__(self, replies=None):
        self.sent = []
        self.replies = replies or {}

    def _write_setting(self, setting, message):
        self.sent.append(message)

    def _query_setting(self, setting, message):
        self.sent.append(message)
        return self.replies[message]


@pytest.mark.parametrize("attr,value", [
    ("level", 2.6), ("level", -1.01), ("level", math.nan), ("level", math.inf), ("level", "1"),
    ("level", True), ("count", 0), ("count", 11), ("count", 2.5), ("mode", "CUBIC"),
    ("mode", 3), ("flag", "maybe"), ("flag", 2), ("period", 30), ("name", 'a"b'), ("name", "x;y"),
])
def test_out_of_range_is_refused_before_anything_is_sent(attr, value):
    f = Fake()
    with pytest.raises(SettingOutOfRange) as ei:
        setattr(f, attr, value)
    assert f.sent == []
    msg = str(ei.value)
    assert f"Fake.{attr}" in msg and repr(value) in msg and "allowed" in msg
    assert isinstance(ei.value, ValueError)


def test_error_message_names_range_and_unit():
    with pytest.raises(ValueError, match=r"Fake\.level = 3\.0 V refused: allowed \[-1, 2\.5\] V"):
        Fake().level = 3.0


def test_formatting_of_each_kind():
    f = Fake()
    f.level = 2.5
    f.level = 0.125
    f.level = -1
    f.count = 7
    f.mode = "linear"
    f.mode = "log"
    f.flag = True
    f.flag = 0
    f.period = 50
    f.name = "m/s^2"
    assert f.sent == ["LEV 2.5", "LEV 0.125", "LEV -1", "CNT 7", "MODE LIN", "MODE LOG",
                      "FLAG ON", "FLAG OFF", "PW,50", 'NAME "m/s^2"']


def test_parsing_replies():
    f = Fake({"LEV?": "+1.25000000000000E+00", "CNT?": "+3.0E+00", "MODE?": "LOG",
              "FLAG?": "1", "PR": "20", "NAME?": '"N"', "MEAS?": "0.5"})
    assert f.level == 1.25
    assert f.count == 3 and isinstance(f.count, int)
    assert f.mode == "LOG"
    assert f.flag is True
    assert f.period == 20
    assert f.name == "N"
    assert f.meas == 0.5
    with pytest.raises(AttributeError):
        f.meas = 1.0


@pytest.mark.parametrize("attr,reply", [("level", "abc"), ("count", "2.5"), ("mode", "CUBIC"),
                                        ("flag", "2")])
def test_unparseable_reply_is_a_protocol_error(attr, reply):
    cmd = {"level": "LEV?", "count": "CNT?", "mode": "MODE?", "flag": "FLAG?"}[attr]
    with pytest.raises(ProtocolError):
        getattr(Fake({cmd: reply}), attr)


def test_channel_commands_are_formatted_with_the_channel_number():
    class Parent(Fake):
        pass

    p = Parent()
    ch = DigitizerChannel(p, 3)
    ch.range = 5.0
    ch.coupling = "ac"
    ch.iepe = True
    assert p.sent == ["CHAN3:RANG 5", "CHAN3:COUP AC", "CHAN3:IEPE ON"]
    with pytest.raises(SettingOutOfRange, match="DigitizerChannel.range"):
        ch.range = 20.0
    assert len(p.sent) == 3


def test_every_driver_setting_is_declared_once_with_a_command():
    for cls in (FunctionGenerator, Digitizer, DigitizerChannel, LaserHead):
        s = settings_of(cls)
        assert s, cls
        for name, setting in s.items():
            assert setting.command and setting.name == name
            assert setting.describe()["allowed"]
    gen = settings_of(FunctionGenerator)
    assert gen["frequency"].command == "FREQ" and gen["frequency"].unit == "Hz"
    assert gen["sweep_start"].command == "FREQ:STAR"
    assert gen["burst_cycles"].command == "BURS:NCYC"


def test_configure_validates_everything_first():
    p = Fake()
    ch = DigitizerChannel(p, 1)
    with pytest.raises(SettingOutOfRange):
        ch.configure(coupling="AC", iepe=True, range=99.0)
    assert p.sent == []
