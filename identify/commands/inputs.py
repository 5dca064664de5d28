"""What the commands reading one recording share: the input options and
the loading (output paths are checked with identify.atomic)."""

from __future__ import annotations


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


def incomplete(rec):
    """The warning every reader gives for a run that did not finish, or None."""
    from ..load import incomplete_warning
    return incomplete_warning(rec)
