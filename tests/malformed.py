"""Small run files and CSV files for the bad-input tests: one valid tiny run
and a table of ways to damage it, each with a word its error must contain."""

from __future__ import annotations

import math

import h5py
import numpy as np

from identify.hinge import paper_hinge, restoring_force
from identify.recording import Recording, Segment
from identify.runfile import SEGMENT_DTYPE, write_run

FS = 2000.0
ARM = 0.1


def tiny_recording(n=1200, f=20.0, amplitude=0.03, noise=0.01, seed=0) -> Recording:
    """A 20 Hz sine dwell of the paper hinge: 12 cycles, enough for fit and map."""
    t = np.arange(n) / FS
    x = amplitude * np.sin(2 * np.pi * f * t)
    p = paper_hinge()
    q = x / ARM
    qd = np.gradient(q, 1 / FS)
    qdd = np.gradient(qd, 1 / FS)
    moment = p.J * qdd + restoring_force(p, q, qd)
    rng = np.random.default_rng(seed)
    force = moment / ARM + noise * rng.standard_normal(n)
    acc = np.gradient(np.gradient(x, 1 / FS), 1 / FS)
    return Recording(source="tiny", sample_rate_hz=FS,
                     channels={"force": force, "displacement": x, "acceleration": acc},
                     segments=[Segment(0, "sine", 0, n - 1, frequency_hz=f, target_level=1.0,
                                       achieved_level=1.0, level_units="N")],
                     arm_length_m=ARM)


def good_run(path, **kw):
    path.unlink(missing_ok=True)
    write_run(path, tiny_recording(**kw))
    return path


def _edit(path, fn):
    with h5py.File(path, "r+") as f:
        fn(f, f["runs/run001"])


def _replace(g, name, data, copy_attrs=True, **kw):
    attrs = dict(g[name].attrs) if copy_attrs and name in g else {}
    del g[name]
    d = g.create_dataset(name, data=data, **kw)
    for k, v in attrs.items():
        d.attrs[k] = v


def _corrupt_chunk(path):
    with h5py.File(path, "r") as f:
        d = f["runs/run001/channels/force"]
        info = d.id.get_chunk_info(0)
    with open(path, "r+b") as fh:
        fh.seek(info.byte_offset + 4)
        fh.write(b"\xff" * max(8, info.size - 8))


def _truncate(path, size):
    with open(path, "r+b") as fh:
        fh.truncate(size)


def _set_attr(key, value, where="run"):
    def fn(f, g):
        (g if where == "run" else f).attrs[key] = value
    return fn


def _segments_without(field):
    def fn(f, g):
        old = g["segments"][()]
        dt = np.dtype([(n, SEGMENT_DTYPE[n]) for n in SEGMENT_DTYPE.names if n != field])
        new = np.zeros(old.shape, dt)
        for n in dt.names:
            new[n] = old[n]
        del g["segments"]
        g.create_dataset("segments", data=new, maxshape=(None,), chunks=(256,))
    return fn


def _segment_field(field, value):
    def fn(f, g):
        rows = g["segments"][()]
        rows[field][0] = value
        g["segments"][...] = rows
    return fn


def _float_segment_index(value):
    def fn(f, g):
        old = g["segments"][()]
        dt = np.dtype([(n, "<f8" if n == "index" else SEGMENT_DTYPE[n]) for n in SEGMENT_DTYPE.names])
        new = np.zeros(old.shape, dt)
        for n in dt.names:
            new[n] = old[n]
        new["index"][0] = value
        del g["segments"]
        g.create_dataset("segments", data=new, maxshape=(None,), chunks=(256,))
    return fn


def _runs_as_dataset(f, g):
    del f["runs"]
    f["runs"] = np.arange(3)


def _dangling(f, g):
    del g["channels/force"]
    g["channels"]["force"] = h5py.SoftLink("/nowhere/force")


def _scalar_channel(f, g):
    _replace(g["channels"], "force", 1.5)


def _2d_channel(f, g):
    x = g["channels/force"][()]
    _replace(g["channels"], "force", np.stack([x, x], axis=1))


