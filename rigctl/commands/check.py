"""``rigctl check [--sim] [--plan PLAN]``: the pre-test check.

1. connect to every configured instrument and print its identity;
2. read the error queues of the SCPI instruments (an error pending fails);
   amplifier: no latched fault; laser head: status OK; the generator's
   power-on state is output off (``OUTP?`` after ``*RST`` reads 0): after a
   crash, SIGKILL or power loss nothing in this program runs, and the
   generator coming back up must not drive (the hardware interlock is the
   last line);
3. configure the digitizer as for the run and record 0.5 s at rest (drive
   off): every input must be free of overload, its bias away from the rails,
   its noise floor below the sensor's limit, and each sensor must show a
   live signal (an input that reads exactly 0 V is disconnected or has no
   IEPE supply);
4. loop check: a small sine (``--frequency``, default 30 Hz, ``--drive``,
   default 0.3 Vpp, ramped on and off) must give on every sensor a response
   well above its noise floor and of the expected sign and size: the drive
   monitor reads the commanded amplitude (±10 %); the current follows the
   drive (phase within ±60°); acceleration = −(2πf)² × displacement (size
   ±30 %, phase 180° ± 30°: sign and calibration of the laser and the
   accelerometer); force leading displacement by −30° … +95° (below the
   fin's resonance the hinge is a spring with friction, which adds lead up
   to 90° at small levels: a reversed force sensor, near 180°, fails);
   the abort limits of the plan hold throughout: every block goes through
   the run's own block path (:class:`rigctl.acquisition.BlockPath`:
   AC-coupled force and acceleration through the inverse of the AC
   coupling, then the run's watchdog, on every channel).

With an ``impact`` plan (the modal set-up: hammer and LDV) steps 1–3 are
the same, with the load cell and the response sensor as the live inputs,
and step 4 is the hit check of :mod:`rigctl.commands.check_modal`.

Prints one line per test (``ok`` / ``FAIL: reason``) and a verdict.  Exit
status: 0 all passed; 4 something failed (the reasons are printed); 2 bad
usage or plan; SIGINT, SIGTERM, SIGHUP: ramp down, output off, amplifier
disabled, exit 130, 143, 129.
"""

from __future__ import annotations

import math
import signal
import threading
import time
from dataclasses import dataclass

import numpy as np

from ..drivers import RigError
from ..level import tone, whole_cycles
from ..plans import PlanError, load_plan
from ..rigfile import add_rig_arguments
from ..safety import (
    EXIT_FAULT,
    EXIT_OK,
    INTERRUPT_RAMP_S,
    SIGNAL_RAMP_S,
    SIGNAL_STATUS,
    Shutdown,
    Watchdog,
    ramp,
    stall_deadline_s,
)

SENSORS = ("force", "displacement", "acceleration")


HELP = "pre-test check: identities, error queues, sensor bias and noise, loop check"


def add_arguments(p) -> None:
    p.add_argument("--plan", default="stepped-sine", metavar="PLAN",
                   help="plan giving instrument addresses, sample rate and limits "
                        "(default stepped-sine)")
    p.add_argument("--sim", action="store_true", help="check a simulated rig started in this process")
    p.add_argument("--fast", action="store_true", help="with --sim: faster than real time")
    p.add_argument("--sim-config", metavar="FILE",
                   help="with --sim: simulator config (physics, [sim], [faults.*])")
    p.add_argument("--frequency", type=float, default=30.0, metavar="HZ",
                   help="loop-check frequency (default 30 Hz)")
    p.add_argument("--drive", type=float, default=0.3, metavar="VPP",
                   help="loop-check generator amplitude (default 0.3 Vpp)")
    p.add_argument("--instrument", action="append", default=None, metavar="NAME=ADDRESS",
                   help="instrument address (as for rigctl run)")
    add_rig_arguments(p)


class _Report:
    def __init__(self, out=print):
        self.failures: list[str] = []
        self.out = out

    def ok(self, what, detail=""):
        self.out(f"ok    {what}" + (f": {detail}" if detail else ""))

    def fail(self, what, reason):
        self.failures.append(f"{what}: {reason}")
        self.out(f"FAIL  {what}: {reason}")

    def test(self, what, good, detail, reason=None):
        if good:
            self.ok(what, detail)
        else:
            self.fail(what, reason or detail)


