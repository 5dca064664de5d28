"""One run in, one result dict out: the function the Dask workers call.

``run_task`` never raises for a bad recording: the reason becomes the
result (status "failed"), so one damaged file cannot stop a campaign.  It
does raise for an OSError that is not the recording's fault (a network
file system dropping, a full scratch disk), so that Dask's ``retries`` can
try it again on another worker.  It writes nothing: figures are made in a
private scratch folder and returned as bytes, so the client writes every
output, atomically, whether or not the workers can see the results folder.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import socket
import tempfile
import time
import warnings
from pathlib import Path

from ..errors import RecordingError

ACTIONS = ("fit", "explain", "map")


def sha256_of(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


@contextlib.contextmanager
def one_blas_thread():
    """One BLAS/OpenMP thread in this worker: the workers are the parallelism,
    and a BLAS pool per worker on a shared core only adds contention.  The
    environment variables cover libraries loaded later (Dask's nanny also
    sets them before a worker starts); threadpoolctl, when installed, pins
    the pools already loaded."""
    for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(v, "1")
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        yield
        return
    with threadpool_limits(limits=1):
        yield


def _scalar(v):
    return v is None or isinstance(v, (str, int, float, bool))


def provenance(rec) -> dict:
    """What the file says about the run: run name, date, writer, plan keys
    (``specimen``, ``temperature_c``... at the top of the plan or in its
    ``metadata`` table), and the serials of the sensors and instruments."""
    md = rec.metadata or {}
    out = {}
    for k, v in md.items():
        if k in ("plan", "instruments", "sensors"):
            continue
        if _scalar(v):
            out[f"meta.{k}"] = v
    plan = md.get("plan")
    if isinstance(plan, dict):
        for k, v in plan.items():
            if _scalar(v):
                out[f"plan.{k}"] = v
        for k, v in (plan.get("metadata") or {}).items() if isinstance(plan.get("metadata"), dict) else ():
            if _scalar(v):
                out[f"meta.{k}"] = v
    for group in ("sensors", "instruments"):
        items = md.get(group)
        if isinstance(items, dict):
            for name, spec in items.items():
                if isinstance(spec, dict):
                    for key in ("serial", "serial_number", "model"):
                        if _scalar(spec.get(key)) and spec.get(key) is not None:
                            out[f"{group[:-1]}.{name}.{key}"] = spec[key]
    out["date"] = md.get("start_time")
    out["complete"] = bool(rec.complete)
    out["arm_length_m"] = rec.arm_length_m
    out["sample_rate_hz"] = rec.sample_rate_hz
    return out


def _files_of(folder: Path) -> dict:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file()}


def _fit(rec, options, scratch):
    from ..fit import fit_recording
    from ..load import incomplete_warning
    warn = incomplete_warning(rec)
    report = fit_recording(rec, n_boot=options["bootstrap"], seed=options["seed"],
                           warnings=[warn] if warn else ())
    d = report.as_json()
    d["complete"] = rec.complete
    if options.get("figures") and scratch is not None:
        from ..plots import fit_figures
        fit_figures(rec, report, scratch)
    return d


def _explain(rec, options, scratch):
    from ..explain import explain, model_from_file
    from ..explain.output import build
    from ..explain.response import response_nrmse
    from ..load import incomplete_warning
    from ..trends import frequency_trends
    baseline = options.get("baseline") or "hinge"
    if baseline not in ("hinge", "linear"):
        baseline = model_from_file(Path(baseline), fixed=options.get("fixed", False))
    result = explain(rec, baseline=baseline)
    response = {"response_nrmse_baseline": response_nrmse(rec, result.baseline),
                "response_nrmse_final": response_nrmse(rec, result.final)}
    d = build(result, response=None if None in response.values() else response)
    d["complete"] = rec.complete
    warn = incomplete_warning(rec)
    if warn:
        d.setdefault("warnings", []).append(warn)
    trend = frequency_trends(rec)
    if trend is not None:
        d["trends"] = [trend]
    if options.get("figures") and scratch is not None:
        from ..explain.report import write_report
        write_report(rec, result, d, scratch)
    return d


def _map(rec, options, scratch):
    from ..forcestate import write_map
    from ..load import incomplete_warning
    paths = write_map(rec, scratch)
    warn = incomplete_warning(rec)
    return {"files": [p.name for p in paths], "complete": rec.complete,
            "warnings": [warn] if warn else []}


def run_task(job: dict, data: bytes | None = None) -> dict:
    """Do ``job["do"]`` on one recording.

    ``job``: ``path`` (as the client named it), ``sha256``, ``do``,
    ``options`` (bootstrap, seed, baseline, figures and the input options);
    ``data``: the file's bytes when the client ships it (``--upload``),
    else the worker reads ``path`` itself.
    """
    t0, c0 = time.perf_counter(), time.process_time()
    out = {"path": job["path"], "sha256": job["sha256"], "do": job["do"], "options": job["options"],
           "worker": f"{socket.gethostname()}:{os.getpid()}"}
    opts = job["options"]
    with contextlib.ExitStack() as stack, one_blas_thread(), warnings.catch_warnings():
        # As in the CLI: numpy's RuntimeWarnings on odd data are not the message.
        warnings.simplefilter("ignore", RuntimeWarning)
        scratch = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="identify-batch-")))
        path = Path(job["path"])
        if data is not None:
            path = scratch / ("input" + path.suffix)
            path.write_bytes(data)
        figs = scratch / "figures"
        figs.mkdir()
        try:
            from ..load import load_recording
            rec = load_recording(path, channel_map=opts.get("channels"), run=opts.get("run"),
                                 sample_rate_hz=opts.get("sample_rate"),
                                 arm_length_m=opts.get("arm_length"))
            rec.source = job["path"]
            out["provenance"] = provenance(rec)
            action = {"fit": _fit, "explain": _explain, "map": _map}[job["do"]]
            out["result"] = action(rec, opts, figs)
            out["status"] = "ok"
        except RecordingError as e:
            problem = " ".join(str(e.problem).split())
            out.update(status="failed", reason=f"bad input: {problem}")
        except OSError as e:
            if isinstance(e, (FileNotFoundError, PermissionError, IsADirectoryError)):
                out.update(status="failed", reason=f"cannot read: {e.strerror or e}")
            else:
                raise  # maybe transient: Dask's retries run it again
        except Exception as e:  # a bug on this input: a row saying so, the campaign goes on
            out.update(status="failed", reason=f"internal error: {type(e).__name__}: "
                                               f"{' '.join(str(e).split())}")
        out["files"] = _files_of(figs) if out.get("status") == "ok" else {}
    out["elapsed_s"] = time.perf_counter() - t0
    # CPU of the whole worker process meanwhile (its Dask threads included):
    # with the wall time, tells a slow run from a busy machine.
    out["cpu_s"] = time.process_time() - c0
    return out


def failure(job: dict, reason: str) -> dict:
    """The result of a run that never came back (a worker died, ...)."""
    return {"path": job["path"], "sha256": job["sha256"], "do": job["do"], "options": job["options"],
            "status": "failed", "reason": reason, "files": {}, "elapsed_s": math.nan}


def options_key(do: str, options: dict) -> str:
    """Results are reused only for the same action and options."""
    text = json.dumps({"do": do, **options}, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:12]
