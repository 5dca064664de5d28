"""The assembly file of ``identify synth`` (TOML), read strictly: a key the
format does not have is an error, so a typo never silently changes a model.

See README "Structural model: identify synth" for the format.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import tomllib

from ..tomlkeys import strict_keys
from .coupling import Assembly, Part, Spring
from .errors import ModelError
from .importers import load_mtx, load_op4
from .plate import PlateSpec, build_plate, nodes_on

TOP_KEYS = {"assembly", "substructure", "connection", "spring"}
ASSEMBLY_KEYS = {"free", "f_max_hz", "n_frequencies", "name"}
SUB_KEYS = {"mass", "stiffness", "dof_map", "nodes", "op4", "bdf", "op4_stiffness", "op4_mass", "plate",
            "interface", "interface_line", "interface_components", "fixed", "modes", "cutoff_hz"}
PLATE_KEYS = {"vertices", "thickness", "E", "nu", "rho", "divisions", "element", "size", "clamp",
              "first_node_id"}
CONN_KEYS = {"a", "b"}
SPRING_KEYS = {"a", "b", "k", "kind"}


def read_assembly(path) -> tuple[Assembly, dict]:
    path = Path(path)
    try:
        doc = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ModelError(path, "file not found") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise ModelError(path, f"not valid TOML: {e}") from None
    return parse_assembly(doc, path, path.parent)


def parse_assembly(doc: dict, src, base: Path) -> tuple[Assembly, dict]:
    """Assembly and its options (f_max_hz, n_frequencies) from a parsed TOML document."""
    src = str(src)
    strict_keys(src, "top level", doc, TOP_KEYS)
    opts = doc.get("assembly", {})
    strict_keys(src, "[assembly]", opts, ASSEMBLY_KEYS)
    free = opts.get("free", False)
    if not isinstance(free, bool):
        raise ModelError(src, f"[assembly] free must be true or false, got {free!r}")
    f_max = opts.get("f_max_hz")
    if f_max is not None and not (isinstance(f_max, (int, float)) and f_max > 0):
        raise ModelError(src, f"[assembly] f_max_hz must be > 0, got {f_max!r}")
    nfreq = opts.get("n_frequencies", 12)
    if isinstance(nfreq, bool) or not isinstance(nfreq, int) or nfreq < 1:
        raise ModelError(src, f"[assembly] n_frequencies must be a positive integer, got {nfreq!r}")
    subs = doc.get("substructure")
    if not subs:
        raise ModelError(src, "no [substructure.NAME] table")
    strict_keys(src, "[substructure]", subs, set(subs))
    parts = {name: _part(src, base, name, t, f_max) for name, t in subs.items()}
    conns = []
    for k, c in enumerate(doc.get("connection", [])):
        where = f"[[connection]] {k + 1}"
        strict_keys(src, where, c, CONN_KEYS)
        a, b = (_end(src, where, c, e, parts, single=True) for e in ("a", "b"))
        conns.append((a[0], b[0]))
    springs = []
    for k, s in enumerate(doc.get("spring", [])):
        where = f"[[spring]] {k + 1}"
        strict_keys(src, where, s, SPRING_KEYS)
        if "k" not in s:
            raise ModelError(src, f"{where}: no stiffness k")
        a, b = (_end(src, where, s, e, parts) for e in ("a", "b"))
        kk = s["k"]
        try:
            kk = np.asarray(kk, dtype=float)
        except (TypeError, ValueError):
            raise ModelError(src, f"{where}: k must be a number or a square table of numbers, got {s['k']!r}") from None
        kind = s.get("kind", "")
        if not isinstance(kind, str):
            raise ModelError(src, f"{where}: kind must be a string")
        springs.append(Spring(a, b, kk, kind))
    asm = Assembly(parts, conns, springs, free, src)
    return asm, {"f_max_hz": f_max, "n_frequencies": nfreq}


def _end(src, where, table, key, parts, single=False):
    v = table.get(key)
    if not isinstance(v, list) or len(v) < 2 or not isinstance(v[0], str):
        raise ModelError(src, f"{where}: {key} must be [\"SUBSTRUCTURE\", dof, ...], got {v!r}")
    name = v[0]
    if name not in parts:
        raise ModelError(src, f"{where}: {key} names substructure {name!r}, which is not defined "
                              f"(have {', '.join(parts)})")
    refs = v[1:]
    if single and len(refs) != 1:
        raise ModelError(src, f"{where}: {key} must name one DOF, got {len(refs)}")
    return [(name, r) for r in refs]


def _dof_list(src, where, v):
    if not isinstance(v, list):
        raise ModelError(src, f"{where} must be a list of row indices or [node_id, component] pairs")
    return v


def _part(src, base, name, t, f_max) -> Part:
    where = f"[substructure.{name}]"
    strict_keys(src, where, t, SUB_KEYS)
    kinds = [k for k in ("plate", "op4", "mass") if k in t]
    if len(kinds) != 1:
        raise ModelError(src, f"{where}: give one model: plate = {{...}}, op4 + bdf, or mass + stiffness")
    if "plate" in t:
        sub = _plate(src, name, t["plate"])
    elif "op4" in t:
        if "bdf" not in t:
            raise ModelError(src, f"{where}: op4 needs bdf = \"...\" for the grids and DOF numbering")
        sub = load_op4(name, t["op4"], t["bdf"], t.get("op4_stiffness"), t.get("op4_mass"), base)
    else:
        if "stiffness" not in t:
            raise ModelError(src, f"{where}: mass needs stiffness = \"...\"")
        sub = load_mtx(name, t["mass"], t["stiffness"], t.get("dof_map"), t.get("nodes"), base)
    if "fixed" in t:
        rows = [sub.resolve(r) for r in _dof_list(src, f"{where} fixed", t["fixed"])]
        if len(set(rows)) != len(rows):
            raise ModelError(src, f"{where} fixed: a DOF is listed twice")
        keep_map = sub.dof_map
        sub = sub.restrained(rows)
        if keep_map is None and "interface" in t:
            raise ModelError(src, f"{where}: with fixed rows, give the interface as [node, component] "
                                  "(row indices shift when rows are removed)")
    interface = list(_dof_list(src, f"{where} interface", t.get("interface", [])))
    if "interface_line" in t:
        if sub.coords is None:
            raise ModelError(src, f"{where}: interface_line needs node coordinates")
        comps = t.get("interface_components", [3, 4, 5])
        ids = nodes_on(sub.coords, sub.node_ids, t["interface_line"])
        if ids.size == 0:
            raise ModelError(src, f"{where}: interface_line {t['interface_line']!r} holds no node")
        interface += [[int(n), int(c)] for n in ids for c in comps]
    if not interface:
        raise ModelError(src, f"{where}: no interface DOF (interface = [...] or interface_line)")
    modes, cutoff = t.get("modes"), t.get("cutoff_hz")
    if modes is not None and cutoff is not None:
        raise ModelError(src, f"{where}: give modes or cutoff_hz, not both")
    if modes is None and cutoff is None:
        if f_max is None:
            raise ModelError(src, f"{where}: give modes = N or cutoff_hz = F (or [assembly] f_max_hz)")
        cutoff = 2.0 * f_max          # the paper's rule: cover the band of interest twice
    if modes is not None and (isinstance(modes, bool) or not isinstance(modes, int) or modes < 0):
        raise ModelError(src, f"{where}: modes must be a non-negative integer, got {modes!r}")
    if cutoff is not None and (isinstance(cutoff, bool) or not isinstance(cutoff, (int, float)) or cutoff <= 0):
        raise ModelError(src, f"{where}: cutoff_hz must be > 0, got {cutoff!r}")
    return Part(sub, interface, modes, None if cutoff is None else float(cutoff))


def _plate(src, name, p):
    where = f"[substructure.{name}] plate"
    strict_keys(src, where, p, PLATE_KEYS)
    missing = [k for k in ("vertices", "thickness", "E", "nu", "rho") if k not in p]
    if missing:
        raise ModelError(src, f"{where}: missing {missing[0]!r}")
    first = p.get("first_node_id", 1)
    spec = PlateSpec(p["vertices"], float(p["thickness"]), float(p["E"]), float(p["nu"]), float(p["rho"]),
                     tuple(p.get("divisions", (8, 8))), p.get("element", "quad"), p.get("size"),
                     p.get("clamp", []))
    return build_plate(spec, name, int(first))
