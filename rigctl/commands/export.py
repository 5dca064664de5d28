"""``rigctl export RUN.h5 --uff OUT.uff | --csv OUT.csv``: a run for other tools.

``--uff``: one universal-file dataset 58 (function at nodal DOF) per channel,
function type 1 (time response), even abscissa spacing starting at the
run's first sample time, written with pyuff (``prepare_58`` +
``UFF.write_sets``), ASCII by default or binary 58b with ``--binary``.
Channels with a known quantity are written in SI (N, m, m/s, m/s^2, N*m,
rad, ...) with the specific data type and units exponents of that quantity
(record 8/9: 17 time; 13 excitation force; 8 displacement; 11 velocity;
12 acceleration; 1 general for the rest, e.g. drive voltage, kept in its
own units); abscissa in seconds.  Tip channels are response node 1,
direction +Z (3; 6 = +Z rotation for angles and moments); other channels
are scalar (node 0, direction 0).  The UFF header stores the abscissa
increment with 6 significant digits (format E13.5), so ID line 4 also
carries the exact ``sample_rate_hz=...``; ID line 1 names the channel, 2 the
file and run, 3 the start time (DD-MMM-YY HH:MM:SS, UTC), 5 the software.

``--csv``: the project's CSV interchange file (``identify.csvfile.write_csv``)
of the run as ``identify`` reads it (analysed channels in SI, segments as
labels, metadata lines).

Both read the consistent part of the run (an incomplete run up to its last
flush, cut at a sample-counter break).  Output is written to a temporary
name in the same folder and renamed, so a failure never leaves a partial
file under the real name.

``--frf`` (an impact run): the measured FRFs (``/runs/<run>/frf``, the
points done so far) instead of the time channels, as ``identify update``
reads them: ``--uff`` one dataset 58 per point, function type 4 (FRF), in
the run's quantity (mobility, receptance or accelerance over force, SI),
response and reference node/direction as in the run; ``--csv`` the
documented FRF table (README, "Measured FRFs").

An incomplete run is exported with a ``warning:`` line after the result.

Exit status: 0 written; 2 bad input (missing/not a run file, a malformed
member, no such run or channel, no samples, unwritable output) with one line
on stderr.
"""

from __future__ import annotations

from datetime import datetime
from pathlib import Path

import numpy as np

from identify.atomic import write_atomic
from identify.errors import RecordingError
from identify.runfile import attr_text as _s

from ..errors import UsageError

#: SI quantity -> (specific data type, length exp, force exp, rotational)
_UFF_TYPES = {
    "force": (13, 0, 1, False),
    "moment": (13, 1, 1, True),
    "displacement": (8, 1, 0, False),
    "angle": (8, 0, 0, True),
    "velocity": (11, 1, 0, False),
    "angular_velocity": (11, 0, 0, True),
    "acceleration": (12, 1, 0, False),
    "angular_acceleration": (12, 0, 0, True),
}


HELP = "export a run as UFF 58 time data or CSV"


def add_arguments(p) -> None:
    p.add_argument("run_file", metavar="RUN.h5", help="run file")
    p.add_argument("--uff", metavar="OUT.uff", help="write UFF dataset 58 time data, one per channel")
    p.add_argument("--csv", metavar="OUT.csv", help="write the CSV interchange file")
    p.add_argument("--binary", action="store_true", help="UFF: binary 58b instead of ASCII")
    p.add_argument("--channels", metavar="A,B,..", help="UFF: only these channels (dataset names)")
    p.add_argument("--run", metavar="NAME", help="which run of a file holding several")
    p.add_argument("--frf", action="store_true",
                   help="an impact run's measured FRFs instead of the time channels")


