"""The SCPI parser and error queue of the simulated instruments (no transport)."""

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rigctl.drivers.digitizer import unpack_block
from rigctl.sim.scpi import ErrorQueue, ScpiDevice, format_error

from sim_stub import StubPhysics, make_rig


@pytest.fixture(scope="module")
def devices():
    rig = make_rig(fast=True, physics=StubPhysics())      # servers not started
    return rig, rig.generator, rig.digitizer


def q(dev, msg):
    r = dev.handle_message(msg.encode() if isinstance(msg, str) else msg)
    return None if r is None else r


def err(dev):
    return dev.handle_message(b"SYST:ERR?").decode().strip()


def drain(dev):
    dev.errors.clear()


def test_short_and_long_forms_case_and_optional_nodes(devices):
    _, gen, _ = devices
    drain(gen)
    for form in ("FREQ 1234", "freq 1234", "FREQuency 1234", "FREQUENCY 1234",
                 "SOUR:FREQ 1234", "SOURce1:FREQuency:CW 1234", ":source:freq:cw 1234"):
        gen.handle_message(b"FREQ 1")
        assert gen.handle_message(form.encode()) is None, form
        assert q(gen, "FREQ?") == b"+1.23400000000000E+03\n", form
    assert len(gen.errors) == 0
    assert q(gen, "FREQU 1") is None and err(gen).startswith("-113,")   # neither short nor long
    assert q(gen, "SOUR2:FREQ 1") is None and err(gen).startswith("-114,")


def test_units_and_special_values(devices):
    _, gen, _ = devices
    drain(gen)
    cases = [("FREQ 1.5 KHZ", "FREQ?", 1500.0), ("FREQ 2MHZ", "FREQ?", 2e6),
             ("FREQ 250e-3", "FREQ?", 0.25), ("FREQ MAX", "FREQ?", 20e6),
             ("FREQ MIN", "FREQ?", 1e-6), ("FREQ DEF", "FREQ?", 1e3),
             ("VOLT 500 mVPP", "VOLT?", 0.5), ("VOLT 2 V", "VOLT?", 2.0),
             ("VOLT:OFFS -250MV", "VOLT:OFFS?", -0.25), ("SWE:TIME 20 ms", "SWE:TIME?", 0.02)]
    for cmd, query, expect in cases:
        assert gen.handle_message(cmd.encode()) is None
        assert float(q(gen, query)) == pytest.approx(expect), cmd
    assert len(gen.errors) == 0
    assert float(q(gen, "FREQ? MAX")) == 20e6
    gen.handle_message(b"VOLT:OFFS 0")


@pytest.mark.parametrize("msg,code", [
    ("FOO 1", -113), ("FREQ", -109), ("FREQ 1,2", -108), ("FREQ abc", -104),
    ("FREQ 1.2.3", -120), ("FREQ 1 V", -131), ("BURS:NCYC 3 HZ", -138), ("FREQ 1e9", -222),
    ("FREQ -5", -222), ("FUNC TRIANGLE", -224), ("OUTP MAYBE", -224), ("FREQ ,", -102),
    ("FREQ \"1", -150), ("FR%Q 1", -101), ("FREQ:", -102), ("ABCDEFGHIJKLMN 1", -112),
    ("OUTP3 ON", -114), ("*IDN", -113), ("VOLT:OFFS 4.99", -221), ("BURS:NCYC 2.5", -224),
])
def test_errors_go_to_the_queue_with_their_codes(devices, msg, code):
    _, gen, _ = devices
    drain(gen)
    gen.handle_message(b"*RST")
    assert gen.handle_message(msg.encode()) is None
    e = err(gen)
    assert e.startswith(f"{code},"), (msg, e)
    assert err(gen) == '+0,"No error"'


def test_non_ascii_is_invalid_character(devices):
    _, gen, _ = devices
    drain(gen)
    assert gen.handle_message(b"FREQ \xff1") is None
    assert err(gen).startswith("-101,")


def test_compound_messages_path_rule_and_joined_replies(devices):
    _, gen, _ = devices
    drain(gen)
    r = gen.handle_message(b"SWE:STAT OFF;TIME 2;SPAC LOG;TIME?;SPAC?;:FREQ 10;FREQ?;*OPC?")
    assert r == b"+2.00000000000000E+00;LOG;+1.00000000000000E+01;1\n"
    assert len(gen.errors) == 0
    # an error in one unit does not stop the others
    r = gen.handle_message(b"FOO;*IDN?;FREQ 1e12;FREQ?")
    assert r == b"rigctl,SIM-33500B,SIM0001,1.0;+1.00000000000000E+01\n"
    assert err(gen).startswith("-113,") and err(gen).startswith("-222,")


def test_error_queue_overflow_keeps_oldest_and_ends_with_350():
    dq = ErrorQueue(size=5)
    for i in range(8):
        dq.push(-100 - i)
    codes = [dq.pop()[0] for _ in range(6)]
    assert codes == [-100, -101, -102, -103, -350, 0]


def test_queue_overflow_through_the_device(devices):
    _, gen, _ = devices
    drain(gen)
    for _ in range(25):
        gen.handle_message(b"BOGUS")
    codes = [int(err(gen).split(",")[0]) for _ in range(21)]
    assert codes[:19] == [-113] * 19 and codes[19] == -350 and codes[20] == 0


