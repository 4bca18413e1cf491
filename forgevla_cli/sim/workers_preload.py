"""Imported by the simulation fork server (see :mod:`forgevla_cli.sim.workers`)."""

from forgevla_cli.sim.workers import preload

preload()
