"""The ``identify`` subcommands that read one recording: fit, map, explain.

The structural commands (synth, plate-example, update, verify) and the
campaign commands (batch, trend) live beside the packages they drive, in
the same shape; :data:`identify.cli.COMMANDS` lists them all.
"""
