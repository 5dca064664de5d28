"""``rigctl recover RUN.h5``: make a crash-left run file a normal, closed file.

A run killed while streaming leaves an SWMR file whose superblock still says
"open for writing": ``h5py.File(p, "r", swmr=True)`` reads it, a plain open
(HDFView, MATLAB, pandas, ``h5py.File(p, "r")``) refuses it until
``h5clear -s``.  The portable repair is a copy into a fresh file:

* every group, dataset and attribute is copied (same dtype, chunks,
  compression); the file is written with HDF5's default (widest-read)
  format rather than the writer's ``libver="latest"``;
* in a run without an end mark (no ``complete`` attribute) the channels and
  ``sample_counter`` are cut to the rows the counter covers (the writer
  writes a chunk's counter only after its samples, so a counter row proves
  its samples; rows past it are a half-flushed chunk nothing vouches for),
  event rows that were allocated but never written (empty ``kind``) are
  dropped, a ``recovered`` event is added, and the run gets
  ``complete = False``, ``n_samples``, ``last_flush_time`` (the file's last
  modification, ISO 8601 UTC), ``recovered_time`` and ``recovered_by``;
* an impact run's FRF points (streamed layout, docs/runfile.md) are kept as
  they are: a point with ``done = 1`` was flushed whole before its flag; a
  point without it was not measured, and any numbers a kill left half
  written in it are reset to NaN, so it reads as not measured everywhere;
* the copy is written under a temporary name next to the file, read back
  with a plain open and compared with what was copied (a digest of every
  dataset), and only then renamed over the original (``os.replace``, atomic).
  On any failure the original is untouched and the temporary file removed.

The run file's write lock (:mod:`rigctl.runlock`) is held throughout, so a
file that a run is still writing is refused (exit 2, naming the writer), and
no run can start on it while it is being recovered.
"""

from __future__ import annotations

import calendar
import hashlib
import os
import sys
import time
from pathlib import Path

import numpy as np

from ..errors import UsageError

#: Rows copied per read/write (bounds memory on long runs).
COPY_ROWS = 1 << 20


HELP = "make a crash-left run file a normal closed file (marked incomplete)"


def add_arguments(p) -> None:
    p.add_argument("file", metavar="RUN.h5", help="run file left by a crash (opens only as SWMR)")


def _iso(t: float) -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(t))


def _plain_state(path):
    """(opens with a plain h5py open, names of runs without an end mark) or None."""
    import h5py

    try:
        with h5py.File(path, "r") as f:
            runs = f.get("runs")
            if not isinstance(runs, h5py.Group):
                return None
            return [n for n in runs if isinstance(runs.get(n), h5py.Group)
                    and "complete" not in runs[n].attrs]
    except Exception:
        return None


def _copy_attrs(src, dst):
    for k, v in src.attrs.items():
        dst.attrs[k] = v


class _Copier:
    """Copies datasets and remembers a digest of what it wrote, for the check."""

    def __init__(self):
        self.digests: dict[str, tuple[tuple, str]] = {}
        # Every handle made stays open until the file is closed: HDF5 writes a
        # dataset's cached chunks when its last handle goes, and a failure
        # there would only be printed ("exception ignored"), never raised.
        self.keep: list = []

    def dataset(self, src, dst_parent, name, rows=None, keep=None):
        n = src.shape[0] if src.shape else None
        if rows is not None and n is not None:
            n = min(n, rows)
        kw = dict(dtype=src.dtype, chunks=src.chunks, compression=src.compression,
                  compression_opts=src.compression_opts, shuffle=src.shuffle,
                  fletcher32=src.fletcher32, fillvalue=src.fillvalue)
        if src.chunks is None:
            kw = dict(dtype=src.dtype)
        h = hashlib.blake2b(digest_size=16)
        if n is None:       # a scalar dataset
            value = src[()]
            d = dst_parent.create_dataset(name, data=value, dtype=src.dtype)
            h.update(np.asarray(value).tobytes())
            shape = ()
        elif keep is not None:
            data = src[:n]
            data = data[keep(data)]
            d = dst_parent.create_dataset(name, data=data, maxshape=src.maxshape, **kw)
            h.update(data.tobytes())
            shape = data.shape
        else:
            shape = (n,) + src.shape[1:]
            d = dst_parent.create_dataset(name, shape=shape, maxshape=src.maxshape, **kw)
            for a in range(0, n, COPY_ROWS):
                b = min(n, a + COPY_ROWS)
                block = src[a:b]
                d[a:b] = block
                h.update(np.ascontiguousarray(block).tobytes())
        self.keep.append(d)
        _copy_attrs(src, d)
        self.digests[d.name] = (shape, h.hexdigest())
        return d

    def group(self, src, dst_parent, name, rows_for=None, keep_for=None):
        import h5py

        g = dst_parent.create_group(name)
        self.keep.append(g)
        _copy_attrs(src, g)
        for k in src:
            obj = src.get(k)
            if obj is None:        # a dangling link: nothing to copy
                continue
            if isinstance(obj, h5py.Group):
                self.group(obj, g, k, rows_for, keep_for)
            elif isinstance(obj, h5py.Dataset):
                self.dataset(obj, g, k, rows=rows_for(obj) if rows_for else None,
                             keep=keep_for(obj) if keep_for else None)
        return g