class Stopped(Exception):
    """A signal stopped the check (the rig was made safe)."""


class _Stopper:
    """SIGINT / SIGTERM / SIGHUP during a check: make the rig safe from a
    thread at once (ramp down, output off, amplifier disabled), and stop
    the check at its next step."""

    def __init__(self, rig):
        self.shutdown = Shutdown(rig, drive_vpp=lambda: self.drive_vpp)
        self.drive_vpp = 0.0
        self.signum = None
        self.thread = None

    def __call__(self, signum, frame):
        if signum == signal.SIGHUP:
            from ..engine import tolerate_lost_terminal
            tolerate_lost_terminal()
        if self.signum is not None:           # a second signal: off at once
            self.shutdown.make_safe(ramp_s=None)
            return
        self.signum = signum
        ramp = INTERRUPT_RAMP_S if signum == signal.SIGINT else SIGNAL_RAMP_S
        name = signal.Signals(signum).name
        self.thread = threading.Thread(target=self.shutdown.request,
                                       args=("interrupt", f"{name} during the check", 0),
                                       kwargs={"ramp_s": ramp, "t_detect": time.monotonic()},
                                       daemon=True)
        self.thread.start()

    def check(self):
        """Raise :class:`Stopped` if a signal came (after re-asserting the
        safe state, in case a command raced the shutdown)."""
        if self.signum is None:
            return
        if self.thread is not None:
            self.thread.join(5)
        self.shutdown.make_safe(ramp_s=None)
        raise Stopped(signal.Signals(self.signum).name)


class _StallWatch(threading.Thread):
    """During the loop check: the run's stall watch (no new block within the
    deadline switches the drive off at once; a hung fetch blocks for its
    timeout)."""

    def __init__(self, rig, deadline_s):
        super().__init__(name="check-stall-watch", daemon=True)
        self.rig = rig
        self.deadline_s = deadline_s
        self.last = time.monotonic()
        self.stop = threading.Event()
        self.problem: str | None = None

    def _stalled(self, message: str, t_detect: float) -> None:
        self.problem = message
        Shutdown(self.rig).make_safe()

    def run(self):
        from ..acquisition import watch_stall
        watch_stall(lambda: self.last, self.deadline_s, self.stop, self._stalled)


def _acquire(dig, n, labels, fs, on_block=None, stopper=None, block=None, watch=None):
    """n samples of every input (volts) from the running acquisition."""
    parts, ovl = [], {l: False for l in labels}
    got = 0
    while got < n:
        if stopper is not None:
            stopper.check()
        blk = dig.fetch(block)
        if watch is not None:
            watch.last = time.monotonic()
        parts.append(np.asarray(blk.data, dtype=np.float64))
        for i, ch in enumerate(blk.channels):
            ovl[labels[i]] |= bool(blk.overload[ch])
        got += blk.n_samples
        if on_block is not None:
            on_block(parts[-1], blk)
    x = np.vstack(parts)[:n]
    return x, ovl


