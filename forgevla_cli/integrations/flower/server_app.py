"""The Flower ``ServerApp``: ``num-server-rounds`` rounds of :class:`~.strategy.ForgevlaStrategy` from the
global checkpoint named in the run config; every round's global model is a ``global-NNNN.pt``."""

from __future__ import annotations

from logging import INFO

from flwr.app import ConfigRecord, Context
from flwr.serverapp import Grid, ServerApp
from flwr.supercore import log

from forgevla_cli.integrations.flower.settings import RunSettings
from forgevla_cli.integrations.flower.strategy import ForgevlaStrategy

app = ServerApp()


@app.main()
def main(grid: Grid, context: Context) -> None:
    """Run the federation; the checkpoints and update files are the results (see the log for paths)."""
    settings = RunSettings.from_config(context.run_config)
    strategy = ForgevlaStrategy(settings, run_id=context.run_id)
    strategy.start(
        grid,
        initial_arrays=strategy.global_arrays(),
        num_rounds=settings.rounds,
        timeout=settings.round_timeout,
        train_config=ConfigRecord(),
    )
    log(INFO, "forgevla: %d global checkpoint(s) written, the latest %s", len(strategy.written), strategy.path)