def _consistent_rows(run):
    """Rows of a crashed run proved by the sample counter (all channels hold them)."""
    import h5py

    lengths = []
    ch = run.get("channels")
    if isinstance(ch, h5py.Group):
        lengths += [d.shape[0] for d in ch.values() if isinstance(d, h5py.Dataset) and d.shape]
    c = run.get("sample_counter")
    if isinstance(c, h5py.Dataset) and c.shape:
        lengths.append(c.shape[0])
    return min(lengths) if lengths else 0


def _start_epoch(run):
    from identify.runfile import attr_text
    try:
        text = attr_text(run.attrs.get("start_time", ""))
        return float(calendar.timegm(time.strptime(text, "%Y-%m-%dT%H:%M:%SZ")))
    except (ValueError, TypeError):
        return None


def _recover_into(src, dst, mtime, copier):
    """Copy file ``src`` into the empty file ``dst``; returns per-run notes."""
    import h5py

    from identify.runfile import EVENT_DTYPE, append_rows, event_row

    from ..stream import software_version

    _copy_attrs(src, dst)
    notes = []
    for k in src:
        obj = src.get(k)
        if k != "runs" and isinstance(obj, h5py.Group):
            copier.group(obj, dst, k)
        elif k != "runs" and isinstance(obj, h5py.Dataset):
            copier.dataset(obj, dst, k)
    runs = src["runs"]
    druns = dst.create_group("runs")
    _copy_attrs(runs, druns)
    for name in runs:
        run = runs.get(name)
        if not isinstance(run, h5py.Group):
            continue
        if "complete" in run.attrs:
            copier.group(run, druns, name)
            continue
        m = _consistent_rows(run)

        def rows_for(ds, m=m, run=run):
            parent = ds.parent.name
            if parent == run.name + "/channels" or ds.name == run.name + "/sample_counter":
                return m
            return None

        def keep_for(ds, run=run):
            if ds.name == run.name + "/events" and ds.dtype.names and "kind" in ds.dtype.names:
                return lambda rows: rows["kind"] != b""
            return None

        g = copier.group(run, druns, name, rows_for, keep_for)
        frf_note = _mark_unmeasured(g, copier)
        fs = float(run.attrs.get("sample_rate_hz", np.nan))
        seconds = m / fs if fs > 0 else float("nan")
        t0 = _start_epoch(run)
        ev = g.get("events")
        if isinstance(ev, h5py.Dataset) and ev.dtype == EVENT_DTYPE:
            msg = (f"rigctl recover: no end mark (crash); {m} samples kept{frf_note}, "
                   f"file last written {_iso(mtime)}")
            append_rows(ev, [event_row(mtime - t0 if t0 is not None else np.nan, m,
                                       "recovered", msg)])
            copier.digests.pop(ev.name, None)   # changed after the copy
        g.attrs["complete"] = False
        g.attrs["n_samples"] = np.int64(m)
        g.attrs["last_flush_time"] = _iso(mtime)
        g.attrs["recovered_time"] = _iso(time.time())
        g.attrs["recovered_by"] = software_version()
        notes.append((name, m, seconds, frf_note))
    return notes


def _mark_unmeasured(run, copier) -> str:
    """Reset the numbers of the FRF points not done to NaN in the copy
    ``run``; returns ``", FRFs of k of n points kept"`` ("" without points)."""
    from identify.modal.frf_points import LAYOUT

    frf = run.get("frf")
    if frf is None or not hasattr(frf, "keys") or frf.attrs.get("layout") != LAYOUT:
        return ""
    done = total = 0
    for name in frf:
        h = frf[name]
        if not hasattr(h, "keys") or "done" not in h:
            continue
        total += 1
        if int(h["done"][()]) == 1:
            done += 1
            continue
        for key in ("H1", "H2", "coherence"):
            ds = h.get(key)
            if ds is not None and ds.shape and not np.all(np.isnan(ds[()])):
                ds[...] = np.full(ds.shape, np.nan, dtype=ds.dtype)
                copier.digests.pop(ds.name, None)   # changed after the copy
    return f", FRFs of {done} of {total} points kept" if total else ""