def run(args) -> int:
    from ..errors import UsageError
    from .run import connect

    overrides = {}
    for item in args.instrument or []:
        name, sep, address = str(item).partition("=")
        if not sep:
            raise UsageError(f"--instrument {item!r}: expected NAME=ADDRESS")
        overrides[f"instruments.{name.strip()}"] = address.strip()
    try:
        plan = load_plan(args.plan, overrides, simulated=bool(args.sim or args.rig))
    except PlanError as exc:
        raise UsageError(str(exc)) from None
    f = float(args.frequency)
    if not (0 < f <= 0.45 * plan.sample_rate_hz):
        raise UsageError(f"--frequency {f:g}: expected 0 < f <= {0.45 * plan.sample_rate_hz:g} Hz")
    if not (1e-3 <= args.drive <= min(10.0, 2 * plan.limits.drive_voltage_v)):
        raise UsageError(f"--drive {args.drive:g} Vpp: outside 1 mVpp .. the drive limit")
    rig = connect(args, plan)
    rep = _Report()
    stopper = _Stopper(rig)
    old = {}
    if threading.current_thread() is threading.main_thread():
        for sig in SIGNAL_STATUS:
            old[sig] = signal.signal(sig, stopper)
    try:
        if getattr(plan, "kind", "") == "impact":
            _check_modal(rig, plan, rep, stopper)
        else:
            _check(rig, plan, f, float(args.drive), rep, stopper)
    except Stopped as exc:
        rep.fail("check stopped", f"{exc}: ramped down, output off, amplifier disabled")
    except Exception as exc:       # a driver fault in the middle of a step
        rep.fail("check aborted", f"{type(exc).__name__}: {exc}")
    finally:
        try:
            if stopper.thread is not None:
                stopper.thread.join(5)
            Shutdown(rig).make_safe()
        except Exception:
            pass
        rig.close()
        for sig, h in old.items():
            signal.signal(sig, h)
    if stopper.signum is not None:
        print(f"check stopped by {signal.Signals(stopper.signum).name}: "
              + "; ".join(stopper.shutdown.actions), flush=True)
        return SIGNAL_STATUS[stopper.signum]
    if rep.failures:
        print(f"check FAILED ({len(rep.failures)} problem(s)): " + "; ".join(rep.failures))
        return EXIT_FAULT
    print("check passed: the rig is ready")
    return EXIT_OK


@dataclass
class Rest:
    """What the rest check measured, for the check that follows."""
    dig: object
    labels: list[str]                 # digitizer inputs, in channel order
    sens: dict                        # label -> SensorCal
    noise: dict                       # label -> noise floor [SI units, rms]
    fs: float
    block: int
    watchdog: Watchdog


def _check(rig, plan, f, drive_vpp, rep: _Report, stopper=None):
    stopper = stopper or _Stopper(rig)
    if not check_instruments(rig, rep, stopper):
        return
    rest = check_at_rest(rig, plan, rep, stopper, SENSORS + ("drive",), SENSORS)
    if rest is None:
        return
    _loop_check(rig, plan, f, drive_vpp, rep, stopper, rest)


def _check_modal(rig, plan, rep: _Report, stopper=None):
    """The modal set-up (an ``impact`` plan): :mod:`rigctl.commands.check_modal`."""
    from .check_modal import hit_check

    stopper = stopper or _Stopper(rig)
    if not check_instruments(rig, rep, stopper):
        return
    inputs = ("force", plan.response_channel)
    rest = check_at_rest(rig, plan, rep, stopper, inputs, inputs)
    if rest is None:
        return
    hit_check(rig, plan, rep, stopper, rest)


def check_instruments(rig, rep: _Report, stopper) -> bool:
    """Steps 1 and 2 (identities, error queues, status, the generator's
    power-on state); False when the check cannot go on."""
    problems = rig.connect(required=("generator", "digitizer", "amplifier"))
    for name, idn in rig.identities.items():
        rep.ok(f"{name} identity", f"{idn['manufacturer']} {idn['model']} s/n {idn['serial']} "
                                  f"fw {idn['firmware']} at {idn['resource']}")
    for p in problems:
        rep.fail("connect", p)
    if rig.generator is None or rig.digitizer is None:
        return False
    for name, errs in rig.error_queues().items():
        rep.test(f"{name} error queue", not errs, "empty",
                 "pending: " + "; ".join(f"{c}, {m!r}" for c, m in errs))
    amp = rig.amplifier
    if amp is not None:
        st = amp.status()
        rep.test("amplifier status", st.fault is None,
                 f"output {'on' if st.enabled else 'off'}, no fault, gain {amp.gain:g} V/V",
                 f"latched fault {st.fault}")
    if rig.laser is not None:
        s = rig.laser.status()
        rep.test("laser head status", s == "OK", s, f"status {s}")
    gen = rig.generator
    gen.reset()
    on = gen.output
    gen.output_off()
    rep.test("generator power-on state", not on,
             "output off after *RST (after a crash or power loss the interlock is the last line)",
             "output ON after *RST: set the generator's power-on state to output off")
    stopper.check()
    return True