def _compound_channel(f, g):
    x = g["channels/force"][()]
    c = np.zeros(x.shape, [("a", "<f8"), ("b", "<f8")])
    c["a"] = x
    _replace(g["channels"], "force", c)


def _complex_channel(f, g):
    x = g["channels/force"][()]
    _replace(g["channels"], "force", x + 1j * x)


def _string_channel(f, g):
    x = g["channels/force"][()]
    _replace(g["channels"], "force", np.array([b"%g" % v for v in x]))


def _scalar_counter(f, g):
    del g["sample_counter"]
    g["sample_counter"] = np.uint64(7)


def _channels_as_dataset(f, g):
    del g["channels"]
    g["channels"] = np.arange(4.0)


def _no_channels_member(f, g):
    del g["channels"]


#: name -> (how to damage a good run file, words the one-line error must hold)
RUN_CASES = {
    "rate as text": (_set_attr("sample_rate_hz", "fast"), ["sample_rate_hz"]),
    "rate as array": (_set_attr("sample_rate_hz", np.array([2000.0, 4000.0])), ["sample_rate_hz"]),
    "rate inf": (_set_attr("sample_rate_hz", math.inf), ["sample_rate_hz"]),
    "rate nan": (_set_attr("sample_rate_hz", math.nan), ["sample_rate_hz"]),
    "rate zero": (_set_attr("sample_rate_hz", 0.0), ["sample_rate_hz"]),
    "scalar channel": (_scalar_channel, ["force"]),
    "2-D channel": (_2d_channel, ["force"]),
    "compound channel": (_compound_channel, ["force"]),
    "complex channel": (_complex_channel, ["force", "complex"]),
    "text channel": (_string_channel, ["force"]),
    "scalar counter": (_scalar_counter, ["sample_counter"]),
    "channels as dataset": (_channels_as_dataset, ["channels"]),
    "no channels": (_no_channels_member, ["channels"]),
    "segments missing a field": (_segments_without("last_sample"), ["segments", "last_sample"]),
    "segment first negative": (_segment_field("first_sample", -5), ["segments", "first_sample"]),
    "segment index 1e20": (_float_segment_index(1e20), ["segments", "index"]),
    "segment index nan": (_float_segment_index(math.nan), ["segments", "index"]),
    "dangling soft link": (_dangling, ["force"]),
    "runs as dataset": (_runs_as_dataset, ["runs"]),
    "format_version as text": (_set_attr("format_version", "one", where="root"), ["format_version"]),
    "format_version as array": (_set_attr("format_version", np.array([1, 2]), where="root"),
                                ["format_version"]),
    "format_version float": (_set_attr("format_version", 1.5, where="root"), ["format_version"]),
    "n_samples negative": (_set_attr("n_samples", np.int64(-5)), ["n_samples"]),
    "n_samples as text": (_set_attr("n_samples", "many"), ["n_samples"]),
    "arm inf": (_set_attr("arm_length_m", math.inf), ["arm_length_m"]),
    "arm 1e308": (_set_attr("arm_length_m", 1e308), ["arm_length_m"]),
    "arm as text": (_set_attr("arm_length_m", "long"), ["arm_length_m"]),
    "complete as text": (_set_attr("complete", "yes"), ["complete"]),
}

#: Damage done to the bytes rather than through h5py.
BYTE_CASES = {
    "truncated to its signature": (lambda p: _truncate(p, 8), ["HDF5"]),
    "truncated to half": (lambda p: _truncate(p, p.stat().st_size // 2), []),
    "corrupt compressed chunk": (_corrupt_chunk, ["force"]),
}


def make_case(name, path):
    """Write the damaged file of case ``name`` at ``path``; returns the expected words."""
    good_run(path)
    if name in RUN_CASES:
        fn, words = RUN_CASES[name]
        _edit(path, fn)
    else:
        fn, words = BYTE_CASES[name]
        fn(path)
    return words


ALL_CASES = list(RUN_CASES) + list(BYTE_CASES)
