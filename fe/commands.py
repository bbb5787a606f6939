"""Subcommands of the material and FE stage."""

COMMANDS: list = []