def check_at_rest(rig, plan, rep: _Report, stopper, inputs, live) -> Rest | None:
    """Step 3: configure the digitizer as for the run, record 0.5 s at rest;
    ``inputs`` must be wired, the sensors in ``live`` must show a signal.
    None when something failed (the next step is skipped)."""
    from ..rig_setup import block_size_for

    fs = float(plan.sample_rate_hz)
    block = block_size_for(fs)
    rig.configure(fs, block)
    dig = rig.digitizer
    labels = [l for l, _ in sorted(rig.channel_map.items(), key=lambda kv: kv[1])]
    sens = {l: rig.sensors[l] for l in labels}
    for need in inputs:
        if need not in labels:
            rep.fail(f"input {need}", "no digitizer input carries this signal")
    watchdog = Watchdog(plan.limits)
    dig.start()
    n_rest = int(0.5 * fs)
    # a FETC? times out after its block's duration + this, not the largest block's
    dig.FETCH_MARGIN_S = 0.3
    x, ovl = _acquire(dig, n_rest + block, labels, fs, stopper=stopper, block=block)
    x = x[block:]          # skip the first block (inputs settling)
    noise = {}
    for i, l in enumerate(labels):
        c = sens[l]
        v = x[:, i]
        mean_v, std_v = float(v.mean()), float(v.std())
        noise[l] = std_v / abs(c.sensitivity)
        if ovl[l]:
            rep.fail(f"{l} at rest", "overloaded (over its input range, or the sensor reports overload)")
            continue
        if l in live and std_v == 0.0:
            rep.fail(f"{l} at rest", f"no signal: reads exactly {mean_v:g} V (disconnected, or no "
                                     f"IEPE supply)")
            continue
        if abs(mean_v) > 0.8 * c.range_v:
            rep.fail(f"{l} at rest", f"bias {mean_v:.3g} V near the ±{c.range_v:g} V range")
            continue
        if l == "drive" and abs(mean_v) > 0.01:
            rep.fail("drive at rest", f"reads {mean_v:.3g} V with the generator output off")
            continue
        good = noise[l] <= c.noise_limit
        rep.test(f"{l} at rest", good,
                 f"bias {mean_v / c.sensitivity:.4g} {c.units}, noise {noise[l]:.3g} {c.units} rms",
                 f"noise {noise[l]:.3g} {c.units} rms above {c.noise_limit:g}")
    if "displacement" in labels:
        watchdog.rest_position = float(x[:, labels.index("displacement")].mean()
                                       / sens["displacement"].sensitivity)
    if rep.failures:
        what = "the hit check" if getattr(plan, "kind", "") == "impact" else "the loop check"
        rep.out(f"skipping {what}: the rig failed the checks above")
        return None
    return Rest(dig, labels, sens, noise, fs, block, watchdog)