def _verify(path, copier):
    """Reopen the copy with a plain open (what any reader does) and compare."""
    import h5py

    with h5py.File(path, "r") as f:
        for name, (shape, digest) in copier.digests.items():
            d = f[name]
            if d.shape != shape:
                raise ValueError(f"{name}: {d.shape} rows after the copy, expected {shape}")
            h = hashlib.blake2b(digest_size=16)
            if not shape:
                h.update(np.asarray(d[()]).tobytes())
            else:
                for a in range(0, shape[0], COPY_ROWS):
                    h.update(np.ascontiguousarray(d[a:a + COPY_ROWS]).tobytes())
            if h.hexdigest() != digest:
                raise ValueError(f"{name}: the copy differs from the original")


def recover(path) -> str:
    """Recover ``path`` in place; returns the line to print.  Raises UsageError."""
    import h5py

    from identify.errors import RecordingError
    from identify.runfile import runs_group

    from ..runlock import RunLocked, acquire
    from ..stream import RESERVE_ENV, _env_int, _free_bytes, _lost, describe_write_error

    path = Path(path)
    if not path.is_file():
        raise UsageError(f"{path}: no such file")
    try:
        lock = acquire(path)
    except RunLocked as exc:
        raise UsageError(str(exc).replace("; wait for that run to end or choose another --out",
                                          "; recover it after that run ends")) from None
    except OSError as exc:
        raise UsageError(f"{path}: cannot take the run file's lock ({exc.strerror or exc})") from None
    tmp = path.with_name(f".{path.name}.recover-{os.getpid()}")
    try:
        from ..runlock import remove_left_overs
        remove_left_overs(path)
        pending = _plain_state(path)
        if pending == []:
            return f"{path}: nothing to recover (it opens normally and every run has its end mark)"
        mtime = os.stat(path).st_mtime
        try:
            src = h5py.File(path, "r", swmr=True)
        except Exception:
            try:
                src = h5py.File(path, "r")
            except Exception as exc:
                raise UsageError(f"{path}: not a readable HDF5 file ({str(exc).splitlines()[0][:120]})") from None
        with src:
            # the readers' own format and version check: a file newer than
            # this product is refused, not rewritten in the old layout
            try:
                runs_group(src, path)
            except RecordingError as exc:
                raise UsageError(f"{path}: not a run file ({exc.problem})") from None
            # The copy is at most about as big as the original (no check with a
            # zero reserve, as for the writer).
            free = _free_bytes(path.parent) if _env_int(RESERVE_ENV, 1) > 0 else None
            need = os.stat(path).st_size + (256 << 10)
            if free is not None and free < need:
                raise UsageError(f"{path}: not enough free space to recover it ({free} bytes free, "
                                 f"about {need} needed for the copy); the original is unchanged")
            copier = _Copier()
            try:
                dst = h5py.File(tmp, "w")
            except OSError as exc:
                raise UsageError(f"{tmp}: cannot write the recovered copy "
                                 f"({describe_write_error(exc)})") from None
            # HDF5 reports some write failures only when a handle is freed (an
            # "exception ignored" traceback): catch those as failures too.
            ignored: list[BaseException] = []
            old_hook = sys.unraisablehook
            sys.unraisablehook = lambda u: ignored.extend([u.exc_value] if u.exc_value else [])
            try:
                notes = _recover_into(src, dst, mtime, copier)
                dst.close()
                if ignored:
                    raise ignored[0]
            except Exception as exc:
                reason = describe_write_error(exc)
                write_failed = (isinstance(exc, OSError) or "write failed" in str(exc)
                                or "No space" in str(exc))
                try:
                    dst.close()
                    closed = True
                except Exception:
                    closed = False
                if write_failed or not closed:
                    # A failed HDF5 write can leave the library unable to shut down
                    # (see rigctl.stream): keep every handle (the traceback holds
                    # them) and have rigctl leave with os._exit.
                    _lost.append((dst, exc, copier.keep))
                if write_failed:
                    raise UsageError(f"{path}: cannot write the recovered copy ({reason}); "
                                     "the original is unchanged") from None
                raise UsageError(f"{path}: cannot read it to recover it "
                                 f"({type(exc).__name__}: {reason})") from None
            finally:
                sys.unraisablehook = old_hook
        try:
            _verify(tmp, copier)
        except Exception as exc:
            raise UsageError(f"{path}: the recovered copy did not verify ({exc}); "
                             "the original is unchanged") from None
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            try:
                tmp.unlink()
            except OSError:
                pass
        lock.release()
    if not notes:
        return f"{path}: rewritten as a normal HDF5 file (every run had its end mark)"
    parts = [f"run {n}: {m} samples ({s:.2f} s) kept{frf}" for n, m, s, frf in notes]
    return (f"recovered {path}: " + "; ".join(parts) + f"; marked incomplete, last flush "
            f"{_iso(mtime)}")


def run(args) -> int:
    print(recover(args.file))
    return 0
