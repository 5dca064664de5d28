"""Substructure matrices from files: MatrixMarket (scipy.io) and NASTRAN
formatted OP4 with a BDF for grid coordinates and DOF numbering.

pyNastran (1.4.1, the current release) pins numpy < 2 and its BDF module
fails to import on numpy 2.4 (``np.in1d``), so it cannot be a dependency of
this product, which needs numpy ≥ 2. The two NASTRAN readers here are
therefore small and strict: formatted (ASCII) OP4, real matrices, dense or
sparse columns, as NASTRAN's ``OUTPUT4 ... FORMATTED`` and pyNastran's
``write_op4(..., is_binary=False)`` write them; and the bulk-data cards
that fix the numbering (GRID with its PS field, ASET/ASET1). The test files
are written by pyNastran's own writers (fixtures/make_nastran.py) and, where
pyNastran imports, the tests check this reader against its reader.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import scipy.io
import scipy.sparse as sp

from .errors import ModelError
from .model import Substructure, check_matrices

# ---------------------------------------------------------------- MatrixMarket


def read_mtx(path) -> sp.csr_matrix:
    path = Path(path)
    try:
        A = scipy.io.mmread(str(path))
    except FileNotFoundError:
        raise ModelError(path, "file not found") from None
    except (ValueError, OSError, IndexError) as e:
        raise ModelError(path, f"not a MatrixMarket file: {e}") from None
    return sp.csr_matrix(A, dtype=float)


def read_dof_map(path, n: int) -> np.ndarray:
    """Two integer columns per line: node id, component 1–6; one line per matrix row."""
    path = Path(path)
    try:
        a = np.loadtxt(path, dtype=np.int64, ndmin=2, comments="#")
    except FileNotFoundError:
        raise ModelError(path, "file not found") from None
    except ValueError as e:
        raise ModelError(path, f"expected two integer columns (node id, component): {e}") from None
    if a.shape != (n, 2):
        raise ModelError(path, f"DOF map has {a.shape[0]} rows of {a.shape[1]} columns; expected {n} rows "
                               "(one per matrix row) of 2 columns: node id, component")
    bad = (a[:, 1] < 1) | (a[:, 1] > 6)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ModelError(path, f"line {i + 1}: component {a[i, 1]} is not 1..6")
    _no_duplicates(path, a)
    return a


def _no_duplicates(source, dof_map):
    _, idx, cnt = np.unique(dof_map, axis=0, return_index=True, return_counts=True)
    if np.any(cnt > 1):
        i = int(idx[np.argmax(cnt > 1)])
        raise ModelError(source, f"DOF (node {dof_map[i, 0]}, component {dof_map[i, 1]}) appears more than once")


def read_nodes(path):
    """Node id, x, y, z per line."""
    path = Path(path)
    try:
        a = np.loadtxt(path, ndmin=2, comments="#")
    except FileNotFoundError:
        raise ModelError(path, "file not found") from None
    except ValueError as e:
        raise ModelError(path, f"expected columns id x y z: {e}") from None
    if a.shape[1] != 4:
        raise ModelError(path, f"expected 4 columns (id x y z), got {a.shape[1]}")
    return a[:, 0].astype(np.int64), a[:, 1:]


def load_mtx(name, mass, stiffness, dof_map=None, nodes=None, base=Path(".")) -> Substructure:
    K = read_mtx(base / stiffness)
    M = read_mtx(base / mass)
    K, M = check_matrices(name, K, M)
    dm = read_dof_map(base / dof_map, K.shape[0]) if dof_map else None
    ids, xyz = read_nodes(base / nodes) if nodes else (None, None)
    return Substructure(name, K, M, dm, ids, xyz, [], f"MatrixMarket {stiffness}, {mass}")


def write_mtx(sub: Substructure, prefix) -> list[Path]:
    """K, M as MatrixMarket plus the DOF map and node table, for other FE codes."""
    if sub.dof_map is None or sub.node_ids is None or sub.coords is None:
        raise ModelError(sub.name, "needs a DOF map and a node table to be written for other FE codes")
    prefix = Path(prefix)
    out = [prefix.with_name(prefix.name + s) for s in ("_K.mtx", "_M.mtx", "_dofs.txt", "_nodes.txt")]
    scipy.io.mmwrite(str(out[0]), sp.coo_matrix(sub.K), symmetry="symmetric", precision=17)
    scipy.io.mmwrite(str(out[1]), sp.coo_matrix(sub.M), symmetry="symmetric", precision=17)
    np.savetxt(out[2], sub.dof_map, fmt="%d", header="node_id component")
    np.savetxt(out[3], np.column_stack([sub.node_ids, sub.coords]), fmt=["%d", "%.17g", "%.17g", "%.17g"],
               header="node_id x y z")
    return out

# ---------------------------------------------------------------- OP4 (formatted)


_FMT = re.compile(r"(\d+)\s*[EeDd]\s*(\d+)")


def read_op4(path) -> dict:
    """name → sparse matrix, for every real matrix in a formatted OP4 file."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise ModelError(path, "file not found") from None
    try:
        lines = raw.decode("ascii").splitlines()
    except UnicodeDecodeError:
        raise ModelError(path, "binary OP4 is not read; write the matrices with OUTPUT4 ... FORMATTED "
                               "(or pyNastran write_op4(..., is_binary=False))") from None
    out, i = {}, 0
    while i < len(lines):
        if not lines[i].strip():
            i += 1
            continue
        name, A, i = _read_one(path, lines, i)
        out[name] = A
    if not out:
        raise ModelError(path, "no matrix in the OP4 file")
    return out


