"""Property: whatever the input file holds, ``identify fit/map/explain`` and
``rigctl info/export`` end with status 0 or 2, print exactly one line on
stderr for status 2, and leave no temporary or partial output.

Hypothesis mutates a tiny valid run file (attributes of any type, members
deleted, replaced by data of another type or shape, extra members, dangling
links, truncation, overwritten bytes) and a tiny CSV file (fields, lines,
metadata, header, encoding, truncation).  The commands run in-process
(``main(argv)``) so each example costs milliseconds.  ``map`` draws three
figures (about 2.5 s) on input the loader accepts, so on such input it runs
for the first few examples only; ``fit`` shares its loader and runs on all.
"""

from __future__ import annotations

import functools
import tempfile
from pathlib import Path

import h5py
import numpy as np
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from identify import cli as identify_cli
from identify.csvfile import write_csv
from rigctl import cli as rigctl_cli

from malformed import good_run, tiny_recording

SETTINGS = dict(deadline=None, derandomize=True, database=None, print_blob=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
MAP_ON_VALID = 4
_map_budget = {"valid": 0}


@functools.lru_cache(maxsize=None)
def base(kind):
    """The valid file every example starts from, as bytes or text (made once)."""
    with tempfile.TemporaryDirectory() as tmp:
        if kind == "h5":
            return good_run(Path(tmp) / "r.h5", n=800).read_bytes()
        write_csv(tiny_recording(n=600), Path(tmp) / "r.csv")
        return (Path(tmp) / "r.csv").read_text()


# ---------------------------------------------------------------- running the commands

def _call(main, argv, capsys):
    try:
        status = main([str(a) for a in argv])
    except SystemExit as exc:
        status = exc.code
    out, err = capsys.readouterr()
    return status, out, err


def _leftovers(folder: Path):
    return [p.name for p in folder.rglob("*") if ".part" in p.name or ".tmp" in p.name]


def check_all_commands(path: Path, work: Path, capsys, *, run_file: bool):
    outs = work / "out"
    outs.mkdir()
    cmds = [
        ("fit", identify_cli.main, ["fit", path, "--bootstrap", "0", "--json", outs / "fit.json"],
         [outs / "fit.json"]),
        ("explain", identify_cli.main, ["explain", path, "--json", outs / "ex.json"], [outs / "ex.json"]),
    ]
    if run_file:
        cmds += [
            ("info", rigctl_cli.main, ["info", path, "--json"], []),
            ("export", rigctl_cli.main, ["export", path, "--csv", outs / "x.csv", "--uff", outs / "x.uff"],
             [outs / "x.csv", outs / "x.uff"]),
        ]
    results = {}
    for name, main, argv, files in cmds:
        status, out, err = _call(main, argv, capsys)
        results[name] = status
        event(f"{name} status {status}")
        assert status in (0, 2), f"{name}: status {status}: {err}"
        assert "Traceback" not in err, f"{name}: {err}"
        if status == 2:
            assert len(err.strip().splitlines()) == 1, f"{name}: {err!r}"
            assert not any(f.exists() for f in files), f"{name}: output left after status 2"
        assert not _leftovers(work), f"{name}: {_leftovers(work)}"
    if results["fit"] == 2 or _map_budget["valid"] < MAP_ON_VALID:
        if results["fit"] == 0:
            _map_budget["valid"] += 1
        status, out, err = _call(identify_cli.main, ["map", path, "--out", outs / "map"], capsys)
        assert status in (0, 2), f"map: status {status}: {err}"
        if status == 2:
            assert len(err.strip().splitlines()) == 1, f"map: {err!r}"
        assert not _leftovers(work)
    return results


# ---------------------------------------------------------------- run-file mutations

MEMBERS = ["runs", "runs/run001", "runs/run001/channels", "runs/run001/channels/force",
           "runs/run001/channels/displacement", "runs/run001/channels/acceleration",
           "runs/run001/sample_counter", "runs/run001/segments", "runs/run001/events"]
ATTRS = {"": ["format", "format_version"],
         "runs/run001": ["sample_rate_hz", "n_samples", "complete", "arm_length_m", "plan",
                         "start_time", "operator"],
         "runs/run001/channels/force": ["quantity", "units", "sensitivity"]}

scalars = st.one_of(
    st.integers(min_value=-2 ** 63, max_value=2 ** 63 - 1),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 1e308, -1e308, 5e-324, 1e-300, 2000.0, 1.0, 0.1, -5.0]),
    st.booleans(),
    st.text(max_size=8),
    st.binary(max_size=8),
)
values = st.one_of(
    scalars,
    st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=0, max_size=4).map(np.array),
    st.lists(st.integers(-10, 10), min_size=1, max_size=4).map(lambda v: np.array(v, dtype=np.int16)),
)
data_shapes = st.sampled_from(["scalar", "2d", "compound", "text", "complex", "int16", "bool",
                               "empty", "short", "huge", "tiny", "nan", "uint8"])


