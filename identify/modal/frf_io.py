"""Measured FRFs in: UFF dataset 58 (pyuff), the CSV table, and the run
file's impact results (docs/runfile.md, "FRF results"). Every FRF is turned
into a receptance [m/N] and its response and reference points are mapped to
model rows through the model's DOF map (node id, component).

Formats: README "Modal tests and model improvement", "Measured FRFs".
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..structure.errors import ModelError
from .rfm import MeasuredColumn, MeasuredSet

#: UFF 58 record 8 field 1 (ordinate data type) → quantity over force
UFF_ORDINATE = {8: "receptance", 11: "mobility", 12: "accelerance"}
UFF_FUNCTION_NAMES = {0: "general or unknown", 1: "time response", 2: "auto spectrum", 3: "cross spectrum",
                      4: "frequency response function", 5: "transmissibility", 6: "coherence",
                      7: "auto correlation", 8: "cross correlation", 9: "power spectral density"}
QUANTITIES = ("receptance", "mobility", "accelerance")
CSV_COLUMNS = ["frequency_hz", "response_node", "response_component", "reference_node",
               "reference_component", "quantity", "real", "imag"]


@dataclass
class FRF:
    """One measured FRF: response over force at (node, component) pairs."""
    source: str
    response: tuple            # (node id, component 1–6)
    reference: tuple
    freq_hz: np.ndarray
    H: np.ndarray              # receptance, complex
    quantity: str              # what the file held (before conversion)
    coherence: np.ndarray | None = None


def to_receptance(H, freq_hz, quantity, source="FRF"):
    """Receptance from receptance, mobility (iω H) or accelerance (−ω² H); NaN at 0 Hz."""
    w = 2 * np.pi * np.asarray(freq_hz, float)
    H = np.asarray(H, complex)
    with np.errstate(divide="ignore", invalid="ignore"):
        if quantity == "receptance":
            out = H.copy()
        elif quantity == "mobility":
            out = H / (1j * w)
        elif quantity == "accelerance":
            out = -H / (w * w)
        else:
            raise ModelError(source, f"FRF quantity {quantity!r} unknown; expected one of {', '.join(QUANTITIES)}")
    if quantity != "receptance":
        out[w == 0] = np.nan
    return out


def _dir(source, v, which):
    try:
        d = int(v)
    except (TypeError, ValueError):
        raise ModelError(source, f"{which} direction {v!r} is not an integer ±1..±6") from None
    if not 1 <= abs(d) <= 6:
        raise ModelError(source, f"{which} direction {d} is not ±1..±6 (X, Y, Z, RX, RY, RZ)")
    return abs(d), (1 if d > 0 else -1)


def read_uff(path) -> list[FRF]:
    """Every dataset 58 of a UFF file: FRFs (function type 4) only."""
    import pyuff
    path = Path(path)
    if not path.is_file():
        raise ModelError(path, "file not found")
    try:
        sets = pyuff.UFF(str(path)).read_sets()
    except Exception as e:          # pyuff raises bare Exceptions on malformed records
        raise ModelError(path, f"not a readable UFF file: {e}") from None
    if isinstance(sets, dict):
        sets = [sets]
    out = []
    for k, d in enumerate(sets):
        if d.get("type") != 58:
            continue
        where = f"{path.name} dataset 58 #{k + 1}"
        if "func_type" not in d or d["func_type"] is None:
            raise ModelError(path, f"{where}: no function type (record 6 field 1); expected 4 (FRF)")
        ft = int(d["func_type"])
        if ft != 4:
            raise ModelError(path, f"{where}: function type {ft} ({UFF_FUNCTION_NAMES.get(ft, 'unknown')}) "
                                   "is not 4 (frequency response function)")
        od = d.get("ordinate_spec_data_type")
        if od is None:
            raise ModelError(path, f"{where}: no ordinate data type (record 8 field 1); expected 8 displacement, "
                                   "11 velocity or 12 acceleration")
        if int(od) not in UFF_ORDINATE:
            raise ModelError(path, f"{where}: ordinate data type {od} is not 8 (displacement), 11 (velocity) "
                                   "or 12 (acceleration) over force")
        den = d.get("orddenom_spec_data_type", 13)
        if den not in (None, 0, 13):
            raise ModelError(path, f"{where}: ordinate denominator type {den} is not 13 (force)")
        x = np.asarray(d.get("x", []), float)
        data = np.asarray(d.get("data", []))
        if x.size == 0 or x.size != data.size:
            raise ModelError(path, f"{where}: {data.size} values on a frequency axis of {x.size} points")
        if not np.iscomplexobj(data):
            raise ModelError(path, f"{where}: real data; an FRF must be complex (ordinate type 5 or 6)")
        rc, rs = _dir(path, d.get("rsp_dir"), "response")
        fc, fs = _dir(path, d.get("ref_dir"), "reference")
        q = UFF_ORDINATE[int(od)]
        H = to_receptance(data * (rs * fs), x, q, path)
        out.append(FRF(str(path), (int(d["rsp_node"]), rc), (int(d["ref_node"]), fc), x, H, q))
    if not out:
        raise ModelError(path, "no dataset 58 (function at nodal DOF) in the file")
    return out


def read_csv(path) -> list[FRF]:
    """The CSV table: one line per frequency and response/reference pair."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ModelError(path, "file not found") from None
    except UnicodeDecodeError:
        raise ModelError(path, "not a text file") from None
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise ModelError(path, "empty file")
    rd = csv.reader(lines)
    header = [h.strip() for h in next(rd)]
    missing = [c for c in CSV_COLUMNS if c not in header]
    if missing:
        raise ModelError(path, f"header has no column {missing[0]!r} (expected {', '.join(CSV_COLUMNS)})")
    col = {c: header.index(c) for c in CSV_COLUMNS}
    groups: dict = {}
    for lineno, row in enumerate(rd, start=2):
        if len(row) != len(header):
            raise ModelError(path, f"data line {lineno}: {len(row)} fields, expected {len(header)}")
        try:
            f = float(row[col["frequency_hz"]])
            key = tuple(int(row[col[c]]) for c in ("response_node", "response_component", "reference_node",
                                                   "reference_component"))
            v = complex(float(row[col["real"]]), float(row[col["imag"]]))
        except ValueError:
            raise ModelError(path, f"data line {lineno}: expected numbers in frequency_hz, node, component, "
                                   f"real and imag, got {row!r}") from None
        q = row[col["quantity"]].strip()
        if q not in QUANTITIES:
            raise ModelError(path, f"data line {lineno}: quantity {q!r} is not one of {', '.join(QUANTITIES)}")
        for c in (key[1], key[3]):
            if not 1 <= c <= 6:
                raise ModelError(path, f"data line {lineno}: component {c} is not 1..6")
        g = groups.setdefault(key, {"q": q, "f": [], "H": []})
        if g["q"] != q:
            raise ModelError(path, f"data line {lineno}: quantity {q} where this pair was {g['q']}")
        g["f"].append(f)
        g["H"].append(v)
    if not groups:
        raise ModelError(path, "no data lines")
    out = []
    for (rn, rc, fn, fc), g in groups.items():
        fr = np.asarray(g["f"])
        order = np.argsort(fr, kind="stable")
        fr, H = fr[order], np.asarray(g["H"])[order]
        if np.any(np.diff(fr) <= 0):
            raise ModelError(path, f"response {rn}/{rc} reference {fn}/{fc}: frequency "
                                   f"{fr[np.argmax(np.diff(fr) <= 0)]:g} Hz given twice")
        out.append(FRF(str(path), (rn, rc), (fn, fc), fr, to_receptance(H, fr, g["q"], path), g["q"]))
    return out