def _ints(path, line, lineno, n):
    try:
        v = [int(x) for x in line.split()[:n]]
    except ValueError:
        raise ModelError(path, f"line {lineno}: expected {n} integers, got {line.strip()!r}") from None
    if len(v) < n:
        raise ModelError(path, f"line {lineno}: expected {n} integers, got {line.strip()!r}")
    return v


def _read_one(path, lines, i):
    head = lines[i]
    try:
        ncol, nrow, form, typ = (int(head[k:k + 8]) for k in range(0, 32, 8))
    except ValueError:
        raise ModelError(path, f"line {i + 1}: not an OP4 matrix header: {head.strip()!r}") from None
    name = head[32:40].strip()
    fm = _FMT.search(head[40:])
    if not fm:
        raise ModelError(path, f"line {i + 1}: matrix {name}: no number format (e.g. 1P,3E23.16) in header")
    width = int(fm.group(2))     # e.g. 3E23.16: fields 23 wide (their count per line is not trusted)
    if typ not in (1, 2):
        raise ModelError(path, f"matrix {name}: type {typ} is complex; only real matrices (type 1, 2) are read")
    bigmat = nrow < 0
    nrow = abs(nrow)
    i += 1
    rows, cols, vals = [], [], []
    # Word counts are not trusted (writers disagree on them for double
    # precision and sparse strings): a record's values run until the next
    # all-integer line, which is the next column or string header.
    while True:
        if i >= len(lines):
            raise ModelError(path, f"matrix {name}: file ends before the closing column record")
        icol, irow, nw = _ints(path, lines[i], i + 1, 3)
        i += 1
        if icol > ncol:                           # closing record: ncol+1 with one dummy value
            _, i = _values(path, lines, i, width, name)
            break
        if irow != 0:                             # dense column from row irow
            v, i = _values(path, lines, i, width, name)
            rows.append(np.arange(irow - 1, irow - 1 + v.size)), cols.append(np.full(v.size, icol - 1))
            vals.append(v)
            continue
        while i < len(lines) and _is_int_line(lines[i]) and len(lines[i].split()) in (1, 2):
            words = _ints(path, lines[i], i + 1, 2 if bigmat else 1)
            r0 = words[1] if bigmat else words[0] % 65536
            v, i = _values(path, lines, i + 1, width, name)
            rows.append(np.arange(r0 - 1, r0 - 1 + v.size)), cols.append(np.full(v.size, icol - 1))
            vals.append(v)
    r = np.concatenate(rows) if rows else np.zeros(0, int)
    c = np.concatenate(cols) if cols else np.zeros(0, int)
    v = np.concatenate(vals) if vals else np.zeros(0)
    if r.size and (r.max() >= nrow or r.min() < 0):
        raise ModelError(path, f"matrix {name}: row {r.max() + 1} beyond its {nrow} rows")
    A = sp.coo_matrix((v, (r, c)), shape=(nrow, ncol)).tocsr()
    if form == 6:   # symmetric: NASTRAN writes the full matrix, pyNastran may write one triangle
        if sp.triu(A, 1).nnz == 0 or sp.tril(A, -1).nnz == 0:
            A = (A + A.T - sp.diags(A.diagonal())).tocsr()
    return name, A, i


def _is_int_line(line):
    return bool(line.strip()) and all(re.fullmatch(r"[+-]?\d+", w) for w in line.split())


def _is_header(line):
    return len(line) > 32 and all(re.fullmatch(r"\s*[+-]?\d+", line[k:k + 8]) for k in range(0, 32, 8))


def _values(path, lines, i, width, name):
    out = []
    while i < len(lines) and lines[i].strip() and not _is_int_line(lines[i]) and not _is_header(lines[i]):
        line = lines[i].rstrip()
        for k in range(0, len(line), width):
            field = line[k:k + width].strip()
            if field:
                try:
                    out.append(float(field.replace("D", "E").replace("d", "e")))
                except ValueError:
                    raise ModelError(path, f"line {i + 1}: {field!r} is not a number") from None
        i += 1
    return np.array(out), i

# ---------------------------------------------------------------- BDF numbering


