"""What the commands reading one recording share: the input options, the
loading, and the checks of output paths made before any work."""

from __future__ import annotations

from pathlib import Path

from ..errors import RecordingError


def add_input(p) -> None:
    p.add_argument("recording", help="a run file (.h5), CSV interchange file (.csv) or MATLAB file (.mat)")
    p.add_argument("--channels", metavar="MAP",
                   help="for .mat files: quantity=VAR[unit],... e.g. force=V1[N],displacement=V2[m]")
    p.add_argument("--sample-rate", type=float, metavar="HZ", help="sample rate when the file has no time base")
    p.add_argument("--arm-length", type=float, metavar="M",
                   help="arm from hinge axis to the tip sensors [m]; overrides the file's")
    p.add_argument("--run", help="run name inside a run file with several runs")


def load(args):
    from ..load import load_recording
    return load_recording(args.recording, channel_map=args.channels, run=args.run,
                          sample_rate_hz=args.sample_rate, arm_length_m=args.arm_length)


def check_outputs(*paths) -> None:
    """Refuse an unusable output path before the work, not after it."""
    for p in paths:
        if p:
            if Path(p).is_dir():
                raise RecordingError(p, "is a directory, expected a file name")
            check_folder(Path(p).parent, named=p)


def check_folder(path, named=None, *, what="the output") -> None:
    """An output folder must be a folder, or creatable: no file in the way."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise RecordingError(named or p, f"{p} is a file, not a folder" if named
                             else f"is a file, expected a folder for {what}")
    for parent in p.parents:
        if parent.exists():
            if not parent.is_dir():
                raise RecordingError(named or p, f"{parent} is a file, not a folder")
            break


def incomplete(rec):
    """The warning every reader gives for a run that did not finish, or None."""
    from ..load import incomplete_warning
    return incomplete_warning(rec)
