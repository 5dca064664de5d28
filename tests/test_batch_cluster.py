"""identify batch against a real Dask cluster: a ``dask scheduler`` and two
``dask worker`` processes on 127.0.0.1, one of them killed mid-batch."""

import contextlib
import io
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from campaign_runs import BOOT, local_batch
from identify.cli import main

DASK = str(Path(sys.executable).with_name("dask"))
COMPARED = ("status", "reason", "row", "K1", "K1_stderr", "K1_ci95_lo",
            "K1_ci95_hi", "K2", "K3", "s1", "s2", "C1", "Fc", "P", "J", "J_stderr", "gap", "nrmse",
            "date", "meta.hinge_build", "options")


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _start(args, log):
    # A session of its own: the test can kill the worker and its nanny's
    # child together, by process group.
    return subprocess.Popen([DASK, *args], stdout=log, stderr=subprocess.STDOUT, start_new_session=True)


def _stop(proc, sig=signal.SIGTERM):
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            return
    try:
        proc.wait(timeout=20)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    from dask.distributed import Client
    logs = tmp_path_factory.mktemp("dask-logs")
    port = _free_port()
    addr = f"tcp://127.0.0.1:{port}"
    procs = [_start(["scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
                    open(logs / "scheduler.log", "w"))]
    for name in ("a", "b"):
        procs.append(_start(["worker", addr, "--nthreads", "1", "--nworkers", "1", "--no-dashboard",
                             "--host", "127.0.0.1", "--name", name], open(logs / f"worker-{name}.log", "w")))
    try:
        with Client(addr, timeout="60s") as c:
            c.wait_for_workers(2, timeout=120)
        yield {"address": addr, "scheduler": procs[0], "workers": procs[1:]}
    finally:
        for p in reversed(procs):
            _stop(p)


def _table(out):
    return pq.read_table(str(out / "campaign.parquet")).to_pydict()


N_SUB = 8


@pytest.fixture(scope="module")
def subset(tmp_path_factory):
    """The local campaign's first runs and its two damaged files, copied to
    a folder of their own: the cluster work is kept short, and compared with
    the same files' rows of the local batch."""
    camp = local_batch(tmp_path_factory)
    folder = tmp_path_factory.mktemp("subset")
    for p in camp["paths"][:N_SUB] + camp["bad"]:
        shutil.copy(p, folder / p.name)
    return {"folder": folder, "reference": _table(camp["out"])}


def _by_content(t):
    """Rows keyed by (file content, Table 1 row), the compared columns as repr:
    to the last digit, NaN (failure rows) equal to NaN."""
    n = len(t["sha256"])
    return {(t["sha256"][i], t["row"][i]): [repr(t[c][i]) for c in COMPARED] for i in range(n)}


def _same_rows(here, reference):
    mine = _by_content(here)
    ref = _by_content(reference)
    assert len(mine) == len(here["sha256"])
    for k, v in mine.items():
        assert v == ref[k], k


def test_upload_ships_the_files(cluster, subset, tmp_path):
    # The workers are given no path they could read: only the bytes, shipped.
    src = tmp_path / "only-here"
    src.mkdir()
    for p in sorted(subset["folder"].iterdir())[:2] + [subset["folder"] / "zz_truncated.h5"]:
        shutil.copy(p, src / p.name)
    out = tmp_path / "results"
    assert main(["batch", str(src), "--out", str(out), "--scheduler", cluster["address"],
                 "--bootstrap", BOOT, "--upload"]) == 0
    here = _table(out)
    _same_rows(here, subset["reference"])
    assert here["status"].count("failed") == 1 and here["row"].count("average") == 2


def test_killing_the_batch_keeps_every_finished_run(cluster, subset, tmp_path):
    out = tmp_path / "results"
    cmd = [str(Path(sys.executable).with_name("identify")), "batch", str(subset["folder"]),
           "--out", str(out), "--scheduler", cluster["address"], "--bootstrap", BOOT]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    t0 = time.monotonic()
    while len(list((out / "runs").glob("*.json"))) < 3 and time.monotonic() - t0 < 240:
        time.sleep(0.05)
    _stop(proc, signal.SIGKILL)
    done = sorted((out / "runs").glob("*.json"))
    assert 3 <= len(done) < N_SUB + 2
    ok = [p for p in done if json.loads(p.read_text())["status"] == "ok"]  # every one whole
    said = io.StringIO()
    with contextlib.redirect_stdout(said):
        assert main(cmd[1:] + ["--resume"]) == 0
    assert f"{len(ok)} skipped (already done); {N_SUB + 2 - len(ok)} ran" in said.getvalue(), said.getvalue()
    _same_rows(_table(out), subset["reference"])


# Last: it leaves the cluster with one worker.
def test_same_table_with_a_worker_killed_mid_batch(cluster, subset, tmp_path):
    out = tmp_path / "results"
    rc = {}
    t = threading.Thread(target=lambda: rc.update(rc=main(
        ["batch", str(subset["folder"]), "--out", str(out), "--scheduler", cluster["address"],
         "--bootstrap", BOOT, "--seed", "0"])))
    t0 = time.monotonic()
    t.start()
    # Kill worker b (nanny and worker process) once a few runs are done: it
    # is then in the middle of one, which the scheduler gives to worker a.
    while len(list((out / "runs").glob("*.json"))) < 4 and time.monotonic() - t0 < 240:
        time.sleep(0.05)
    victim = cluster["workers"][1]
    _stop(victim, signal.SIGKILL)
    t.join(timeout=600)
    assert not t.is_alive() and rc["rc"] == 0
    assert victim.returncode is not None
    here = _table(out)
    # Every run ends with a result or a reason, and the same ones as locally.
    assert here["row"].count("average") == N_SUB and here["status"].count("failed") == 2
    assert all(s == "ok" or reason for s, reason in zip(here["status"], here["reason"]))
    _same_rows(here, subset["reference"])
    workers = {w for w, s in zip(here["worker"], here["status"]) if s == "ok"}
    assert len(workers) >= 2  # both worked before one was killed
