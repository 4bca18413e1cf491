"""Bridges to other federated-learning engines, built on the library functions the CLI uses."""