def test_cls_esr_stb(devices):
    _, gen, _ = devices
    gen.handle_message(b"BOGUS")
    assert int(q(gen, "*STB?")) & 4
    assert int(q(gen, "*ESR?")) & 0x20
    gen.handle_message(b"*CLS")
    assert err(gen) == '+0,"No error"'
    assert int(q(gen, "*STB?")) == 0


def test_format_error():
    assert format_error((0, "No error")) == '+0,"No error"'
    assert format_error((-113, "Undefined header")) == '-113,"Undefined header"'


def test_canonical_names(devices):
    _, gen, dig = devices
    assert gen.canonical("frequency?") == "FREQ?"
    assert gen.canonical("SOUR1:FREQ:CW") == "FREQ"
    assert gen.canonical("SYSTem:ERRor:NEXT?") == "SYST:ERR?"
    assert gen.canonical("nonsense") is None
    assert dig.canonical("FETCh:DATA?") == "FETC?"
    assert dig.canonical("chan3:rang") == "CHAN:RANG"
    assert gen.canonical_headers(b"SWE:STAT ON;TIME 2;*IDN?;:FREQ?") == [
        "SWE:STAT", "SWE:TIME", "*IDN?", "FREQ?"]


def test_binary_block_reply_framing(devices):
    rig, _, dig = devices
    dig.handle_message(b"*RST;*CLS")
    dig.handle_message(b"INIT")
    r = dig.handle_message(b"FETC? 10")
    assert r[:1] == b"#" and r.endswith(b"\n")
    nd = int(r[1:2])
    length = int(r[2:2 + nd])
    payload = r[2 + nd:2 + nd + length]
    assert len(r) == 2 + nd + length + 1
    b = unpack_block(payload)
    assert b.n_samples == 10 and b.channels == (1, 2, 3) and b.first_sample == 0
    # a binary reply joined with a text reply in one message
    r = dig.handle_message(b"FETC? 5;ACQ:STAT?")
    assert r.endswith(b";RUN\n")
    dig.handle_message(b"ABOR")
    assert len(dig.errors) == 0
    # nothing acquired: an empty block and -230
    dig.handle_message(b"*RST")
    assert dig.handle_message(b"FETC?") == b"#10\n"
    assert dig.handle_message(b"SYST:ERR?").startswith(b"-230,")


# ---------------------------------------------------------------------------
# fuzzing: any input yields a reply or an error-queue entry, never a crash
# ---------------------------------------------------------------------------

MNEMONICS = ["FREQ", "FREQuency", "VOLT", "VOLT:OFFS", "FUNC", "OUTP", "SWE:STAT", "SWE:TIME",
             "SWE:SPAC", "FREQ:STAR", "FREQ:STOP", "BURS:STAT", "BURS:NCYC", "*IDN", "*RST",
             "*CLS", "*OPC", "SYST:ERR", "SOUR1", "SOUR", ":", "ACQ:SRAT", "ACQ:POIN",
             "ACQ:BLOC", "INIT", "TRIG", "*TRG", "ABOR", "FETC", "CHAN1:RANG", "CHAN9:STAT",
             "CHAN2:COUP", "CHAN3:IEPE", "CHAN1:SENS", "CHAN1:UNIT", "CHAN1:LAB", "TRIG:SOUR",
             "ACQ:STAT", "ACQ:AVA", "SYST:CHAN", "XYZ"]
PARAMS = ["1", "-1", "0.5", "1e3", "1e400", "MIN", "MAX", "DEF", "ON", "OFF", "SIN", "NOIS",
          "LOG", "BUS", "IMM", "AC", "DC", '"N"', "'x'", '"', "1 KHZ", "2 MVPP", "#15hello",
          "", " ", ",", "nan", "inf", "1.2.3", "12345678901234567890"]

unit = st.builds(lambda m, qm, ps: m + ("?" if qm else "") + ((" " + ",".join(ps)) if ps else ""),
                 st.sampled_from(MNEMONICS), st.booleans(),
                 st.lists(st.sampled_from(PARAMS), max_size=3))
grammar_messages = st.lists(unit, min_size=1, max_size=4).map(lambda us: ";".join(us).encode())
raw_messages = st.binary(max_size=80).map(lambda b: b.replace(b"\n", b""))
text_messages = st.text(alphabet=st.characters(min_codepoint=32, max_codepoint=126),
                        max_size=60).map(str.encode)
messages = st.one_of(grammar_messages, raw_messages, text_messages)


def _fully_valid(dev: ScpiDevice, msg: bytes) -> bool:
    """Every unit of the message names a known command (so no reply/error may be right)."""
    units = [u for u in msg.decode("latin-1").split(";") if u.strip()]
    return bool(units) and len(dev.canonical_headers(msg)) == len(units)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(msg=messages)
def test_fuzz_scpi_parser(devices, msg):
    rig, gen, dig = devices
    for dev in (gen, dig):
        before = dev.errors.total
        reply = dev.handle_message(msg)
        assert reply is None or (isinstance(reply, bytes) and reply.endswith(b"\n"))
        produced = reply is not None or dev.errors.total > before
        assert produced or _fully_valid(dev, msg) or not msg.strip(b" \t\r;"), msg
        assert dev.internal_errors == 0, dev.last_internal_error
        # still alive and answering
        dev.handle_message(b"ABOR;*RST")
        assert dev.handle_message(b"*IDN?").startswith(b"rigctl,")
        dev.errors.clear()
