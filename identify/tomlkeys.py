"""The strict key check of the TOML input files (assembly files, update
model files): a misspelt key is an error naming it, never ignored."""

from __future__ import annotations

from collections.abc import Collection

from .structure.errors import ModelError


def strict_keys(src, where: str, table, allowed: Collection[str]) -> None:
    """``table`` must be a TOML table whose keys are all in ``allowed``;
    otherwise ModelError naming ``src``, the table and the first unknown key."""
    if not isinstance(table, dict):
        raise ModelError(src, f"{where} must be a table")
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        raise ModelError(src, f"{where}: unknown key {unknown[0]!r} (allowed: {', '.join(sorted(allowed))})")
