"""The simulated function generator: Keysight 33500B-like SCPI on the rig's physics."""

from __future__ import annotations

import math

from .scpi import Context, ScpiDevice, ScpiError, format_real

# ---------------------------------------------------------------------------
# function generator
# ---------------------------------------------------------------------------

class SimGenerator(ScpiDevice):
    """Keysight 33500B-like function generator (one channel, 50 Ω source).

    Output load as on a 33500B: the amplitude and offset are set for the load
    ``OUTP:LOAD`` names (50 Ω after ``*RST``; 1 Ω … 10 kΩ or ``INF``), and
    the terminals carry what a 50 Ω source gives into the load actually
    connected: the amplifier input, ``amplifier.input_impedance_ohm`` of the
    rig config (high impedance unless configured).  So ``OUTP:LOAD 50`` into
    the default amplifier delivers twice the programmed Vpp.  Changing
    ``OUTP:LOAD`` rescales the programmed amplitude and offset so that the
    output voltage stays the same (the 33500B does so), and the amplitude
    limit follows the load (10 Vpp into 50 Ω, 20 Vpp into INF).
    ``VOLT:RANG:AUTO ON|OFF|ONCE`` is held and answered (the attenuator
    relays are not modelled); ``VOLT:UNIT`` accepts VPP only.
    """

    IDN = "rigctl,SIM-33500B,SIM0001,1.0"
    FREQ = (1e-6, 20e6)
    AMPL = (1e-3, 10.0)
    OFFS = (-5.0, 5.0)
    SWTIME = (1e-3, 250e3)
    NCYC = (1, 100_000_000)
    NOISBW = (1e-3, 20e6)
    LIMIT_V = 5.0           # |offset| + amplitude/2 into 50 Ω
    SOURCE_OHM = 50.0
    LOAD = (1.0, 10e3)
    SCPI_INF = 9.9e37

    def __init__(self, rig):
        super().__init__(self.IDN)
        self.rig = rig
        self._pushed = None
        self._defaults()
        S = "[SOURce#]:"
        self.add(S + "FUNCtion", set=self._set_func, query=self._q_src(lambda: self.func))
        self.add(S + "FUNCtion:NOISe:BANDwidth", set=self._num("noise_bw", self.NOISBW, "HZ", 100e3),
                 query=self._qnum("noise_bw", self.NOISBW))
        self.add(S + "FREQuency:[CW]", set=self._num("freq", self.FREQ, "HZ", 1e3),
                 query=self._qnum("freq", self.FREQ))
        self.add(S + "FREQuency:STARt", set=self._num("start", self.FREQ, "HZ", 100.0),
                 query=self._qnum("start", self.FREQ))
        self.add(S + "FREQuency:STOP", set=self._num("stop", self.FREQ, "HZ", 1e3),
                 query=self._qnum("stop", self.FREQ))
        self.add(S + "VOLTage:[LEVel]:[IMMediate]:[AMPLitude]", set=self._set_ampl,
                 query=self._q_ampl)
        self.add(S + "VOLTage:[LEVel]:[IMMediate]:OFFSet", set=self._set_offs,
                 query=self._qnum("offs", self.OFFS))
        self.add(S + "VOLTage:UNIT", set=self._set_unit, query=self._q_src(lambda: "VPP"))
        self.add(S + "VOLTage:RANGe:AUTO", set=self._set_range_auto,
                 query=self._qbool("range_auto"))
        self.add("OUTPut#:LOAD", set=self._set_load, query=self._q_load)
        self.add(S + "SWEep:STATe", set=self._bool("sweep"), query=self._qbool("sweep"))
        self.add(S + "SWEep:SPACing", set=self._set_spacing, query=self._q_src(lambda: self.spacing))
        self.add(S + "SWEep:TIME", set=self._num("swtime", self.SWTIME, "S", 1.0),
                 query=self._qnum("swtime", self.SWTIME))
        self.add(S + "BURSt:STATe", set=self._bool("burst"), query=self._qbool("burst"))
        self.add(S + "BURSt:NCYCles", set=self._num("ncyc", self.NCYC, None, 1, integer=True),
                 query=self._qnum("ncyc", self.NCYC))
        self.add("OUTPut#:[STATe]", set=self._bool("output"), query=self._qbool("output"))

    # -- state -----------------------------------------------------------
    def _defaults(self):
        self.func = "SIN"
        self.freq = 1e3
        self.ampl = 0.1
        self.offs = 0.0
        self.output = False
        self.noise_bw = 100e3
        self.sweep = False
        self.spacing = "LIN"
        self.start = 100.0
        self.stop = 1e3
        self.swtime = 1.0
        self.burst = False
        self.ncyc = 1
        self.load = self.SOURCE_OHM
        self.range_auto = True

    def reset(self):
        self._defaults()
        # fault injection: a generator whose power-on (and *RST) state is output on
        plan = getattr(self.rig, "plans", {}).get("generator")
        if plan is not None and plan.faults.output_on_at_reset:
            self.output = True
        self._push()

    def state(self) -> dict:
        return {k: getattr(self, k) for k in ("func", "freq", "ampl", "offs", "output",
                                             "noise_bw", "sweep", "spacing", "start", "stop",
                                             "swtime", "burst", "ncyc")}

    # -- output load ----------------------------------------------------------
    @staticmethod
    def _divider(load_ohm: float) -> float:
        """Terminal voltage per open-circuit volt of the 50 Ω source into ``load_ohm``."""
        return 1.0 if math.isinf(load_ohm) else load_ohm / (load_ohm + SimGenerator.SOURCE_OHM)

    def _scale(self, load_ohm: float | None = None) -> float:
        """Limits for the programmed load: a multiple of the 50 Ω ones (2 into INF)."""
        return 2.0 * self._divider(self.load if load_ohm is None else load_ohm)

    def delivered_gain(self) -> float:
        """Volts at the amplifier input per programmed volt."""
        amp = getattr(getattr(self.rig, "config", None), "amplifier", None)
        rin = float(getattr(amp, "input_impedance_ohm", math.inf))
        return self._divider(rin) / self._divider(self.load)

    def _set_load(self, c: Context):
        c.suffix(0)
        c.count(1)
        if c.params[0].text.strip().upper() in ("INF", "INFINITY"):
            ohm = math.inf
        else:
            lo, hi = self.LOAD
            ohm = c.number(0, "OHM", special={"MIN": lo, "MAX": hi, "DEF": self.SOURCE_OHM})
            if not lo <= ohm <= hi:
                raise ScpiError(-222, f"{c.header} {ohm:g} not in [{lo:g}, {hi:g}] or INF")
        # the output voltage stays; what it is called changes with the load
        k = self._divider(ohm) / self._divider(self.load)
        self.load = ohm
        self.ampl = min(max(self.ampl * k, self.AMPL[0]), self.AMPL[1] * self._scale())
        self.offs = self.offs * k
        self._push()

    def _q_load(self, c: Context):
        c.suffix(0)
        c.count(0, 1)
        if c.params:
            which = c.choice(0, ["MINimum", "MAXimum"])
            return format_real(self.LOAD[0] if which == "MIN" else self.LOAD[1])
        return format_real(self.SCPI_INF if math.isinf(self.load) else self.load)

    def _set_ampl(self, c: Context):
        c.suffix(0)
        c.count(1)
        lo, hi = self.AMPL[0], self.AMPL[1] * self._scale()
        v = c.number(0, "VPP", special={"MIN": lo, "MAX": hi, "DEF": 0.1}, units=("V",))
        if not lo <= v <= hi:
            raise ScpiError(-222, f"{c.header} {v:g} not in [{lo:g}, {hi:g}]")
        self._apply(ampl=v)

    def _q_ampl(self, c: Context):
        c.suffix(0)
        c.count(0, 1)
        if c.params:
            which = c.choice(0, ["MINimum", "MAXimum"])
            return format_real(self.AMPL[0] if which == "MIN" else self.AMPL[1] * self._scale())
        return format_real(self.ampl)

    def _set_range_auto(self, c: Context):
        c.suffix(0)
        c.count(1)
        if c.params[0].text.strip().upper() == "ONCE":
            self.range_auto = False          # one autorange now, then held
        else:
            self.range_auto = c.boolean(0)

    def _check(self, new: dict):
        s = {**self.state(), **new}
        limit = self.LIMIT_V * self._scale()
        if s["func"] == "DC":
            if abs(s["offs"]) > limit + 1e-12:
                raise ScpiError(-221, f"offset exceeds {limit:g} V")
        elif abs(s["offs"]) + s["ampl"] / 2 > limit + 1e-12:
            raise ScpiError(-221, f"|offset| + amplitude/2 exceeds {limit:g} V")
        if s["sweep"] and s["burst"]:
            raise ScpiError(-221, "sweep and burst are exclusive")
        if s["sweep"] and s["func"] not in ("SIN", "SQU"):
            raise ScpiError(-221, f"no sweep with {s['func']}")

    def _apply(self, **new):
        self._check(new)
        old = {k: getattr(self, k) for k in new}
        for k, v in new.items():
            setattr(self, k, v)
        try:
            self._push()
        except ValueError as exc:          # the physics refused the drive
            for k, v in old.items():
                setattr(self, k, v)
            raise ScpiError(-221, str(exc)[:80]) from None

    def drive_settings(self) -> dict:
        """The ``RigPhysics.set_drive`` arguments for the current state.

        The physics runs at the digitizer's sample rate: a frequency at or
        above 0.45 fs cannot reach the shaker through it, so such a drive is
        passed as output off; the noise bandwidth is limited to 0.45 fs.
        """
        fmax = 0.45 * self.rig.sample_rate
        on = self.output
        freq = self.freq
        sweep = None
        if self.sweep:
            sweep = dict(start_hz=self.start, stop_hz=self.stop, time_s=self.swtime,
                         spacing=self.spacing)
            if max(self.start, self.stop) >= fmax:
                sweep, on = None, False
        if self.func in ("SIN", "SQU") and freq >= fmax and sweep is None:
            on = False
        if freq >= fmax:
            freq = fmax
        k = self.delivered_gain()
        return dict(waveform=self.func, frequency_hz=freq, amplitude_vpp=self.ampl * k,
                    offset_v=self.offs * k, output_on=on, sweep=sweep,
                    noise_bandwidth_hz=min(self.noise_bw, fmax) if self.func == "NOIS" else None)

    def _push(self):
        self.rig.note_drive_state()
        kw = self.drive_settings()
        key = repr(sorted(kw.items()))
        if key == self._pushed:
            return
        with self.rig.lock:
            self.rig.physics.set_drive(**kw)
        self._pushed = key

    # -- handler factories ---------------------------------------------------
    def _q_src(self, fn):
        def q(c: Context):
            c.suffix(0)
            c.count(0)
            return fn()
        return q

    def _num(self, attr, limits, unit, default, *, units=(), integer=False):
        lo, hi = limits

        def s(c: Context):
            c.suffix(0)
            c.count(1)
            v = c.number(0, unit, special={"MIN": lo, "MAX": hi, "DEF": default}, units=units)
            if not lo <= v <= hi:
                raise ScpiError(-222, f"{c.header} {v:g} not in [{lo:g}, {hi:g}]")
            if integer:
                if v != int(v):
                    raise ScpiError(-224, f"{c.header} {v:g} is not an integer")
                v = int(v)
            self._apply(**{attr: v})
        return s

    def _qnum(self, attr, limits):
        lo, hi = limits

        def q(c: Context):
            c.suffix(0)
            c.count(0, 1)
            if c.params:
                which = c.choice(0, ["MINimum", "MAXimum"])
                return format_real(lo if which == "MIN" else hi)
            return format_real(getattr(self, attr))
        return q

    def _bool(self, attr):
        def s(c: Context):
            c.suffix(0)
            c.count(1)
            self._apply(**{attr: c.boolean(0)})
        return s

    def _qbool(self, attr):
        def q(c: Context):
            c.suffix(0)
            c.count(0)
            return "1" if getattr(self, attr) else "0"
        return q

    def _set_func(self, c: Context):
        c.suffix(0)
        c.count(1)
        self._apply(func=c.choice(0, ["SINusoid", "SQUare", "NOISe", "DC"]))

    def _set_spacing(self, c: Context):
        c.suffix(0)
        c.count(1)
        self._apply(spacing=c.choice(0, ["LINear", "LOGarithmic"]))

    def _set_offs(self, c: Context):
        c.suffix(0)
        c.count(1)
        lim = self.OFFS[1] * self._scale()
        v = c.number(0, "V", special={"MIN": -lim, "MAX": lim, "DEF": 0.0})
        if not -lim <= v <= lim:
            raise ScpiError(-222, f"{c.header} {v:g} not in [{-lim:g}, {lim:g}]")
        self._apply(offs=v)

    def _set_unit(self, c: Context):
        c.suffix(0)
        c.count(1)
        u = c.choice(0, ["VPP", "VRMS", "DBM"])
        if u != "VPP":
            raise ScpiError(-221, "only VPP is supported")