def _fields(card_lines):
    """Fields of a card from small-field, large-field (*) or free-field (,) lines."""
    f = []
    for k, line in enumerate(card_lines):
        line = line.rstrip("\n")
        if "," in line:
            parts = [p.strip() for p in line.split(",")]
            f += parts[1:] if k else parts
            continue
        large = line[:8].rstrip().endswith("*")
        w = 16 if large else 8
        body = line[8:8 + (4 if large else 8) * w]
        head = [line[:8].strip()] if k == 0 else []
        f += head + [body[j:j + w].strip() for j in range(0, len(body), w)]
    return f


def _num(s):
    s = s.strip()
    if not s:
        return 0.0
    s = s.replace("D", "E").replace("d", "e")
    m = re.match(r"^([+-]?[\d.]+)([+-]\d+)$", s)       # NASTRAN shorthand 1.5-3
    return float(f"{m.group(1)}E{m.group(2)}") if m else float(s)


def read_bdf_numbering(path):
    """Grid ids, coordinates and the DOF map (node id, component) of the a-set.

    Rows are numbered as NASTRAN numbers the a-set of a model without
    resequencing: grid ids ascending, components ascending. With ASET/ASET1
    cards only those DOF are kept; otherwise every grid component except
    its permanent constraints (GRID field PS).
    """
    path = Path(path)
    try:
        text = path.read_text(errors="replace").splitlines()
    except FileNotFoundError:
        raise ModelError(path, "file not found") from None
    cards, cur = [], None
    for line in text:
        if not line.strip() or line.lstrip().startswith("$"):
            continue
        first = line[:8].strip()
        if first.upper().startswith(("BEGIN", "CEND", "ENDDATA")):
            continue
        if first.startswith(("+", "*")) or first == "" and cur is not None:
            cur.append(line)
        else:
            cur = [line]
            cards.append(cur)
    grids, aset = {}, []
    for card in cards:
        f = _fields(card)
        name = f[0].rstrip("*").upper()
        try:
            if name == "GRID":
                f += [""] * 9
                nid, cp = int(f[1]), int(f[2] or 0)
                if cp != 0:
                    raise ModelError(path, f"GRID {nid}: coordinate system CP={cp} is not supported (use 0)")
                grids[nid] = (np.array([_num(f[3]), _num(f[4]), _num(f[5])]), f[7].strip())
            elif name in ("ASET1", "ASET"):
                vals = [x for x in f[1:] if x]
                if name == "ASET1":
                    comp, ids = vals[0], vals[1:]
                    if len(ids) == 3 and ids[1].upper() == "THRU":
                        ids = list(range(int(ids[0]), int(ids[2]) + 1))
                    aset += [(int(g), int(c)) for g in ids for c in comp]
                else:
                    aset += [(int(vals[k]), int(c)) for k in range(0, len(vals) - 1, 2) for c in vals[k + 1]]
        except ModelError:
            raise
        except (ValueError, IndexError):
            raise ModelError(path, f"cannot read card {' '.join(f[:4])!r}") from None
    if not grids:
        raise ModelError(path, "no GRID card in the bulk data")
    ids = np.array(sorted(grids))
    xyz = np.array([grids[g][0] for g in ids])
    if aset:
        unknown = sorted({g for g, _ in aset if g not in grids})
        if unknown:
            raise ModelError(path, f"ASET names grid {unknown[0]}, which has no GRID card")
        dof_map = np.array(sorted(set(aset)), dtype=np.int64)
    else:
        dof_map = np.array([(g, c) for g in ids for c in range(1, 7) if str(c) not in grids[g][1]],
                           dtype=np.int64)
    return ids, xyz, dof_map


def load_op4(name, op4, bdf, stiffness_name=None, mass_name=None, base=Path(".")) -> Substructure:
    mats = read_op4(base / op4)

    def pick(given, candidates, what):
        if given:
            if given not in mats:
                raise ModelError(base / op4, f"no matrix {given!r} (has {', '.join(mats)})")
            return mats[given]
        for c in candidates:
            if c in mats:
                return mats[c]
        raise ModelError(base / op4, f"no {what} matrix among {', '.join(mats)}; name it with "
                                     f"op4_{what} = \"...\"")
    K = pick(stiffness_name, ("KAAX", "KAA", "KGG", "KLL", "KXX", "K"), "stiffness")
    M = pick(mass_name, ("MAAX", "MAA", "MGG", "MLL", "MXX", "M"), "mass")
    K, M = check_matrices(name, K, M)
    ids, xyz, dof_map = read_bdf_numbering(base / bdf)
    if dof_map.shape[0] != K.shape[0]:
        raise ModelError(base / bdf, f"the bulk data numbers {dof_map.shape[0]} DOF but the OP4 matrices "
                                     f"are {K.shape[0]}×{K.shape[0]}")
    return Substructure(name, K, M, dof_map, ids, xyz, [], f"OP4 {op4} with BDF {bdf}")
