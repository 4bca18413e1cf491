"""forgevla: federated vision-language-action training from unannotated robot logs."""

__version__ = "0.1.0"