def _loop_check(rig, plan, f, drive_vpp, rep: _Report, stopper, rest: Rest):
    """Step 4: the loop check of the shaker rig."""
    from ..acquisition import BlockPath, Conditioner
    from ..rig_setup import AC_CORNER_HZ, drive_hint

    dig, labels, sens, noise = rest.dig, rest.labels, rest.sens, rest.noise
    fs, block, watchdog = rest.fs, rest.block, rest.watchdog
    gen, amp = rig.generator, rig.amplifier
    # ---- loop check
    broken: list[str] = []
    # the run's block path: the AC-coupled force and acceleration are checked
    # at their true level, through the inverse of the AC coupling
    path = BlockPath(labels, sens, Conditioner(labels, sens, fs, AC_CORNER_HZ), watchdog)

    def on_block(v, blk):
        b = path.feed(blk).broken
        if b and not broken:
            broken.append(b)
            stopper.drive_vpp = 0.0
            Shutdown(rig).make_safe()
            raise _LimitBroken(b)

    def acquire(n):
        return _acquire(dig, n, labels, fs, on_block, stopper, block, watch)

    def amplitude(vpp):
        gen.amplitude = vpp
        stopper.drive_vpp = vpp
        stopper.check()

    watch = _StallWatch(rig, stall_deadline_s(block, fs))
    watch.start()
    try:
        if amp is not None:
            amp.enable()
            stopper.check()
        gen.configure_sine(f, 1e-3)
        stopper.drive_vpp = 1e-3
        gen.output_on()
        stopper.check()
        steps = 10
        ramp(amplitude, 0.0, drive_vpp, steps, lambda: acquire(block))
        settle = int(max(0.3 * fs, 5 * fs / f))
        n_meas = whole_cycles(int(max(0.5 * fs, 10 * fs / f)), fs, f, 2)
        acquire(settle)
        y, ovl = acquire(n_meas)
        # down to a tenth: output off is the ramp's last step
        ramp(amplitude, drive_vpp, drive_vpp / steps, steps - 1, lambda: acquire(block))
    except _LimitBroken:
        pass
    except RigError:
        watch.stop.set()
        if watch.problem is None:
            raise
    watch.stop.set()
    if watch.problem is not None:
        Shutdown(rig).make_safe()
        rep.fail("loop check", watch.problem)
        return
    gen.output_off()
    stopper.drive_vpp = 0.0
    if amp is not None:
        amp.disable()
    if broken:
        rep.fail("loop check", f"abort limit broken: {broken[0]}")
        return
    z = {}
    for i, l in enumerate(labels):
        a, ph = tone(y[:, i] / sens[l].sensitivity, fs, f)
        z[l] = a * np.exp(1j * ph)
        if ovl[l]:
            rep.fail(f"loop {l}", "overloaded during the loop check")
    rep.out(f"loop check at {f:g} Hz, {drive_vpp:g} Vpp: " + ", ".join(
        f"{l} {abs(z[l]):.4g} {sens[l].units}" for l in labels))
    for l in SENSORS + ("current",):
        if l not in z:
            continue
        floor = max(noise[l], 1e-12)
        snr = abs(z[l]) / floor
        rep.test(f"loop {l} response", snr >= 20.0, f"{abs(z[l]):.4g} {sens[l].units} "
                 f"({snr:.0f} x its noise floor)",
                 f"{abs(z[l]):.3g} {sens[l].units} is only {snr:.1f} x its noise floor "
                 f"{floor:.3g}: no response (sensor, cable or amplifier)")
    if "drive" in z:
        want = drive_vpp / 2
        got = abs(z["drive"])
        rep.test("loop drive monitor", abs(got / want - 1) <= 0.10,
                 f"{got:.4g} V peak for {want:.4g} V commanded",
                 f"{got:.4g} V peak for {want:.4g} V commanded ({drive_hint(got / want, rig)})")
    if "current" in z and "drive" in z and abs(z["drive"]) > 0 and abs(z["current"]) > 0:
        d = _deg(z["current"] / z["drive"])
        rep.test("loop current phase", abs(d) <= 60, f"{d:+.0f}° from the drive",
                 f"{d:+.0f}° from the drive: expected the current to follow the drive")
    if abs(z.get("displacement", 0)) > 0 and abs(z.get("acceleration", 0)) > 0:
        r = z["acceleration"] / z["displacement"]
        w2 = (2 * math.pi * f) ** 2
        size = abs(r) / w2
        d = _deg(-r)
        rep.test("loop acceleration/displacement", 0.7 <= size <= 1.3 and abs(d) <= 30,
                 f"{size:.3f} x (2 pi f)^2, {d:+.0f}° from antiphase",
                 f"{size:.3f} x (2 pi f)^2 at {d:+.0f}° from antiphase: expected 1 and 0° "
                 f"(sign or sensitivity of the laser or the accelerometer is wrong)")
    if abs(z.get("displacement", 0)) > 0 and abs(z.get("force", 0)) > 0:
        d = _deg(z["force"] / z["displacement"])
        k = abs(z["force"] / z["displacement"]) * plan.arm_length_m ** 2
        rep.test("loop force/displacement", -30 <= d <= 95,
                 f"{d:+.0f}° (spring-like), {k:.4g} N*m/rad dynamic stiffness",
                 f"{d:+.0f}° between force and displacement: expected a spring with friction "
                 f"(-30° .. +95°); "
                 f"is the force sensor reversed?")


class _LimitBroken(Exception):
    pass


def _deg(zz) -> float:
    return float(np.degrees(np.angle(zz)))