def uff_channels(path, run=None, channels=None):
    """(recording, [(name, quantity, units, samples, calibration attrs)]) for the UFF export.

    Every channel dataset of the run, cut to the consistent length that
    :func:`identify.runfile.read_run` finds; quantities it knows in SI.
    """
    from identify.runfile import Reading, channel_datasets, read_run
    from identify.units import COLUMN_NAMES, conversion

    from .info import open_run

    rec = read_run(path, run=run)
    run = rec.metadata.get("run", run)
    n = rec.n_samples
    out = []
    with open_run(path, run) as opened, Reading(path) as reading:
        run, where = opened.name, opened.where
        ch = channel_datasets(opened.group, Path(path), where)
        names = list(ch)
        if channels is not None:
            unknown = [c for c in channels if c not in names]
            if unknown:
                raise RecordingError(path, f"no channel {unknown[0]!r} in run {run!r}; channels: "
                                           f"{', '.join(names)}")
            names = [c for c in channels]
        for name in names:
            d = ch[name]
            reading.member = f"{where}/channels/{name}"
            quantity = _s(d.attrs.get("quantity", "")).strip().lower()
            units = _s(d.attrs.get("units", ""))
            x = np.asarray(d[:n], dtype=np.float64)
            if quantity in COLUMN_NAMES and quantity != "time":
                try:
                    conv = conversion(quantity, units, path)
                except RecordingError:
                    conv = None
                if conv is not None:
                    from identify.recording import CHANNEL_UNITS
                    quantity = conv.quantity
                    x = x * conv.factor if conv.factor != 1.0 else x
                    units = CHANNEL_UNITS[quantity]
            attrs = {k: d.attrs[k] for k in d.attrs}
            out.append((name, quantity, units, x, attrs))
    return rec, out


def _id_time(start_time: str | None) -> str:
    if not start_time:
        return "NONE"
    try:
        t = datetime.fromisoformat(start_time.replace("Z", "+00:00"))
    except ValueError:
        return start_time[:80]
    return t.strftime("%d-%b-%y %H:%M:%S").upper()


def uff_datasets(path, run=None, channels=None, binary=False) -> list[dict]:
    """The dataset-58 dicts (``pyuff.prepare_58``) of a run's channels."""
    import pyuff

    rec, chans = uff_channels(path, run, channels)
    rate = rec.sample_rate_hz
    n = rec.n_samples
    t = rec.start_time_s + np.arange(n) / rate
    run_name = rec.metadata.get("run", run or "")
    sw = rec.metadata.get("software_version", "")
    sets = []
    for k, (name, quantity, units, x, attrs) in enumerate(chans):
        spec, len_exp, force_exp, rot = _UFF_TYPES.get(quantity, (1, 0, 0, False))
        tip = quantity in _UFF_TYPES
        d = pyuff.prepare_58(
            binary=1 if binary else 0,
            id1=f"{name} ({quantity or 'unknown'})"[:80],
            id2=f"{Path(path).name} run {run_name}"[:80],
            id3=_id_time(rec.metadata.get("start_time")),
            id4=f"sample_rate_hz={rate!r} n_samples={n}"[:80],
            id5=f"rigctl export from {sw}"[:80] if sw else "rigctl export",
            func_type=1, ver_num=0, load_case_id=0,
            rsp_ent_name=name[:10], rsp_node=1 if tip else 0, rsp_dir=(6 if rot else 3) if tip else 0,
            ref_ent_name="NONE", ref_node=0, ref_dir=0,
            abscissa_spacing=1, abscissa_spec_data_type=17,
            abscissa_len_unit_exp=0, abscissa_force_unit_exp=0, abscissa_temp_unit_exp=0,
            abscissa_axis_units_lab="s",
            ordinate_spec_data_type=spec, ordinate_len_unit_exp=len_exp,
            ordinate_force_unit_exp=force_exp, ordinate_temp_unit_exp=0,
            ordinate_axis_units_lab=(units or "NONE")[:20],
            orddenom_spec_data_type=0, z_axis_spec_data_type=0,
            data=x, x=t)
        d["func_id"] = k + 1
        d["abscissa_axis_lab"] = "Time"
        d["ordinate_axis_lab"] = (quantity or name)[:20]
        d["abscissa_min"] = float(t[0])
        d["abscissa_inc"] = 1.0 / rate
        sets.append(d)
    return sets


