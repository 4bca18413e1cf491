"""The Flower ``ClientApp``: one site's local round, the train step of ``forgevla local-round``.

Node config (``flower-supernode --node-config``): ``triplets`` (the site's annotated samples), ``global``
(the site's copy of a global checkpoint of this federation, a file or its folder: read for what the
messages do not carry), ``client`` (the site id in reports; default the host name), ``threads`` (torch
threads; default all cores).
"""

from __future__ import annotations

from pathlib import Path

import torch
from flwr.app import Context, Message, RecordDict
from flwr.clientapp import ClientApp

from forgevla_cli.federated.checkpoint import GlobalCheckpoint, load_checkpoint, resolve_global
from forgevla_cli.integrations.flower.records import checkpoint_from_content, reply_content, static_sha256
from forgevla_cli.integrations.flower.settings import NodeSettings
from forgevla_cli.jobs.local_round import local_round
from forgevla_cli.models.policy import policy_from_checkpoint
from forgevla_cli.training.policy import site_data

_LOCAL: dict[tuple[Path, int, int], tuple[GlobalCheckpoint, str]] = {}


def local_static(path: Path) -> tuple[GlobalCheckpoint, str]:
    """The site's checkpoint and its static fingerprint, computed once per file version and process."""
    path = resolve_global(path)
    st = path.stat()
    key = (path.resolve(), st.st_size, st.st_mtime_ns)
    if key not in _LOCAL:
        ckpt = load_checkpoint(path)
        _LOCAL.clear()
        _LOCAL[key] = (ckpt, static_sha256(ckpt))
    return _LOCAL[key]


def train_content(content: RecordDict, node: NodeSettings) -> RecordDict:
    """Train from the message's global model on the site's triplets; the reply holding the update."""
    torch.set_num_threads(node.threads)
    local, static = local_static(node.global_path)
    ckpt, base_sha256, options = checkpoint_from_content(content, local, static)
    model = policy_from_checkpoint(ckpt)
    data = site_data(ckpt, node.triplets, model)
    update, timing = local_round(ckpt, base_sha256, data, options, node.client, None, model)
    return reply_content(update, timing)


app = ClientApp()


@app.train()
def train(msg: Message, context: Context) -> Message:
    """Flower's entry point; a ForgevlaError becomes the error reply the server logs and drops."""
    node = NodeSettings.from_config(context.node_config)
    return Message(train_content(msg.content, node), reply_to=msg)
