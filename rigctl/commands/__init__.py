"""The ``rigctl`` subcommands, one module each."""