def write_uff(path, out, run=None, channels=None, binary=False) -> int:
    import pyuff

    sets = uff_datasets(path, run, channels, binary)

    def writer(tmp):
        # mode "add" on a fresh file: pyuff 2.5 truncates the header of a binary
        # 58b set written in "overwrite" mode.
        if tmp.exists():
            tmp.unlink()
        open(tmp, "x").close()  # an unwritable folder: the OSError, not pyuff's bare Exception
        try:
            pyuff.UFF(str(tmp)).write_sets(sets, mode="add")
        except OSError:
            raise
        except Exception as exc:  # pyuff wraps its failures in Exception
            raise RecordingError(out, f"cannot write the UFF file ({exc})") from None

    write_atomic(out, writer)
    return len(sets)


def write_csv_export(path, out, run=None) -> int:
    from identify.csvfile import write_csv
    from identify.runfile import read_run

    rec = read_run(path, run=run)
    write_atomic(out, lambda tmp: write_csv(rec, tmp))
    return rec.n_samples


def run(args) -> int:
    if not args.uff and not args.csv:
        raise UsageError("export: give --uff OUT.uff and/or --csv OUT.csv")
    channels = None
    if getattr(args, "frf", False) and (args.binary or args.channels):
        raise UsageError("--binary and --channels apply to time data, not to --frf")
    if args.channels:
        channels = [c.strip() for c in args.channels.split(",") if c.strip()]
        if not args.uff:
            raise UsageError("--channels applies to --uff only (the CSV holds the analysed channels)")
    import warnings

    try:
        state = _run_state(args.run_file, args.run)  # one clear line for a missing or foreign file
        with warnings.catch_warnings():
            # A damaged file's numbers must give our one line, not numpy's.
            warnings.simplefilter("ignore")
            _export(args, channels)
    except RecordingError as exc:
        raise UsageError(str(exc)) from None
    if state is not None:
        print(f"warning: {state}")
    return 0


def _run_state(path, run):
    """What to warn about an incomplete run (None for a complete one)."""
    from identify.runfile import Reading, run_header

    from .info import open_run, recover_hint

    with open_run(path, run) as opened, Reading(path):
        name = opened.name
        head = run_header(opened.group, Path(path), opened.where)
    if head.complete:
        return None
    if head.n_samples is not None:
        return (f"run {name!r} is INCOMPLETE (closed by the writer: aborted or ended with errors); "
                f"its consistent samples were exported")
    return (f"run {name!r} is INCOMPLETE (no end mark: still being written, or the writer died); "
            f"its samples up to the last flush were exported; {recover_hint(path)}")


def write_frf_export(path, out, run=None, uff=True) -> tuple[int, str]:
    """The measured FRFs of an impact run as UFF 58 or the FRF CSV table;
    (points written, their quantity)."""
    from identify.modal.frf_io import read_runfile
    from identify.modal.frf_io import write_csv as write_frf_csv
    from identify.modal.frf_io import write_uff as write_frf_uff
    from identify.structure.errors import ModelError

    try:
        frfs = read_runfile(path, run)
    except ModelError as exc:
        raise RecordingError(path, str(exc).split(": ", 1)[-1]) from None
    kinds = {fr.quantity for fr in frfs}
    quantity = kinds.pop() if len(kinds) == 1 else "receptance"

    def writer(tmp):
        if uff:
            try:
                write_frf_uff(tmp, frfs, quantity)
            except OSError:
                raise
            except Exception as exc:  # pyuff wraps its failures in Exception
                raise RecordingError(out, f"cannot write the UFF file ({exc})") from None
        else:
            write_frf_csv(tmp, frfs, quantity)

    write_atomic(out, writer)
    return len(frfs), quantity


def _export(args, channels):
    if getattr(args, "frf", False):
        for out, uff in ((args.uff, True), (args.csv, False)):
            if out:
                n, q = write_frf_export(args.run_file, out, args.run, uff)
                form = "UFF datasets 58 (function type 4)" if uff else "the FRF CSV table"
                print(f"wrote {out}: {n} FRF point(s), {q}, as {form}")
        return
    if args.uff:
        k = write_uff(args.run_file, args.uff, args.run, channels, args.binary)
        print(f"wrote {args.uff}: {k} UFF dataset(s) 58{'b' if args.binary else ''}")
    if args.csv:
        n = write_csv_export(args.run_file, args.csv, args.run)
        print(f"wrote {args.csv}: {n} samples")
