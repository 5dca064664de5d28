"""Multi-channel digitizer driver (SCPI over VISA) and its data block format.

Commands (short forms; ``<n>`` is the channel number, 1-based):

==========================  ===============================================
``ACQ:SRAT <Hz>``           sample rate; the instrument coerces to its
                            base rate / k (k = 1 … 5120), 10 Hz … base rate
``ACQ:POIN <n>``            samples per acquisition, 0 = continuous
``ACQ:BLOC <n>``            default samples per ``FETC?`` (1 … 65536)
``ACQ:STAT?``               ``IDLE`` | ``WAIT`` (armed) | ``RUN`` | ``DONE``
``ACQ:AVA?``                samples buffered (per channel)
``TRIG:SOUR IMM|BUS``       start at ``INIT`` (IMM) or at ``TRIG``/``*TRG`` (BUS)
``INIT``                    arm (start at once if the source is IMM)
``TRIG``                    trigger an armed acquisition (BUS source)
``ABOR``                    stop; buffered samples can still be fetched
``FETC? [<n>]``             one data block of exactly n samples (default
                            ``ACQ:BLOC``; fewer only at the end of a finite
                            acquisition or after ``ABOR``)
``SYST:CHAN?``              number of input channels
``CHAN<n>:STAT ON|OFF``     channel included in blocks
``CHAN<n>:RANG <V>``        input range ±V (coerced up to 0.1, 1 or 10 V)
``CHAN<n>:COUP AC|DC``      coupling
``CHAN<n>:IEPE ON|OFF``     IEPE excitation current (needs AC coupling)
``CHAN<n>:SENS <V/EU>``     transducer sensitivity (metadata, V per unit)
``CHAN<n>:UNIT "<text>"``   engineering unit of the transducer
``CHAN<n>:LAB?``            signal wired to the input (e.g. ``"force"``)
==========================  ===============================================

``FETC?`` blocks until the samples exist (unless the simulator runs faster
than real time).  While the digitizer waits for a BUS trigger and nothing is
buffered, ``FETC?`` fails at once with −214 *Trigger deadlock*; with nothing
acquired and nothing buffered it fails with −230 *Data stale*.  A failing
``FETC?`` still answers, with an empty block ``#10``; the driver then reads
the error queue and raises :class:`~rigctl.drivers.errors.InstrumentError`.

Data block (``FETC?`` reply)
----------------------------

The reply is an IEEE 488.2 definite-length block ``#<d><len><payload>``
followed by LF.  The payload, all little-endian:

======  =====  =========  ====================================================
offset  size   type       field
======  =====  =========  ====================================================
0       4      char[4]    magic ``RGD1``
4       2      u16        header size in bytes (48)
6       2      u16        number of channels in the block, C
8       4      u32        channel mask: bit n−1 set ⇔ channel n present;
                          columns are in ascending channel order
12      4      u32        overload mask: bit n−1 set ⇔ channel n was over its
                          range, or its sensor reported overload, somewhere
                          in this block
16      4      u32        flags: bit 0 OVERRUN (samples were discarded
                          before this block because the buffer was full);
                          bit 1 END (last block of a finite acquisition)
20      4      u32        number of samples per channel, N
24      8      u64        sample counter of the first sample, counted from
                          the trigger (first sample after trigger = 0)
32      8      f64        sample rate, Hz
40      8      f64        instrument time of the trigger, s
48      4·N·C  float32    samples in volts at the input, sample-major
                          (N rows of C values)
end     4      u32        CRC-32 (zlib) of all preceding payload bytes
======  =====  =========  ====================================================

Consecutive blocks are continuous when ``first_sample`` equals the previous
block's ``first_sample + N``; :meth:`Digitizer.fetch` computes the gap and
sets :attr:`DataBlock.gap` (0 when continuous).
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass, field

import numpy as np

from .adapters import VisaAdapter
from .base import Channel, ScpiInstrument
from .errors import InstrumentError, ProtocolError
from .properties import Measurement, Setting

MAGIC = b"RGD1"
HEADER = struct.Struct("<4sHHIIIIQdd")
HEADER_SIZE = HEADER.size            # 48
FLAG_OVERRUN = 0x1
FLAG_END = 0x2
MAX_CHANNELS = 32
MAX_BLOCK = 65536


@dataclass
class DataBlock:
    first_sample: int
    data: np.ndarray                     # (n_samples, n_channels) float32, volts
    channels: tuple[int, ...]
    overload: dict[int, bool]
    sample_rate: float
    trigger_time_s: float = 0.0
    overrun: bool = False
    end: bool = False
    #: samples missing before this block (None for the first block after INIT)
    gap: int | None = None
    labels: dict[int, str] = field(default_factory=dict)

    @property
    def n_samples(self) -> int:
        return int(self.data.shape[0])

    @property
    def next_sample(self) -> int:
        return self.first_sample + self.n_samples

    def column(self, channel: int) -> np.ndarray:
        return self.data[:, self.channels.index(channel)]

    def by_label(self) -> dict[str, np.ndarray]:
        """Columns by signal name (``CHAN<n>:LAB?``; ``"ch<n>"`` if unknown)."""
        return {self.labels.get(ch, f"ch{ch}"): self.data[:, i]
                for i, ch in enumerate(self.channels)}

    def overload_by_label(self) -> dict[str, bool]:
        return {self.labels.get(ch, f"ch{ch}"): self.overload[ch] for ch in self.channels}


def pack_block(first_sample: int, data: np.ndarray, channels, overload_channels=(),
               sample_rate: float = 0.0, trigger_time_s: float = 0.0,
               overrun: bool = False, end: bool = False) -> bytes:
    """Build a block payload (used by the simulator; the format above)."""
    data = np.ascontiguousarray(data, dtype="<f4")
    channels = tuple(int(c) for c in channels)
    if data.ndim != 2 or data.shape[1] != len(channels):
        raise ValueError("data must be (n_samples, n_channels)")
    cmask = 0
    for c in channels:
        cmask |= 1 << (c - 1)
    omask = 0
    for c in overload_channels:
        omask |= 1 << (int(c) - 1)
    flags = (FLAG_OVERRUN if overrun else 0) | (FLAG_END if end else 0)
    head = HEADER.pack(MAGIC, HEADER_SIZE, len(channels), cmask, omask, flags,
                       data.shape[0], int(first_sample), float(sample_rate),
                       float(trigger_time_s))
    body = head + data.tobytes()
    return body + struct.pack("<I", zlib.crc32(body) & 0xFFFFFFFF)


def unpack_block(payload: bytes, resource: str = "?") -> DataBlock:
    """Parse a block payload; :class:`ProtocolError` if it is damaged."""
    if len(payload) < HEADER_SIZE + 4:
        raise ProtocolError(resource, f"data block too short ({len(payload)} bytes)", payload)
    (magic, hsize, nch, cmask, omask, flags, n, first, rate,
     t0) = HEADER.unpack_from(payload, 0)
    if magic != MAGIC or hsize != HEADER_SIZE:
        raise ProtocolError(resource, "bad data block header", payload[:16])
    expected = HEADER_SIZE + 4 * n * nch + 4
    if len(payload) != expected:
        raise ProtocolError(resource, f"data block size {len(payload)} != {expected}",
                            payload[:16])
    (crc,) = struct.unpack_from("<I", payload, expected - 4)
    if zlib.crc32(payload[:-4]) & 0xFFFFFFFF != crc:
        raise ProtocolError(resource, "data block CRC mismatch (garbled)", payload[:16])
    channels = tuple(i + 1 for i in range(MAX_CHANNELS) if cmask >> i & 1)
    if len(channels) != nch:
        raise ProtocolError(resource, "channel mask does not match channel count",
                            payload[:16])
    data = np.frombuffer(payload, dtype="<f4", count=n * nch,
                         offset=HEADER_SIZE).reshape(n, nch)
    overload = {c: bool(omask >> (c - 1) & 1) for c in channels}
    return DataBlock(first_sample=int(first), data=data, channels=channels,
                     overload=overload, sample_rate=float(rate), trigger_time_s=float(t0),
                     overrun=bool(flags & FLAG_OVERRUN), end=bool(flags & FLAG_END))


class StreamCounter:
    """Continuity of a block stream: ``gap`` = first sample − the expected one."""

    def __init__(self) -> None:
        self.expected: int | None = None

    def restart(self) -> None:
        self.expected = None

    def place(self, block: DataBlock, labels: dict[int, str]) -> DataBlock:
        block.labels = labels
        if self.expected is not None:
            block.gap = block.first_sample - self.expected
        self.expected = block.next_sample
        return block


def stream_blocks(fetch, n: int | None = None, max_blocks: int | None = None):
    """Blocks from ``fetch(n)`` until the END flag or ``max_blocks`` (any backend)."""
    count = 0
    while max_blocks is None or count < max_blocks:
        block = fetch(n)
        count += 1
        yield block
        if block.end:
            return


def _quoted(v: str) -> str:
    return f'"{v}"'


class DigitizerChannel(Channel):
    enabled = Setting("CHAN{ch}:STAT", "Channel included in data blocks", kind=bool)
    range = Setting("CHAN{ch}:RANG", "Input range (±V)", unit="V", minimum=1e-3, maximum=10.0)
    coupling = Setting("CHAN{ch}:COUP", "Input coupling", kind=str, choices=("AC", "DC"))
    iepe = Setting("CHAN{ch}:IEPE", "IEPE excitation current", kind=bool)
    sensitivity = Setting("CHAN{ch}:SENS", "Transducer sensitivity", unit="V/EU",
                          minimum=1e-9, maximum=1e3)
    unit = Setting("CHAN{ch}:UNIT", "Engineering unit of the transducer", kind=str,
                   fmt=_quoted)
    label = Setting("CHAN{ch}:LAB", "Signal wired to this input", kind=str, readonly=True)

    def configure(self, *, enabled=None, range=None, coupling=None, iepe=None,
                  sensitivity=None, unit=None) -> None:
        """Set several settings; all are validated before any is sent."""
        cls = type(self)
        todo = [(n, v) for n, v in (("enabled", enabled), ("coupling", coupling),
                                    ("iepe", iepe), ("range", range),
                                    ("sensitivity", sensitivity), ("unit", unit))
                if v is not None]
        for n, v in todo:
            getattr(cls, n).validate(v)
        # IEPE needs AC coupling: order the two so that each step is legal
        if iepe is False:
            todo.sort(key=lambda nv: nv[0] != "iepe")
        for n, v in todo:
            setattr(self, n, v)


class Digitizer(ScpiInstrument):
    NAME = "digitizer"

    sample_rate = Setting("ACQ:SRAT", "Sample rate", unit="Hz", minimum=10.0, maximum=204800.0)
    points = Setting("ACQ:POIN", "Samples per acquisition (0 = continuous)", kind=int,
                     minimum=0, maximum=2**48)
    block_size = Setting("ACQ:BLOC", "Default samples per FETC?", kind=int, minimum=1,
                         maximum=MAX_BLOCK)
    trigger_source = Setting("TRIG:SOUR", "Trigger source", kind=str, choices=("IMM", "BUS"),
                             aliases={"IMMEDIATE": "IMM"})
    acquisition_state = Measurement("ACQ:STAT?", "IDLE, WAIT, RUN or DONE", kind=str,
                                    choices=("IDLE", "WAIT", "RUN", "DONE"))
    available = Measurement("ACQ:AVA?", "Samples buffered per channel", kind=int)
    channel_count = Measurement("SYST:CHAN?", "Number of inputs", kind=int)

    #: extra seconds allowed on top of a block's duration when fetching
    FETCH_MARGIN_S = 2.0

    def __init__(self, adapter, **kw):
        self._channels: dict[int, DigitizerChannel] = {}
        self._counter = StreamCounter()
        self._rate: float | None = None
        self._labels: dict[int, str] = {}
        super().__init__(adapter, **kw)

    @classmethod
    def open(cls, resource: str, *, timeout_s: float = 2.0, **kw) -> "Digitizer":
        return cls(VisaAdapter(resource, timeout_s=timeout_s, **kw))

    def channel(self, number: int) -> DigitizerChannel:
        number = int(number)
        if not 1 <= number <= MAX_CHANNELS:
            raise ValueError(f"channel {number} out of range 1..{MAX_CHANNELS}")
        if number not in self._channels:
            self._channels[number] = DigitizerChannel(self, number)
        return self._channels[number]

    @property
    def channels(self) -> list[DigitizerChannel]:
        return [self.channel(i) for i in range(1, self.channel_count + 1)]

    # -- acquisition control -------------------------------------------------
    def initiate(self) -> None:
        """Arm (``INIT``); starts at once when the trigger source is IMM."""
        with self._lock:
            self._rate = self.sample_rate
            self._counter.restart()
            if not self._labels:
                self.labels()
            self.write_checked("INIT")

    def trigger(self) -> None:
        """Software trigger (``TRIG``)."""
        self.write_checked("TRIG")

    def abort(self) -> None:
        self.write_checked("ABOR")

    def start(self, *, trigger: bool = True) -> None:
        """``INIT``, then ``TRIG`` if ``trigger`` and the source is BUS."""
        with self._lock:
            self.initiate()
            if trigger and self.trigger_source == "BUS":
                self.trigger()

    def labels(self) -> dict[int, str]:
        """Signal names of all inputs (``CHAN<n>:LAB?``)."""
        self._labels = {ch.number: ch.label for ch in self.channels}
        return dict(self._labels)

    def fetch(self, n: int | None = None) -> DataBlock:
        """Fetch one block (blocks until the samples exist)."""
        if n is not None:
            type(self).block_size.validate(n)
        with self._lock:
            msg = "FETC?" if n is None else f"FETC? {int(n)}"
            old = self.adapter.timeout_s
            if self._rate:
                count = n if n is not None else MAX_BLOCK
                self.adapter.timeout_s = old + count / self._rate + self.FETCH_MARGIN_S
            try:
                payload = self.query_block(msg)
            finally:
                if self._rate:
                    self.adapter.timeout_s = old
            if not payload:
                first = self.next_error()
                if first[0] != 0:
                    self._raise_errors(first, msg)
                raise ProtocolError(self.resource, "empty data block without an error")
            try:
                block = unpack_block(payload, self.resource)
            except ProtocolError:
                self._stale = True
                raise
            self._counter.place(block, self._labels)
            if self._rate is None:
                self._rate = block.sample_rate
            return block

    def stream(self, n: int | None = None, max_blocks: int | None = None):
        """Yield blocks until the END flag (finite acquisition) or ``max_blocks``."""
        return stream_blocks(self.fetch, n, max_blocks)


__all__ = ["Digitizer", "DigitizerChannel", "DataBlock", "pack_block", "unpack_block",
           "InstrumentError"]
