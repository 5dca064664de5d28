"""``rigctl monitor RUN.h5 [--once PNG] [--interval S]``: watch a run being written.

Reads the run file from another process as an HDF5 SWMR reader
(``swmr=True``, datasets ``refresh()``-ed each update; the file is opened
without a lock, so the writer can always write its end mark) and shows:

* the time traces of every channel over the last ``--window`` seconds (SI
  units; displacement in mm), min/max-decimated to at most
  ``--max-points`` (2000) points per trace, so a redraw costs the same at
  any sample rate (live plots slow down past a few thousand points);
  segment starts are marked;
* the force-state map filling in: force (the restoring-force proxy: the
  applied force, inertia not removed) against displacement coloured by
  velocity, and displacement against velocity coloured by force.  Every
  sample is read once; the kept points are thinned by doubling a stride
  whenever they pass ``--map-points`` (20000), so the map covers the whole
  run evenly.  Velocity is the file's velocity channel, or a
  Savitzky-Golay derivative (2nd order, ~2 ms window) of displacement.

``--once PNG`` renders one frame of the file as it is now and exits (for
tests and headless use; the Agg backend, no display needed).  Without it an
interactive window updates every ``--interval`` seconds until the run
completes (its ``end`` event or end mark appears) or the window is closed;
that needs a display (``DISPLAY`` on X11): without one, use ``--once``.  A
file that does not exist yet is waited for up to ``--wait`` seconds.

Exit status: 0 done; 2 bad input (not a run file, no such run, no display
without --once, the file did not appear in time) with one line on stderr;
130 interrupted.
"""

from __future__ import annotations

import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from identify.errors import RecordingError
from identify.runfile import attr_text as _s
from identify.runfile import event_rows, segment_rows

from ..errors import UsageError

MAX_POINTS = 2000
MAP_POINTS = 20000
#: Display scale of SI quantities: (factor, unit label).
_DISPLAY = {"displacement": (1e3, "mm"), "angle": (1e3, "mrad"), "velocity": (1e3, "mm/s"),
            "angular_velocity": (1e3, "mrad/s")}


HELP = "watch a run being written"


def add_arguments(p) -> None:
    p.add_argument("run_file", metavar="RUN.h5", help="run file being written (or written)")
    p.add_argument("--once", metavar="PNG", help="render one frame to PNG and exit")
    p.add_argument("--interval", type=float, default=1.0, metavar="S",
                   help="seconds between updates (default 1)")
    p.add_argument("--window", type=float, default=10.0, metavar="S",
                   help="seconds of time trace shown (default 10; 0 = the whole run)")
    p.add_argument("--max-points", type=int, default=MAX_POINTS, metavar="N",
                   help=f"points per trace after min/max decimation (default {MAX_POINTS})")
    p.add_argument("--map-points", type=int, default=MAP_POINTS, metavar="N",
                   help=f"most points kept in the force-state map (default {MAP_POINTS})")
    p.add_argument("--run", metavar="NAME", help="which run of a file holding several")
    p.add_argument("--wait", type=float, default=10.0, metavar="S",
                   help="how long to wait for the file to appear (default 10)")


# ---------------------------------------------------------------- decimation