def read_runfile(path, run=None) -> list[FRF]:
    """Impact results of a run file: /runs/<name>/frf/<point> (docs/runfile.md),
    the points measured so far (a run still being written, or left by a crash,
    is read as SWMR; its points not done are skipped)."""
    import h5py

    from .frf_points import FrfLayoutError, read_frf_points
    path = Path(path)
    try:
        h = h5py.File(path, "r", swmr=True)
    except FileNotFoundError:
        raise ModelError(path, "file not found") from None
    except OSError as e:
        raise ModelError(path, f"not an HDF5 file: {e}") from None
    out = []
    with h:
        runs = h.get("runs")
        names = [n for n in (runs or {}) if "frf" in runs[n]]
        if run is not None:
            names = [n for n in names if n == run]
        if not names:
            raise ModelError(path, "no run with impact results (/runs/<name>/frf)" +
                             (f" named {run!r}" if run else ""))
        if len(names) > 1:
            raise ModelError(path, f"runs {', '.join(names)} all hold FRFs; name one with --run")
        where = f"/runs/{names[0]}/frf"
        try:
            points = read_frf_points(runs[names[0]]["frf"], where)
        except FrfLayoutError as e:
            raise ModelError(path, str(e)) from None
        if not points:
            raise ModelError(path, f"{where}: no measured point (every point has done = 0: "
                                   "the run stopped before its first FRF)")
        for p in points:
            out.append(FRF(str(path), p.response, p.reference, p.frequency_hz,
                           to_receptance(p.H1, p.frequency_hz, p.quantity,
                                         f"{path}:{where}/{p.name}"), p.quantity, p.coherence))
    return out


def read_measured(path, run=None) -> list[FRF]:
    p = Path(path)
    ext = p.suffix.lower()
    if ext in (".uff", ".unv"):
        return read_uff(p)
    if ext == ".csv":
        return read_csv(p)
    if ext in (".h5", ".hdf5"):
        return read_runfile(p, run)
    raise ModelError(p, f"unknown measured-FRF file type {ext or '(none)'!r}; expected .uff/.unv, .csv or .h5")


