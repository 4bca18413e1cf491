"""forgevla on Flower's deployment engine (the ``forgevla[flower]`` extra).

The ``ClientApp`` (:mod:`.client_app`) runs :func:`forgevla_cli.jobs.local_round.local_round`, the train
step of ``forgevla local-round``; the ``ServerApp`` (:mod:`.server_app`) runs a strategy
(:mod:`.strategy`) whose ``aggregate_train`` writes the replies as update files and calls
:func:`forgevla_cli.federated.aggregate.gather` and :func:`~forgevla_cli.federated.aggregate.aggregate`,
the steps of ``forgevla aggregate``. So there is one implementation of the method, and every global model
is a ``global-NNNN.pt`` checkpoint that ``forgevla evaluate`` reads.

Only this package imports ``flwr``; :mod:`.records`, :mod:`.settings` and :mod:`.appdir` import it
lazily or not at all, so the CLI loads without the extra.
"""

from __future__ import annotations

import os

from forgevla_cli.errors import UsageError

# Flower reports usage and checks for updates over the network unless told not to; these processes
# never should. Set before flwr is imported by anything below (a value the user set is kept).
FLWR_QUIET_ENV = {"FLWR_TELEMETRY_ENABLED": "0", "FLWR_DISABLE_UPDATE_CHECK": "1"}
for _key, _value in FLWR_QUIET_ENV.items():
    os.environ.setdefault(_key, _value)

FLWR_REQUIREMENT = "flwr==1.42.0"


def require_flower() -> None:
    """Raise a one-line :class:`UsageError` when the ``flower`` extra is not installed."""
    try:
        import flwr  # noqa: F401
    except ImportError as err:
        raise UsageError(f"Flower is not installed: pip install 'forgevla[flower]' ({FLWR_REQUIREMENT})") from err