def minmax_decimate(t, y, max_points=MAX_POINTS):
    """At most ``max_points`` (t, y) pairs keeping each bin's minimum and
    maximum in time order, so peaks and the envelope survive."""
    t = np.asarray(t)
    y = np.asarray(y)
    n = y.size
    if n <= max_points:
        return t, y
    bins = max(1, max_points // 2)
    per = int(math.ceil(n / bins))
    bins = int(math.ceil(n / per))
    pad = bins * per - n
    yy = np.concatenate([y, np.full(pad, y[-1])]) if pad else y
    yy = yy.reshape(bins, per)
    imin = np.argmin(yy, axis=1)
    imax = np.argmax(yy, axis=1)
    base = np.arange(bins) * per
    first = np.minimum(imin, imax) + base
    second = np.maximum(imin, imax) + base
    idx = np.empty(2 * bins, dtype=np.int64)
    idx[0::2], idx[1::2] = first, second
    idx = np.minimum(idx, n - 1)
    return t[idx], y[idx]


class _Thinned:
    """Points of the whole run at a stride that doubles to stay under a budget."""

    def __init__(self, budget):
        self.budget = max(16, int(budget))
        self.stride = 1
        self.idx = np.zeros(0, dtype=np.int64)
        self.cols: list[np.ndarray] | None = None

    def add(self, start, *cols):
        n = cols[0].size
        first = (-start) % self.stride
        sel = np.arange(first, n, self.stride)
        new_idx = start + sel
        new = [np.asarray(c)[sel] for c in cols]
        if self.cols is None:
            self.cols = new
        else:
            self.cols = [np.concatenate([a, b]) for a, b in zip(self.cols, new)]
        self.idx = np.concatenate([self.idx, new_idx])
        while self.idx.size > self.budget:
            self.stride *= 2
            keep = self.idx % self.stride == 0
            self.idx = self.idx[keep]
            self.cols = [c[keep] for c in self.cols]


# ---------------------------------------------------------------- the reader

class RunView:
    """A SWMR reader of one run, updated by :meth:`poll`."""

    def __init__(self, path, run=None, *, window_s=10.0, max_points=MAX_POINTS,
                 map_points=MAP_POINTS):
        self.path = Path(path)
        self.run = run
        self.window_s = float(window_s)
        self.max_points = int(max_points)
        self.map = _Thinned(map_points)
        self.f = None
        self.n = 0                 # consistent samples seen
        self.map_n = 0             # samples already added to the map
        self.finished = False      # writer wrote its end (event or end mark)
        self.complete = False
        self.closed = False        # end mark (n_samples) present
        self.events = []
        self.segments = []
        self._stale_polls = 0
        self._open()

    # -- file handling

    def _open(self):
        from identify.runfile import (
            Reading,
            channel_datasets,
            counter_dataset,
            event_rows,
            open_run,
            run_header,
            segment_rows,
        )

        p = self.path
        # No file lock: a viewer must never keep the writer from its end mark.
        opened = open_run(p, self.run, locking=False)
        try:
            with Reading(p) as reading:
                g, self.run = opened.group, opened.name
                where = reading.member = opened.where
                head = run_header(g, p, where)
                self.rate = head.sample_rate_hz
                self.closed = head.n_samples is not None
                self.complete = head.complete
                # Checked once here so that polling can trust types and shapes.
                channel_datasets(g, p, where)
                counter_dataset(g, p, where)
                segment_rows(g, p, where)
                event_rows(g, p, where)
                self._setup_channels(g)
        except Exception:
            opened.close()
            raise
        self.g = g
        self.f = opened.file

    def reopen(self):
        """Close and open again: attributes (the end mark) are only read at open."""
        self.close()
        self._open()

    def close(self):
        if self.f is not None:
            try:
                self.f.close()
            except Exception:
                pass
            self.f = None

    def _setup_channels(self, g):
        from identify.recording import CHANNEL_UNITS
        from identify.runfile import channel_datasets
        from identify.units import COLUMN_NAMES, conversion

        self.channels = []   # (name, quantity, factor to SI, si units)
        for name, d in channel_datasets(g, self.path, f"/runs/{self.run}").items():
            quantity = _s(d.attrs.get("quantity", "")).strip().lower()
            units = _s(d.attrs.get("units", ""))
            factor, q, u = 1.0, quantity or name, units
            if quantity in COLUMN_NAMES and quantity != "time":
                try:
                    conv = conversion(quantity, units, self.path)
                    factor, q, u = conv.factor, conv.quantity, CHANNEL_UNITS[conv.quantity]
                except RecordingError:
                    pass
            self.channels.append((name, q, factor, u))

        def pick(quantities):
            named = [c for c in self.channels if c[0] in quantities]
            cands = [c for c in self.channels if c[1] in quantities]
            return (named or cands or [None])[0]

        self.role = {"force": pick(("force", "moment")),
                     "displacement": pick(("displacement", "angle")),
                     "velocity": pick(("velocity", "angular_velocity")),
                     "acceleration": pick(("acceleration", "angular_acceleration"))}

    # -- reading

    def _datasets(self):
        return self.g["channels"], self.g.get("sample_counter")

    def poll(self) -> bool:
        """Refresh; True if new samples arrived."""
        ch, counter = self._datasets()
        for name, *_ in self.channels:
            ch[name].refresh()
        lengths = [ch[name].shape[0] for name, *_ in self.channels]
        if counter is not None:
            counter.refresh()
            lengths.append(counter.shape[0])
        n = min(lengths) if lengths else 0
        for tab in ("segments", "events"):
            if tab in self.g:
                self.g[tab].refresh()
        where = f"/runs/{self.run}"
        self.events = [(e["time_s"], e["sample"], e["kind"], e["message"])
                       for e in event_rows(self.g, self.path, where)]
        self.segments = [(r["index"], r["kind"], r["first_sample"], r["last_sample"])
                         for r in segment_rows(self.g, self.path, where)]
        grew = n > self.n
        self.n = max(self.n, n)
        if any(e[2] == "end" for e in self.events):
            self.finished = True
        if grew:
            self._stale_polls = 0
            self._update_map()
        else:
            self._stale_polls += 1
        if not self.closed and (self.finished or self._stale_polls >= 3):
            # No new data for a while, or the writer said "end": look for the end mark.
            keep = (self.n, self.map_n)
            self.reopen()
            self.n, self.map_n = keep
            self._stale_polls = 0
        if self.closed:
            self.finished = True
        return grew

    def _read(self, name, factor, a, b):
        from identify.runfile import Reading
        with Reading(self.path, f"/runs/{self.run}/channels/{name}"):
            x = np.asarray(self.g["channels"][name][a:b], dtype=np.float64)
        return x * factor if factor != 1.0 else x

    @property
    def t0(self) -> float:
        """Time of row 0 [s]: the first counter value over the rate."""
        counter = self.g.get("sample_counter")
        if counter is not None and counter.shape[0]:
            return float(counter[0]) / self.rate
        return 0.0

    def _update_map(self):
        F, X, V = self.role["force"], self.role["displacement"], self.role["velocity"]
        if F is None or X is None:
            self.map_n = self.n
            return
        a, b = self.map_n, self.n
        if b <= a:
            return
        f = self._read(F[0], F[2], a, b)
        x = self._read(X[0], X[2], a, b)
        if V is not None:
            v = self._read(V[0], V[2], a, b)
        else:
            v = self._derivative(X, a, b)
        self.map.add(a, x, v, f)
        self.map_n = b

    def _derivative(self, X, a, b):
        from scipy.signal import savgol_filter

        w = max(5, int(round(0.002 * self.rate)) | 1)
        lo = max(0, a - w)
        x = self._read(X[0], X[2], lo, b)
        if x.size < w:
            return np.gradient(x, 1.0 / self.rate)[a - lo:] if x.size > 1 else np.zeros(b - a)
        v = savgol_filter(x, w, 2, deriv=1, delta=1.0 / self.rate, mode="interp")
        return v[a - lo:]

    def traces(self):
        """[(name, quantity, units, t, y)] of the shown window, decimated."""
        n = self.n
        if n == 0:
            return []
        k = n if self.window_s <= 0 else min(n, int(round(self.window_s * self.rate)))
        a = n - k
        t = self.t0 + np.arange(a, n) / self.rate
        out = []
        for name, q, factor, units in self.channels:
            y = self._read(name, factor, a, n)
            scale, u = _DISPLAY.get(q, (1.0, units))
            td, yd = minmax_decimate(t, y * scale if scale != 1.0 else y, self.max_points)
            out.append((name, q, u, td, yd))
        return out


# ---------------------------------------------------------------- drawing

def _state_text(view):
    if view.complete:
        return "complete"
    if view.closed:
        return "ended incomplete"
    if view.finished:
        return "ending"
    return "running"


def _coloured_scatter(fig, ax, x, y, c, cmap, xlabel, ylabel, clabel):
    """One force-state view: points coloured by a third quantity, with its colour bar."""
    sc = ax.scatter(x, y, c=c, s=2, cmap=cmap, rasterized=True, linewidths=0)
    ax.set_xlabel(xlabel, fontsize=8)
    ax.set_ylabel(ylabel, fontsize=8)
    ax.tick_params(labelsize=7)
    cb = fig.colorbar(sc, ax=ax)
    cb.set_label(clabel, fontsize=7)
    cb.ax.tick_params(labelsize=6)


def draw(fig, view):
    """Draw one frame of ``view`` on a matplotlib Figure."""
    fig.clear()
    traces = view.traces()
    nt = max(1, len(traces))
    gs = fig.add_gridspec(nt, 2, width_ratios=(1.5, 1.0))
    ax0 = None
    seg_times = [view.t0 + first / view.rate for (_, _, first, _) in view.segments]
    for i, (name, q, units, t, y) in enumerate(traces):
        ax = fig.add_subplot(gs[i, 0], sharex=ax0)
        ax0 = ax0 or ax
        ax.plot(t, y, lw=0.7, color=f"C{i}")
        ax.set_ylabel(f"{name}\n[{units}]", fontsize=8)
        ax.tick_params(labelsize=7)
        if t.size:
            for ts in seg_times:
                if t[0] <= ts <= t[-1]:
                    ax.axvline(ts, color="0.6", lw=0.6, ls="--")
        if i < len(traces) - 1:
            ax.tick_params(labelbottom=False)
    if ax0 is not None:
        fig.axes[-1].set_xlabel("time [s]", fontsize=8)

    F, X, V = view.role["force"], view.role["displacement"], view.role["velocity"]
    ax1 = fig.add_subplot(gs[: max(1, nt // 2), 1])
    ax2 = fig.add_subplot(gs[max(1, nt // 2):, 1]) if nt > 1 else None
    m = view.map
    if F is None or X is None or m.cols is None or not m.idx.size:
        ax1.text(0.5, 0.5, "no force and displacement channels" if (F is None or X is None)
                 else "waiting for samples", ha="center", va="center", transform=ax1.transAxes)
        ax1.set_axis_off()
        if ax2 is not None:
            ax2.set_axis_off()
    else:
        x, v, f = m.cols
        xs, xu = _DISPLAY.get(X[1], (1.0, X[3]))
        vq = "velocity" if X[1] == "displacement" else "angular_velocity"
        vs, vu = _DISPLAY.get(vq, (1.0, "?"))
        vlabel = "velocity" + ("" if V is not None else " (d/dt of displacement)")
        _coloured_scatter(fig, ax1, x * xs, f, v * vs, "coolwarm", f"{X[0]} [{xu}]",
                          f"{F[0]} [{F[3]}]\n(restoring-force proxy)", f"{vlabel} [{vu}]")
        if ax2 is not None:
            _coloured_scatter(fig, ax2, x * xs, v * vs, f, "viridis", f"{X[0]} [{xu}]",
                              f"{vlabel} [{vu}]", f"{F[0]} [{F[3]}]")
        ax1.set_title(f"force-state map: {m.idx.size} points (1 in {m.stride} samples)", fontsize=8)
    last_event = view.events[-1] if view.events else None
    ev = f"; last event: {last_event[2]} {last_event[3][:60]}" if last_event else ""
    fig.suptitle(f"{view.path.name} run {view.run}: {view.n} samples "
                 f"({view.n / view.rate:.1f} s at {view.rate:g} Hz), {_state_text(view)}{ev}",
                 fontsize=9)


def render_png(path, out, *, run=None, window_s=10.0, max_points=MAX_POINTS, map_points=MAP_POINTS):
    """One frame of the run as it is now, written to ``out`` (PNG)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    view = RunView(path, run, window_s=window_s, max_points=max_points, map_points=map_points)
    try:
        view.poll()
        fig = Figure(figsize=(12, 7), dpi=100, layout="constrained")
        FigureCanvasAgg(fig)
        draw(fig, view)
        from identify.atomic import write_atomic
        write_atomic(out, lambda tmp: fig.savefig(tmp, format="png"))
    finally:
        view.close()
    return view


def _wait_for(path, wait_s):
    deadline = time.monotonic() + max(0.0, wait_s)
    while True:
        try:
            return RunView(path)  # probe: the file exists and opens as a run file
        except RecordingError as exc:
            transient = "file not found" in exc.problem or "cannot open" in exc.problem or \
                "not an HDF5" in exc.problem or "no runs" in exc.problem
            if not transient or time.monotonic() >= deadline:
                raise
            time.sleep(0.2)


def _has_display():
    if sys.platform.startswith(("win", "darwin")):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def run(args) -> int:
    if args.interval <= 0:
        raise UsageError(f"--interval {args.interval!r}: expected seconds > 0")
    if args.max_points < 10:
        raise UsageError(f"--max-points {args.max_points!r}: expected at least 10")
    try:
        probe = _wait_for(args.run_file, args.wait)
        probe.close()
        if args.once:
            out = Path(args.once)
            if not out.parent.exists():
                raise UsageError(f"{out}: folder {out.parent} does not exist")
            from identify.runfile import Reading
            with Reading(args.run_file, "/runs"):  # a damaged chunk: one line, not a traceback
                view = render_png(args.run_file, out, run=args.run, window_s=args.window,
                                  max_points=args.max_points, map_points=args.map_points)
            print(f"wrote {out}: {view.n} samples, {_state_text(view)}")
            return 0
        if not _has_display():
            raise UsageError("no display (DISPLAY is not set): use --once PNG to render a frame")
        return _interactive(args)
    except RecordingError as exc:
        raise UsageError(str(exc)) from None


_NON_INTERACTIVE = {"agg", "pdf", "ps", "svg", "pgf", "cairo", "template", "module://matplotlib_inline.backend_inline"}


def _interactive(args) -> int:
    import matplotlib.pyplot as plt

    backend = str(plt.get_backend()).lower()
    if backend in _NON_INTERACTIVE:
        raise UsageError(f"matplotlib backend {backend!r} cannot show a window: use --once PNG, "
                         f"or set MPLBACKEND to an interactive one (e.g. TkAgg, QtAgg)")
    view = RunView(args.run_file, args.run, window_s=args.window, max_points=args.max_points,
                   map_points=args.map_points)
    try:
        fig = plt.figure(figsize=(12, 7), layout="constrained")
        view.poll()
        draw(fig, view)
        if view.finished:
            plt.show()           # a finished run: look at it until the window is closed
            return 0
        plt.ion()
        fig.show()
        while plt.fignum_exists(fig.number):
            plt.pause(args.interval)
            if view.poll() or view.finished:
                draw(fig, view)
                fig.canvas.draw_idle()
            if view.finished:
                print(f"{view.path}: run {view.run} {_state_text(view)} ({view.n} samples)")
                plt.pause(0.1)
                break
        return 0
    finally:
        view.close()
