"""Whole jobs behind the CLI commands: each a function the CLI calls once and renders."""
