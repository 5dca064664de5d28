"""``rigctl info RUN.h5 [--json] [--run NAME]``: what a run file holds.

Channels with their units and sample counts, the sample rate, segments,
events and whether the run completed.  It reads the file the way a SWMR
reader does, so it works on a run that is still being written (it sees the
last flush) and on the file of a writer that died (no end mark: reported
incomplete).

``--json`` prints one JSON object::

    {"file": ..., "run": "run001", "runs": ["run001"],
     "complete": false,
     "state": "complete" | "closed-incomplete" | "open-or-crashed",
     "sample_rate_hz": 51200.0,
     "n_samples": 123904,            # consistent rows: all channels and the counter
     "duration_s": 2.42,
     "channels": {"force": {"samples": 123904, "units": "N", "quantity": "force",
                            "sample_rate_hz": 51200.0, "dtype": "float32",
                            "sensitivity": ..., "sensitivity_units": ..., "range": ...}, ...},
     "sample_counter": {"samples": ..., "first": 0, "last": ..., "breaks": [{"row": .., "from": .., "to": ..}]},
     "segments": [{"index": 0, "kind": "sine", "frequency_hz": 5.0, "target_level": 8.0,
                   "achieved_level": 7.9, "level_units": "N", "first_sample": 0,
                   "last_sample": 9999, "open": false}, ...],
     "events": [{"time_s": 0.0, "sample": 0, "kind": "start", "message": "..."}, ...],
     "metadata": {"start_time": ..., "software_version": ..., "operator": ..., "host": ...,
                  "arm_length_m": ..., "plan": {...}, "instruments": {...}, "sensors": {...}},
     # an impact run only: its measured FRF points, and the planned ones not measured (yet)
     "frf": {"p001": {"response_node": 1, "response_component": 3, "reference_node": 9,
                      "reference_component": 3, "quantity": "mobility", "averages": 3,
                      "rejected": 0, "lines": 2000, "frequency_hz": [0.5, 1000.0]}, ...},
     "frf_not_measured": ["p003", ...]}

NaN values are written as null.  ``state``: ``complete`` (clean end),
``closed-incomplete`` (the writer closed it but the run was aborted or had
errors), ``open-or-crashed`` (no end mark: being written, or the writer died).

A run with no end mark also gets ``"hint"``: run ``rigctl recover RUN.h5``
once no writer has it open.

Exit status: 0 the file was described (whatever the run's state); 2 the
file is missing, not HDF5, truncated, not a run file, has no such run, or a
member is not what the layout says (one line naming the member and what was
expected; see identify.runfile's reading helpers).
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np

from identify.errors import RecordingError
from identify.runfile import attr_text as _s

from ..errors import UsageError

#: Rows of segments/events printed in the human summary (JSON has all).
MAX_ROWS = 40
#: Rows read per step when scanning the sample counter for breaks.
_SCAN = 1 << 20


HELP = "describe a run file (also one being written or crashed)"


def add_arguments(p) -> None:
    p.add_argument("run_file", metavar="RUN.h5", help="run file (may be being written)")
    p.add_argument("--run", metavar="NAME", help="which run of a file holding several")
    p.add_argument("--json", action="store_true", help="print JSON instead of a summary")


def _num(v):
    v = float(v)
    return None if not math.isfinite(v) else v


def _jsonish(v):
    if isinstance(v, (bytes, np.bytes_)):
        return _s(v)
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, np.ndarray):
        return [_jsonish(x) for x in v.tolist()]
    return v


#: How long a reader waits for a writer that holds the file locked while it
#: writes its end mark [s].
RETRY_S = 2.0


def open_run(path, run=None):
    """The run asked for (or the only one), opened the way every ``rigctl``
    reader opens it; RecordingError with one line if it is not a run file."""
    from identify.runfile import open_run as _open_run

    return _open_run(path, run, retry_s=RETRY_S, hint="choose one with --run")


def _counter_breaks(counter, n, limit=10):
    """First ``limit`` places where the counter does not step by one, in rows 0..n-1."""
    breaks = []
    prev = None
    for start in range(0, n, _SCAN):
        c = counter[start:min(n, start + _SCAN)].astype(np.int64)
        if prev is not None and c.size and c[0] != prev + 1:
            breaks.append({"row": start, "from": int(prev), "to": int(c[0])})
        for i in np.flatnonzero(np.diff(c) != 1)[:limit]:
            breaks.append({"row": start + int(i) + 1, "from": int(c[i]), "to": int(c[i + 1])})
        if len(breaks) >= limit or not c.size:
            break
        prev = int(c[-1])
    return breaks[:limit]


def describe(path, run=None) -> dict:
    """Everything ``rigctl info`` reports, as a JSON-able dict."""
    from identify.runfile import (
        Reading,
        channel_datasets,
        counter_dataset,
        event_rows,
        run_header,
        segment_rows,
    )

    path = Path(path)
    with open_run(path, run) as opened, Reading(path) as reading:
        g, run, names, where = opened.group, opened.name, opened.names, opened.where
        reading.member = where
        head = run_header(g, path, where)
        attrs = g.attrs
        rate = head.sample_rate_hz
        complete = head.complete
        closed = head.n_samples is not None
        channels = {}
        lengths = []
        for name, d in channel_datasets(g, path, where).items():
            reading.member = f"{where}/channels/{name}"
            info = {"samples": int(d.shape[0]), "units": _s(d.attrs.get("units", "")),
                    "quantity": _s(d.attrs.get("quantity", "")), "sample_rate_hz": _num(rate),
                    "dtype": str(d.dtype)}
            for key in ("sensitivity", "sensitivity_units", "range"):
                if key in d.attrs:
                    info[key] = _jsonish(d.attrs[key])
            channels[name] = info
            lengths.append(int(d.shape[0]))
        counter_info = None
        n = min(lengths) if lengths else 0
        c = counter_dataset(g, path, where)
        if c is not None:
            reading.member = f"{where}/sample_counter"
            nc = int(c.shape[0])
            n = min(n, nc) if lengths else nc
            breaks = _counter_breaks(c, n) if n else []
            counter_info = {"samples": nc, "first": int(c[0]) if nc else None,
                            "last": int(c[n - 1]) if n else None, "breaks": breaks}
        if head.n_samples is not None:
            n = min(n, head.n_samples)
        reading.member = f"{where}/segments"
        segments = []
        for row in segment_rows(g, path, where):
            last = row["last_sample"]
            segments.append({
                "index": row["index"], "kind": row["kind"],
                "frequency_hz": _num(row["frequency_hz"]), "target_level": _num(row["target_level"]),
                "achieved_level": _num(row["achieved_level"]), "level_units": row["level_units"],
                "first_sample": row["first_sample"], "last_sample": last if last >= 0 else None,
                "open": last < 0})
        reading.member = f"{where}/events"
        events = [dict(e, time_s=_num(e["time_s"])) for e in event_rows(g, path, where)]
        frf, frf_pending = _frf_points(g, reading, where)
        reading.member = where
        meta = {}
        for key in ("start_time", "software_version", "operator", "host"):
            if key in attrs:
                meta[key] = _s(attrs[key])
        if "arm_length_m" in attrs:
            meta["arm_length_m"] = head.arm_length_m
        for key in ("plan", "instruments", "sensors"):
            if key in attrs:
                try:
                    meta[key] = json.loads(_s(attrs[key]))
                except ValueError:
                    meta[key] = _s(attrs[key])
    state = "complete" if complete else ("closed-incomplete" if closed else "open-or-crashed")
    d = {"file": str(path), "run": run, "runs": names, "complete": complete, "state": state,
         "sample_rate_hz": _num(rate), "n_samples": int(n),
         "duration_s": _num(n / rate),
         "channels": channels, "sample_counter": counter_info, "segments": segments,
         "events": events, "metadata": meta}
    if frf or frf_pending:
        d["frf"] = frf
    if frf_pending:
        d["frf_not_measured"] = frf_pending
    if state == "open-or-crashed":
        d["hint"] = recover_hint(path)
    return d


def _frf_points(g, reading, where) -> tuple[dict, list[str]]:
    """The FRF points of an impact test (``/runs/<run>/frf/<point>``,
    docs/runfile.md): (measured points, names of planned points not measured
    (yet): a run streams its points, so one still running or stopped early
    has some)."""
    from identify.modal.frf_points import FrfLayoutError, read_frf_points

    group = g.get("frf")
    if group is None or not hasattr(group, "keys"):
        return {}, []
    reading.member = f"{where}/frf"
    try:
        points = read_frf_points(group, f"{where}/frf", include_undone=True)
    except FrfLayoutError as exc:
        raise RecordingError(reading.path, str(exc)) from None
    out = {}
    for p in points:
        if not p.done:
            continue
        info: dict = {"response_node": p.response[0], "response_component": p.response[1],
                      "reference_node": p.reference[0], "reference_component": p.reference[1],
                      "quantity": p.quantity, "averages": p.averages, "rejected": p.rejected,
                      "lines": int(p.frequency_hz.shape[0])}
        if p.frequency_hz.shape[0]:
            info["frequency_hz"] = [_num(float(p.frequency_hz[0])), _num(float(p.frequency_hz[-1]))]
        out[p.name] = info
    return out, [p.name for p in points if not p.done]


def recover_hint(path) -> str:
    return (f"if no writer has it open any more, run 'rigctl recover {path}' to make it a closed "
            f"file that any HDF5 reader opens")


def _fmt(v, spec="g"):
    return "-" if v is None else format(v, spec)


def format_summary(d: dict) -> str:
    lines = []
    state = {"complete": "complete",
             "closed-incomplete": "INCOMPLETE (closed by the writer: aborted or ended with errors)",
             "open-or-crashed": "INCOMPLETE (no end mark: still being written, or the writer died)"}
    lines.append(f"{d['file']}: run {d['run']!r}" +
                 (f" ({len(d['runs'])} runs: {', '.join(d['runs'])})" if len(d["runs"]) > 1 else ""))
    lines.append(f"  state: {state[d['state']]}")
    if d.get("hint"):
        lines.append(f"  hint: {d['hint']}")
    m = d["metadata"]
    who = ", ".join(x for x in (
        f"started {m['start_time']}" if m.get("start_time") else "",
        f"by {m['operator']}" if m.get("operator") else "",
        f"on {m['host']}" if m.get("host") else "",
        m.get("software_version", "")) if x)
    if who:
        lines.append(f"  {who}")
    plan = m.get("plan")
    if isinstance(plan, dict) and plan:
        lines.append(f"  plan: {plan.get('name') or plan.get('kind') or '?'}"
                     + (f" ({plan['kind']})" if plan.get("kind") and plan.get("name") else ""))
    if m.get("arm_length_m") is not None:
        lines.append(f"  arm length: {m['arm_length_m']:g} m")
    lines.append(f"  {_fmt(d['sample_rate_hz'])} Hz, {d['n_samples']} consistent samples "
                 f"({_fmt(d['duration_s'], '.3f')} s)")
    lines.append(f"  channels ({len(d['channels'])}):")
    width = max([len(k) for k in d["channels"]] + [4])
    for name, c in d["channels"].items():
        lines.append(f"    {name:<{width}}  {c['quantity']:<14} [{c['units']}]".ljust(width + 30)
                     + f"  {c['samples']} samples")
    sc = d["sample_counter"]
    if sc is not None:
        text = f"  sample counter: {sc['samples']} values"
        if sc["first"] is not None:
            text += f", {sc['first']} .. {sc['last']}"
        text += ", continuous" if not sc["breaks"] else \
            f", {len(sc['breaks'])} break(s): " + "; ".join(
                f"row {b['row']}: {b['from']} -> {b['to']}" for b in sc["breaks"][:3])
        lines.append(text)
    segs = d["segments"]
    lines.append(f"  segments ({len(segs)}):")
    for s in segs[:MAX_ROWS]:
        f = "" if s["frequency_hz"] is None else f" {s['frequency_hz']:g} Hz"
        lv = "" if s["target_level"] is None else f" target {s['target_level']:g}"
        ach = "" if s["achieved_level"] is None else f" achieved {s['achieved_level']:g}"
        units = f" {s['level_units']}" if (lv or ach) and s["level_units"] else ""
        last = "open" if s["open"] else s["last_sample"]
        lines.append(f"    {s['index']:>4} {s['kind']:<7}{f}{lv}{ach}{units}  samples {s['first_sample']}..{last}")
    if len(segs) > MAX_ROWS:
        lines.append(f"    ... {len(segs) - MAX_ROWS} more (see --json)")
    ev = d["events"]
    lines.append(f"  events ({len(ev)}):")
    for e in ev[:MAX_ROWS]:
        lines.append(f"    {_fmt(e['time_s'], '9.3f')} s  sample {e['sample']:<9} {e['kind']:<10} {e['message']}")
    if len(ev) > MAX_ROWS:
        lines.append(f"    ... {len(ev) - MAX_ROWS} more (see --json)")
    frf = d.get("frf") or {}
    pending = d.get("frf_not_measured") or []
    if pending:
        shown = " ".join(pending[:MAX_ROWS]) + (" ..." if len(pending) > MAX_ROWS else "")
        lines.append(f"  FRF points ({len(frf)} of {len(frf) + len(pending)} measured; not "
                     f"measured: {shown}):")
    elif frf:
        lines.append(f"  FRF points ({len(frf)}):")
    if frf:
        for name, p in list(frf.items())[:MAX_ROWS]:
            band = p.get("frequency_hz")
            lines.append(
                f"    {name}  response node {p.get('response_node', '?')} component "
                f"{p.get('response_component', '?')}, reference node {p.get('reference_node', '?')} "
                f"component {p.get('reference_component', '?')}: {p.get('quantity', '?')}, "
                f"{p.get('averages', '?')} averages, {p.get('rejected', 0)} rejected, "
                f"{p['lines']} lines" + (f" {band[0]:g}..{band[1]:g} Hz" if band else ""))
        if len(frf) > MAX_ROWS:
            lines.append(f"    ... {len(frf) - MAX_ROWS} more (see --json)")
    return "\n".join(lines)


def run(args) -> int:
    import warnings

    try:
        with warnings.catch_warnings():
            # A damaged file's numbers must give our one line, not numpy's.
            warnings.simplefilter("ignore")
            d = describe(args.run_file, run=args.run)
    except RecordingError as exc:
        raise UsageError(str(exc)) from None
    if args.json:
        json.dump(d, sys.stdout, indent=1, allow_nan=False)
        sys.stdout.write("\n")
    else:
        print(format_summary(d))
    return 0