def _replacement(kind, old):
    n = old.shape[0] if old.ndim else 10
    x = old[()].astype(np.float64) if old.dtype.kind in "iuf" and old.ndim == 1 else np.linspace(-1, 1, n)
    return {
        "scalar": lambda: np.float64(1.5),
        "2d": lambda: np.stack([x, x], axis=1),
        "compound": lambda: np.zeros(n, [("a", "<f8"), ("b", "<i4")]),
        "text": lambda: np.array([b"1.0"] * n),
        "complex": lambda: x + 1j,
        "int16": lambda: np.clip(np.round(x * 100), -30000, 30000).astype(np.int16),
        "bool": lambda: x > 0,
        "empty": lambda: x[:0],
        "short": lambda: x[: max(1, n // 3)],
        "huge": lambda: np.where(np.arange(n) == n // 2, 1e308, x),
        "tiny": lambda: x * 1e-300,
        "nan": lambda: np.where(np.arange(n) == 3, np.nan, x),
        "uint8": lambda: (np.arange(n) % 256).astype(np.uint8),
    }[kind]()


@st.composite
def h5_mutation(draw):
    op = draw(st.sampled_from(["attr", "del_attr", "delete", "replace", "extra", "link"]))
    if op in ("attr", "del_attr"):
        where = draw(st.sampled_from(sorted(ATTRS)))
        key = draw(st.sampled_from(ATTRS[where] + ["mystery"]))
        return (op, where, key, draw(values) if op == "attr" else None)
    if op in ("delete", "link"):
        return (op, draw(st.sampled_from(MEMBERS)), None, None)
    if op == "replace":
        return (op, draw(st.sampled_from(MEMBERS[3:])), draw(data_shapes), None)
    return (op, draw(st.sampled_from(["runs/run001/channels/spare", "runs/run001/channels/grp",
                                      "extra", "runs/run002", "runs/run001/junk"])),
            draw(st.booleans()), None)


def _set_attr(obj, key, value):
    if isinstance(value, bytes):
        value = np.void(value) if b"\x00" in value else value
    obj.attrs[key] = value


def apply_h5(f, m):
    op, where, arg, value = m
    if op == "attr":
        if where == "" or where in f:
            obj = f if where == "" else f[where]
            _set_attr(obj, arg, value)
    elif op == "del_attr":
        obj = f if where == "" else f.get(where)
        if obj is not None and arg in obj.attrs:
            del obj.attrs[arg]
    elif op == "delete":
        if where in f:
            del f[where]
    elif op == "link":
        parent, _, name = where.rpartition("/")
        if parent == "" or parent in f:
            p = f if parent == "" else f[parent]
            if name in p:
                del p[name]
            p[name] = h5py.SoftLink(f"/missing/{name}")
    elif op == "replace":
        old = f.get(where)
        if isinstance(old, h5py.Dataset):
            attrs = dict(old.attrs)
            new = _replacement(arg, old)
            del f[where]
            d = f.create_dataset(where, data=new)
            for k, v in attrs.items():
                d.attrs[k] = v
    elif op == "extra":
        parent = where.rpartition("/")[0]
        if parent and parent not in f:
            return
        if where in f:
            return
        if where.endswith("grp") or where.endswith("run002"):
            g = f.create_group(where)
            if arg:
                g.attrs["sample_rate_hz"] = 1.0
        else:
            d = f.create_dataset(where, data=np.arange(800.0))
            if arg:
                d.attrs["quantity"] = "voltage"
                d.attrs["units"] = "V"


byte_damage = st.one_of(
    st.none(),
    st.tuples(st.just("truncate"), st.floats(0.0, 1.0)),
    st.tuples(st.just("overwrite"), st.floats(0.0, 1.0), st.binary(min_size=1, max_size=64)),
)


@settings(max_examples=140, **SETTINGS)
@given(mutations=st.lists(h5_mutation(), min_size=0, max_size=3), damage=byte_damage)
def test_fuzz_run_file(capsys, mutations, damage):
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        path = work / "run.h5"
        path.write_bytes(base("h5"))
        try:
            with h5py.File(path, "r+") as f:
                for m in mutations:
                    apply_h5(f, m)
        except (ValueError, TypeError, KeyError, OSError, RuntimeError):
            pass  # h5py refused to write that mutation: the file holds the others
        if damage is not None:
            raw = bytearray(path.read_bytes())
            at = int(damage[1] * len(raw))
            if damage[0] == "truncate":
                raw = raw[:at]
            else:
                raw[at:at + len(damage[2])] = damage[2]
            path.write_bytes(bytes(raw))
        check_all_commands(path, work, capsys, run_file=True)


# ---------------------------------------------------------------- CSV mutations

TOKENS = ["", " ", "nan", "NaN", "inf", "-inf", "1e308", "-1e308", "1e-320", "abc", "1,2", "0x10",
          "1e20", "-1", "3.5", "1j", "+", "1e", "--1", "\t", "\"1\"", "1 2"]
META_KEYS = ["sample_rate_hz", "arm_length_m", "start_time_s", "complete", "unit", "", "time [s]"]
HEADER_FIELDS = ["time [s]", "time [ms]", "time", "force [N]", "force [MN]", "force", "moment [N*m]",
                 "displacement [m]", "displacement [mm]", "velocity [m/s]", "velocity [rad/s]",
                 "acceleration [g]", "acceleration [m/s^2]", "segment", "segment [s]", "pressure [Pa]",
                 "force [N", "[N]", ""]


@st.composite
def csv_mutation(draw):
    op = draw(st.sampled_from(["field", "field", "delete_line", "dup_line", "swap", "meta",
                               "header", "add_column", "drop_column", "blank"]))
    return (op, draw(st.integers(0, 10 ** 6)), draw(st.integers(0, 10 ** 6)),
            draw(st.sampled_from(TOKENS)), draw(st.sampled_from(META_KEYS)),
            draw(st.sampled_from(HEADER_FIELDS)), draw(scalars.map(str)))


def apply_csv(lines, m):
    op, i, j, token, key, hfield, value = m
    head = next((k for k, ln in enumerate(lines) if ln and not ln.startswith("#")), None)
    data = list(range(head + 1, len(lines))) if head is not None else []
    pick = data[i % len(data)] if data else None
    if op == "field" and pick is not None:
        fields = lines[pick].split(",")
        fields[j % len(fields)] = token
        lines[pick] = ",".join(fields)
    elif op == "delete_line" and lines:
        del lines[i % len(lines)]
    elif op == "dup_line" and lines:
        k = i % len(lines)
        lines.insert(k, lines[k])
    elif op == "swap" and len(data) > 1:
        a, b = data[i % len(data)], data[j % len(data)]
        lines[a], lines[b] = lines[b], lines[a]
    elif op == "meta":
        lines.insert(0, f"# {key}: {value}")
    elif op == "header" and head is not None:
        fields = lines[head].split(",")
        fields[j % len(fields)] = hfield
        lines[head] = ",".join(fields)
    elif op == "add_column" and head is not None:
        lines[head] += "," + hfield
        for k in data:
            lines[k] += "," + token
    elif op == "drop_column" and head is not None:
        c = j % len(lines[head].split(","))
        for k in [head] + data:
            fields = lines[k].split(",")
            if len(fields) > c:
                del fields[c]
            lines[k] = ",".join(fields)
    elif op == "blank" and lines:
        lines.insert(i % len(lines), "")


encodings = st.sampled_from(["plain", "crlf", "bom", "latin1-junk", "nul"])


@settings(max_examples=110, **SETTINGS)
@given(mutations=st.lists(csv_mutation(), min_size=0, max_size=4), encoding=encodings,
       cut=st.one_of(st.none(), st.floats(0.0, 1.0)))
def test_fuzz_csv(capsys, mutations, encoding, cut):
    lines = base("csv").splitlines()
    for m in mutations:
        apply_csv(lines, m)
    text = "\n".join(lines) + "\n"
    raw = text.replace("\n", "\r\n").encode() if encoding == "crlf" else text.encode()
    if encoding == "bom":
        raw = b"\xef\xbb\xbf" + raw
    elif encoding == "latin1-junk":
        raw = raw[:200] + b"\xe9\xff\xfe" + raw[200:]
    elif encoding == "nul":
        raw = raw[:300] + b"\x00" + raw[300:]
    if cut is not None:
        raw = raw[:int(cut * len(raw))]
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        path = work / "rec.csv"
        path.write_bytes(raw)
        check_all_commands(path, work, capsys, run_file=False)