def to_measured_set(frfs: list[FRF], sub) -> MeasuredSet:
    """Map every FRF onto model rows; one column per reference point, one shared frequency axis."""
    if not frfs:
        raise ModelError("measured", "no FRF given")
    f0, src0 = frfs[0].freq_hz, frfs[0].source
    by_ref: dict = {}
    seen = set()
    for fr in frfs:
        if fr.freq_hz.shape != f0.shape or not np.allclose(fr.freq_hz, f0, rtol=1e-9, atol=0):
            raise ModelError(fr.source, f"response {fr.response} reference {fr.reference}: frequency axis "
                                        f"({fr.freq_hz.size} points, {fr.freq_hz[0]:g}–{fr.freq_hz[-1]:g} Hz) "
                                        f"differs from that of {src0} ({f0.size} points, {f0[0]:g}–{f0[-1]:g} Hz)")
        r = _row(sub, fr, fr.response, "response")
        j = _row(sub, fr, fr.reference, "reference")
        if (r, j) in seen:
            raise ModelError(fr.source, f"response node {fr.response[0]} component {fr.response[1]} for "
                                        f"reference {fr.reference} is given twice")
        seen.add((r, j))
        by_ref.setdefault(j, []).append((r, fr))
    cols = []
    for j, lst in by_ref.items():
        rows = np.array([r for r, _ in lst])
        H = np.vstack([fr.H for _, fr in lst])
        cols.append(MeasuredColumn(j, rows, H, [f"{fr.response[0]}/{fr.response[1]}" for _, fr in lst]))
    return MeasuredSet(np.asarray(f0, float), cols, sorted({fr.source for fr in frfs}))


def _row(sub, fr, pt, which):
    try:
        return sub.dof_index(*pt)
    except ModelError:
        raise ModelError(fr.source, f"{which} point node {pt[0]} component {pt[1]} is not a DOF of model "
                                    f"{sub.name!r} (its DOF map has nodes {int(sub.dof_map[:, 0].min())}–"
                                    f"{int(sub.dof_map[:, 0].max())}, components "
                                    f"{', '.join(str(c) for c in np.unique(sub.dof_map[:, 1]))})") from None


def write_csv(path, frfs: list[FRF], quantity="receptance"):
    """The CSV table (for tests and for exchanging data)."""
    path = Path(path)
    lines = [",".join(CSV_COLUMNS)]
    for fr in frfs:
        w = 2 * np.pi * fr.freq_hz
        H = {"receptance": fr.H, "mobility": 1j * w * fr.H, "accelerance": -w * w * fr.H}[quantity]
        for f, h in zip(fr.freq_hz, H):
            lines.append(f"{float(f):.17g},{fr.response[0]},{fr.response[1]},{fr.reference[0]},"
                         f"{fr.reference[1]},{quantity},{float(h.real):.17g},{float(h.imag):.17g}")
    path.write_text("\n".join(lines) + "\n")


def write_uff(path, frfs: list[FRF], quantity="mobility"):
    """UFF 58 FRFs as Simcenter / m+p write them (ASCII, function type 4,
    ordinate velocity/displacement/acceleration over force)."""
    import pyuff
    od = {v: k for k, v in UFF_ORDINATE.items()}[quantity]
    sets = []
    for k, fr in enumerate(frfs):
        w = 2 * np.pi * fr.freq_hz
        H = {"receptance": fr.H, "mobility": 1j * w * fr.H, "accelerance": -w * w * fr.H}[quantity]
        d = pyuff.prepare_58(
            binary=0, id1=f"FRF {fr.response} / {fr.reference}", func_type=4, ver_num=0, load_case_id=0,
            rsp_ent_name="fin", rsp_node=int(fr.response[0]), rsp_dir=int(fr.response[1]),
            ref_ent_name="fin", ref_node=int(fr.reference[0]), ref_dir=int(fr.reference[1]),
            abscissa_spacing=1, abscissa_spec_data_type=18, abscissa_len_unit_exp=0, abscissa_force_unit_exp=0,
            abscissa_temp_unit_exp=0, abscissa_axis_units_lab="Hz",
            ordinate_spec_data_type=od, ordinate_len_unit_exp=1, ordinate_force_unit_exp=-1,
            ordinate_temp_unit_exp=0, ordinate_axis_units_lab={8: "m/N", 11: "m/s/N", 12: "m/s^2/N"}[od],
            orddenom_spec_data_type=13, orddenom_len_unit_exp=0, orddenom_force_unit_exp=1,
            orddenom_temp_unit_exp=0, orddenom_axis_units_lab="N", z_axis_spec_data_type=0,
            data=H, x=fr.freq_hz)
        d["func_id"] = k + 1
        sets.append(d)
    pyuff.UFF(str(path)).write_sets(sets, mode="overwrite")
