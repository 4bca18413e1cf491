"""The experiment's TOML file: data, partition, federation, methods, evaluation."""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from forgevla_cli.errors import UsageError
from forgevla_cli.federated.options import DEFAULTS as SERVER
from forgevla_cli.training.options import DEFAULTS as LOCAL
from forgevla_cli.validate import (
    COUNT,
    NON_NEGATIVE,
    NON_NEGATIVE_COUNT,
    POSITIVE,
    SEED,
    Bound,
    check_value,
    is_name,
)

BASE_METHODS = (
    "centralized", "fedavg", "fedprox", "forgevla", "cp-only", "ag-only", "fedavgm", "fedadam", "fedyogi"
)  # fmt: skip
SERVER_OPT_METHODS = ("fedavgm", "fedadam", "fedyogi")
"""FedAvg's local training with that server optimiser (the other methods use ``server_opt``)."""
SWEEPABLE = ("fedavg", "forgevla", "cp-only", "ag-only", *SERVER_OPT_METHODS)
"""Methods whose server learning rate ``[methods] server_lrs`` may sweep."""
CONTROLS = ("server-alone", "local-only", "fedavg-ratio")
"""The rows a site asks for before it joins: the server's seed step alone (no site data), each site
alone on its own data (the same local epochs), and FedAvg at a server learning rate equal to forgevla's
mean norm ratio in the same seed (does forgevla's gain come from its larger step?)."""
DATAFREE, COLD = "-datafree", "-datafree-cold"
"""``NAME-datafree``: a federated method without the server's seed step (the paper's data-free
aggregation), round 0 still warm-started; ``NAME-datafree-cold``: without the warm start either."""


def twin_base(name: str) -> str | None:
    """The federated method a data-free twin's name (``forgevla-datafree``, ``fedavg-datafree-cold``)
    names, or None."""
    for suffix in (COLD, DATAFREE):
        if name.endswith(suffix) and name[: -len(suffix)] in SWEEPABLE:
            return name[: -len(suffix)]
    return None


def known_method(name: str) -> bool:
    """A name ``[methods] run`` accepts: a base method, a control or a data-free twin."""
    return name in BASE_METHODS or name in CONTROLS or twin_base(name) is not None


@dataclass(frozen=True)
class Method:
    """One row of the grid: how sites train locally and how the server aggregates."""

    name: str
    alpha_cp: float  # contrastive planning loss weight (0: none)
    strategy: str  # "forgevla" (adaptive aggregation) or "fedavg"
    prox_mu: float = 0.0
    centralized: bool = False
    server_opt: str = "sgd"
    server_lr: float | None = None  # None: the config's server_lr
    base: str = ""  # the method a server-lr sweep row or a variant varies ("" : itself)
    lr_scale: float = 1.0  # the sites' learning rates times this (a variant's client step)
    server_epochs: int = 0  # epochs the server trains the aggregate on the public seed set each round
    control: str = ""  # "server-alone" or "local-only" (see CONTROLS); "" for a federated or central row
    warm_start: bool = True  # round 0 is the seed-set warm start (False: the untrained initial model)
    ratio_of: str = ""  # the server lr is this row's mean norm ratio in the same seed (fedavg-ratio)

    @property
    def cp(self) -> bool:
        return self.alpha_cp > 0

    @property
    def ag(self) -> bool:
        return self.strategy == "forgevla"


@dataclass(frozen=True)
class ExperimentConfig:
    suite: str
    seed: int = 0  # the first of ``seeds`` (in one seed's folder: its seed)
    seeds: tuple[int, ...] = ()  # the repetitions (empty: ``seed`` alone)
    vary: str = "all"  # what follows each seed: see VARY
    data_seed: int | None = None  # one seed's folder: the seed its data and round 0 come from (None: seed)
    tasks: tuple[int, ...] = ()  # a subset of the suite's tasks (default: all)
    # data: a pool of episodes per task from `forgevla simulate`, a fraction kept as the public seed set
    episodes_per_task: int = 20
    seed_fraction: float = 0.1
    held_out_per_task: int = 2
    # the robot state the datasets hold and the policy reads: a layout of the suite ("": its default;
    # libero-goal: "lerobot", LeRobot's 8-D state, or "proprio", 16-D joints and eef pose)
    state: str = ""
    # the clients' labels: the simulator's, or `forgevla annotate` with a classifier trained on the seed set
    labels: str = "simulator"
    min_confidence: float = 0.5  # annotate --min-confidence: episodes below it are rejected, as a site would
    classifier_epochs: int = 40  # train-classifier --epochs
    # partition: task-level non-i.i.d., s tasks per client
    clients: int = 10
    tasks_per_client: int = 3
    # federation: E rounds x P local epochs
    rounds: int = 10
    local_epochs: int = 3
    max_steps: int | None = None
    # levers against client drift: a warm start of round 0 on the seed set, the sites' optimiser state
    # carried between rounds, the learning-rate schedule within and across rounds
    pretrain_epochs: int = 0
    pretrain_lr: float = 1e-3
    carry_optimizer: bool = False
    server_epochs: int = 0  # every federated method's server step trains the aggregate on the seed set
    lr_schedule: str = LOCAL.schedule
    round_decay: float = LOCAL.round_decay
    # the last K rounds anneal both learning rates along one cosine to 0 (warmup-stable-decay): a run at a
    # constant rate ends on a checkpoint that swings with its last batches
    cooldown_rounds: int = 0
    # the defaults of `forgevla local-round` and `forgevla aggregate`
    batch_size: int = LOCAL.batch_size
    lr_encoder: float = LOCAL.lr_encoder
    lr_decoder: float = LOCAL.lr_decoder
    warmup_steps: int = LOCAL.warmup_steps
    alpha_cp: float = LOCAL.alpha_cp
    tau: float = LOCAL.tau
    alpha_ag: float = SERVER.alpha_ag
    eps_ag: float = SERVER.eps_ag
    server_opt: str = SERVER.server_opt
    server_lr: float | None = SERVER.server_lr
    server_momentum: float = SERVER.server_momentum
    # methods
    methods: tuple[str, ...] = BASE_METHODS
    fedprox_mu: tuple[float, ...] = (0.01, 0.1)
    server_lrs: dict[str, tuple[float, ...]] = field(default_factory=dict)  # method -> server lrs to sweep
    variants: dict[str, dict[str, Any]] = field(default_factory=dict)  # name -> {base, overrides}
    # evaluation
    rollouts: bool = True
    eval_episodes_per_task: int = 5
    ks: tuple[int, ...] = (1, 3, 5)
    diagnose: bool = True
    tsne: bool = True
    tsne_points: int = 1500
    workers: int = 2
    # the rollouts' starting conditions: each seed its own (per-seed), or the same for every seed (shared:
    # what grids before the per-seed choice did; their folders keep it)
    rollout_seeds: str = "per-seed"
    # LIBERO: the init states each task's rollouts start from, one per episode (empty: 0, 1, ..., as
    # LeRobot's evaluation; a tuning grid names the validation states, e.g. 40-49, disjoint from 0-9)
    init_states: tuple[int, ...] = ()
    policy: dict[str, Any] = field(default_factory=dict)

    def rollout_seed(self) -> int:
        """The seed of this seed's rollouts (`forgevla evaluate --seed`)."""
        return self.seed if self.rollout_seeds == "per-seed" else 0

    @property
    def seed_list(self) -> tuple[int, ...]:
        """The seeds to run, in order (``seed = N`` alone is ``seeds = [N]``)."""
        return self.seeds or (self.seed,)

    def round_schedule(self, r: int) -> dict[str, Any]:
        """Global round ``r``'s (0-based) learning-rate schedule: the config's, or in the cooldown's
        rounds its part of the one cosine they share."""
        j = r - (self.rounds - self.cooldown_rounds)
        if self.cooldown_rounds == 0 or j < 0:
            return {"schedule": self.lr_schedule}
        k = self.cooldown_rounds
        return {"schedule": "cosine", "cosine_start": j / k, "cosine_end": (j + 1) / k}

    def for_seed(self, seed: int) -> ExperimentConfig:
        """The config of one seed's run folder: its training seed and, under ``vary = "training"``, the
        first seed's data and round-0 model."""
        first = self.seed_list[0]
        data = first if self.vary == "training" and seed != first else None
        return replace(self, seed=seed, seeds=(), data_seed=data)

    def grid(self) -> list[Method]:
        """The methods to run, FedProx once per mu, then each server-lr sweep row (``NAME-lrX``); a row
        whose server lr is another's measured ratio (fedavg-ratio) runs last."""
        out = self._methods(tuple(n for n in self.methods if n != "fedavg-ratio"))
        for name, lrs in self.server_lrs.items():
            (method,) = self._methods((name,))
            out += [replace(method, name=f"{name}-lr{lr:g}", server_lr=float(lr), base=name) for lr in lrs]
        for name, spec in self.variants.items():
            (method,) = self._methods((spec["base"],))
            overrides = {k: v for k, v in spec.items() if k != "base"}
            out.append(replace(method, name=name, base=spec["base"], **overrides))
        if "fedavg-ratio" in self.methods:
            (method,) = self._methods(("fedavg",))
            out.append(replace(method, name="fedavg-ratio", base="fedavg", ratio_of="forgevla"))
        return out

    def _methods(self, names: tuple[str, ...]) -> list[Method]:
        out: list[Method] = []

        def fed(name: str, alpha_cp: float, strategy: str, prox_mu: float = 0.0, opt: str = "") -> Method:
            return Method(name, alpha_cp, strategy, prox_mu, False, opt or self.server_opt, None, "", 1.0,
                          self.server_epochs)  # fmt: skip

        for name in names:
            if name == "centralized":
                out.append(Method(name, 0.0, "fedavg", centralized=True))
            elif name == "fedavg":
                out.append(fed(name, 0.0, "fedavg"))
            elif name == "fedprox":
                out += [fed(f"fedprox-{mu:g}", 0.0, "fedavg", prox_mu=mu) for mu in self.fedprox_mu]
            elif name == "forgevla":
                out.append(fed(name, self.alpha_cp, "forgevla"))
            elif name == "cp-only":
                out.append(fed(name, self.alpha_cp, "fedavg"))
            elif name == "ag-only":
                out.append(fed(name, 0.0, "forgevla"))
            elif name in SERVER_OPT_METHODS:
                out.append(fed(name, 0.0, "fedavg", opt=name))
            elif name == "server-alone":
                out.append(Method(name, 0.0, "fedavg", server_epochs=self.server_epochs, control=name))
            elif name == "local-only":  # each site's one-update "federation": its own model, server lr 1
                out.append(Method(name, 0.0, "fedavg", server_opt="sgd", server_lr=1.0, control=name))
            elif (base := twin_base(name)) is not None:
                (method,) = self._methods((base,))
                out.append(replace(method, name=name, base=base, server_epochs=0, warm_start=not name.endswith(COLD)))
        return out


ROLLOUT_SEEDS = ("per-seed", "shared")
"""Each seed's rollouts from its own starting conditions, or every seed's from the same ones."""
LEGACY = {"rollout_seeds": "shared", "state": "proprio"}
"""What a run folder written before a key existed did (its config.json lacks the key)."""

LABELS = ("simulator", "classifier")
"""Where the clients' instructions come from: the simulator's ground truth, or ``forgevla annotate``
with a classifier trained on the grid's seed set (the paper's pipeline, errors included)."""


VARY = {
    "all": "the data, the round-0 model and the training follow each seed",
    "training": "the data and the round-0 model come from the first seed; each seed sets only the seeds "
    "of the local training (batch order and its other random draws)",
}
"""``vary`` = what a repetition changes: everything (the spread a reader can expect from a new draw of the
data), or the training alone (the spread of the federated training on one data set, cheaper: the data
is simulated once)."""

# TOML table -> the fields it may set
TABLES = {
    "": ("suite", "seed", "seeds", "vary", "tasks"),
    "data": (
        "episodes_per_task",
        "seed_fraction",
        "held_out_per_task",
        "state",
        "labels",
        "min_confidence",
        "classifier_epochs",
    ),
    "partition": ("clients", "tasks_per_client"),
    "federation": (
        "rounds",
        "local_epochs",
        "max_steps",
        "pretrain_epochs",
        "pretrain_lr",
        "carry_optimizer",
        "server_epochs",
        "lr_schedule",
        "round_decay",
        "cooldown_rounds",
        "batch_size",
        "lr_encoder",
        "lr_decoder",
        "warmup_steps",
        "alpha_cp",
        "tau",
        "alpha_ag",
        "eps_ag",
        "server_opt",
        "server_lr",
        "server_momentum",
    ),
    "methods": ("methods", "fedprox_mu", "server_lrs", "variants"),
    "evaluate": (
        "rollouts",
        "eval_episodes_per_task",
        "ks",
        "diagnose",
        "tsne",
        "tsne_points",
        "workers",
        "rollout_seeds",
        "init_states",
    ),
    "policy": (),
}
RENAMES = {("methods", "run"): "methods", ("evaluate", "episodes_per_task"): "eval_episodes_per_task"}


def _policy(value: dict[str, Any], path: Path) -> dict[str, Any]:
    """The [policy] table, checked here so that a bad key names the config before any data is made."""
    from forgevla_cli.models.policy import check_cameras, check_policy_overrides

    try:
        check_policy_overrides({k: v for k, v in value.items() if k != "cameras"}, {"kind": "compact"})
        if "cameras" in value:
            if not isinstance(value["cameras"], list):
                raise UsageError(f"policy cameras = {value['cameras']!r}: expected a list of camera names")
            check_cameras(value["cameras"])
    except UsageError as err:
        raise UsageError(f"{path}: {err}") from err
    return value


def load_experiment(path: Path) -> ExperimentConfig:
    """Parse and check CONFIG.toml; unknown keys and impossible grids are one clear error."""
    try:
        raw = path.read_bytes()
    except OSError as err:
        raise UsageError(f"{path}: cannot read: {err.strerror or err}") from err
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as err:
        raise UsageError(f"{path}: not UTF-8 text (byte {err.start}); TOML files are UTF-8") from err
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise UsageError(f"{path}: not valid TOML: {err}") from err
    values: dict[str, Any] = {}
    for key, value in data.items():
        if isinstance(value, dict):
            if key not in TABLES:
                raise UsageError(f"{path}: unknown table [{key}] (known: {', '.join(t for t in TABLES if t)})")
            if key == "policy":
                values["policy"] = _policy(dict(value), path)
                continue
            for k, v in value.items():
                name = RENAMES.get((key, k)) or str(k)
                if name not in TABLES[key] and (key, k) not in RENAMES:
                    raise UsageError(f"{path}: unknown key {k!r} in [{key}]")
                if name == "server_lrs":
                    values[name] = _server_lrs(v, path)
                    continue
                if name == "variants":
                    values[name] = _variants(v, path)
                    continue
                values[name] = tuple(v) if isinstance(v, list) else v
        elif key in TABLES[""]:
            values[key] = tuple(value) if isinstance(value, list) else value
        else:
            raise UsageError(f"{path}: unknown key {key!r}")
    if "suite" not in values:
        raise UsageError(f'{path}: needs suite = "NAME" (see `forgevla suites`)')
    _check_types(values, path)
    _check_seeds(values, path)
    _check_lists(values, path)
    cfg = ExperimentConfig(**values)
    check(cfg, path)
    return cfg


def config_from_dict(values: dict[str, Any]) -> ExperimentConfig:
    """An ExperimentConfig back from its results.json form (lists as tuples; keys an older forgevla did
    not write take their defaults, keys this one does not know are dropped), for reports."""
    known = {f.name for f in fields(ExperimentConfig)}
    out: dict[str, Any] = {k: v for k, v in LEGACY.items() if k not in values}
    for key, value in values.items():
        if key not in known:
            continue
        if key == "server_lrs":
            out[key] = {k: tuple(v) for k, v in value.items()}
        elif key == "variants":
            out[key] = {k: dict(v) for k, v in value.items()}
        else:
            out[key] = tuple(value) if isinstance(value, list) else value
    return ExperimentConfig(**out)


def _server_lrs(value: Any, path: Path) -> dict[str, tuple[float, ...]]:
    """``server_lrs = {fedavg = [2, 3], ...}``: known methods, each a list of finite numbers > 0."""
    if not isinstance(value, dict):
        raise UsageError(f"{path}: server_lrs should be a table, e.g. {{ fedavg = [2, 3, 5] }}")
    out: dict[str, tuple[float, ...]] = {}
    for name, lrs in value.items():
        if name not in SWEEPABLE:
            raise UsageError(f"{path}: server_lrs.{name}: not a method with a server lr ({', '.join(SWEEPABLE)})")
        ok = isinstance(lrs, list) and lrs and all(_fits(v, float) and 0 < v < math.inf for v in lrs)
        if not ok or len(set(lrs)) != len(lrs):
            raise UsageError(f"{path}: server_lrs.{name} = {lrs!r} should be a list of distinct finite numbers > 0")
        out[name] = tuple(float(v) for v in lrs)
    return out


VARIANT_KEYS: dict[str, tuple[type, Bound]] = {
    "server_opt": (str, Bound()),
    "server_lr": (float, POSITIVE),
    "lr_scale": (float, POSITIVE),
    "server_epochs": (int, NON_NEGATIVE_COUNT),
    "prox_mu": (float, NON_NEGATIVE),
}
"""What a variant row may change of its base method."""


def _variants(value: Any, path: Path) -> dict[str, dict[str, Any]]:
    """``variants = { NAME = { base = "fedavg", lr_scale = 0.5, server_lr = 2 }, ... }``: named rows, each
    a base method with some of :data:`VARIANT_KEYS` changed; the name is checked like a client id (it
    becomes a folder)."""
    from forgevla_cli.federated.options import SERVER_OPTIMIZERS

    if not isinstance(value, dict):
        example = '{ fedavg-slow = { base = "fedavg", lr_scale = 0.5 } }'
        raise UsageError(f"{path}: variants should be a table, e.g. {example}")
    out: dict[str, dict[str, Any]] = {}
    for name, spec in value.items():
        where = f"{path}: variants.{name}"
        if not is_name(name) or known_method(name) or name.startswith("fedprox-"):
            raise UsageError(f"{where}: a variant's name should be a new name of letters, digits, '.', '_' or '-'")
        if not isinstance(spec, dict) or spec.get("base") not in SWEEPABLE:
            raise UsageError(f"{where}: needs base = one of {', '.join(SWEEPABLE)} (FedProx: fedavg with prox_mu)")
        row: dict[str, Any] = {"base": spec["base"]}
        for key, v in spec.items():
            if key == "base":
                continue
            if key not in VARIANT_KEYS:
                raise UsageError(f"{where}: unknown key {key!r} (known: base, {', '.join(VARIANT_KEYS)})")
            kind, bound = VARIANT_KEYS[key]
            if not _fits(v, kind):
                raise UsageError(f"{where}.{key} = {v!r} should be {KIND_NAMES[kind]}")
            if key == "server_opt" and v not in SERVER_OPTIMIZERS:
                raise UsageError(f"{where}.server_opt = {v!r}: known: {', '.join(SERVER_OPTIMIZERS)}")
            if kind is not str:
                check_value(v, bound, f"{where}.{key}")
            row[key] = float(v) if kind is float else v
        out[name] = row
    return out


def _check_seeds(values: dict[str, Any], path: Path) -> None:
    """``seeds``: distinct integers >= 0, not beside ``seed``; ``seed`` becomes the first of them."""
    if "seeds" in values:
        seeds = values["seeds"]
        if "seed" in values:
            raise UsageError(f"{path}: give seed = N or seeds = [...], not both")
        if not seeds or len(set(seeds)) != len(seeds) or not all(SEED.holds(s) for s in seeds):
            raise UsageError(f"{path}: seeds = {list(seeds)!r} should be a list of distinct integers >= 0 and < 2**64")
        values["seed"] = seeds[0]
    elif not SEED.holds(values.get("seed", 0)):
        raise UsageError(f"{path}: seed = {values['seed']} should be an integer >= 0 and < 2**64")
    if values.get("vary", "all") not in VARY:
        raise UsageError(f"{path}: vary = {values['vary']!r} should be one of {', '.join(map(repr, VARY))}")


def _check_lists(values: dict[str, Any], path: Path) -> None:
    """The list keys' items in range and distinct: a bad mu or K is refused here, naming the file and the
    key, not minutes later by a step that names a flag the user never gave."""
    from forgevla_cli.training.options import BOUNDS as LOCAL_BOUNDS

    where = {"tasks": "", "methods": "[methods] run", "fedprox_mu": "[methods] fedprox_mu", "ks": "[evaluate] ks"}
    for name, label in where.items():
        items = values.get(name)
        if items is not None and len(set(items)) != len(items):
            raise UsageError(f"{path}: {label or name} = {list(items)!r}: an item is given twice")
    mus = values.get("fedprox_mu", ExperimentConfig.fedprox_mu)
    bad = [mu for mu in mus if not LOCAL_BOUNDS["prox_mu"].holds(mu)]
    if bad:
        raise UsageError(
            f"{path}: [methods] fedprox_mu = {list(mus)!r}: each must be {LOCAL_BOUNDS['prox_mu'].describe()}, "
            f"not {bad[0]!r}"
        )
    if "fedprox" in values.get("methods", BASE_METHODS) and not mus:
        raise UsageError(f"{path}: [methods] fedprox_mu = []: the fedprox method needs at least one mu")
    ks = values.get("ks", ExperimentConfig.ks)
    n = values.get("eval_episodes_per_task", ExperimentConfig.eval_episodes_per_task)
    bad = [k for k in ks if k < 1 or ("ks" in values and values.get("rollouts", True) and k > n)]
    if bad or not ks:
        raise UsageError(
            f"{path}: [evaluate] ks = {list(ks)!r}: each K must be an integer in 1..{n} (Pass@K needs K of the "
            f"episodes_per_task = {n} rollouts)"
        )
    for name, bound in RANGES.items():
        if name in values:
            check_value(values[name], bound, f"{path}: {name}")


RANGES = {"episodes_per_task": COUNT, "held_out_per_task": COUNT, "tsne_points": COUNT}
"""The counts of the data and the diagnostics that no other check bounds."""

ITEM_TYPES = {"tasks": int, "seeds": int, "methods": str, "fedprox_mu": float, "ks": int, "init_states": int}
KIND_NAMES = {int: "an integer", float: "a finite number", str: "a string", bool: "true or false"}


def _fits(value: Any, kind: type) -> bool:
    if kind is float:  # finite: NaN and infinity compare False with every bound
        return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
    if kind is int:
        return isinstance(value, int) and not isinstance(value, bool)
    return isinstance(value, kind)


def _check_types(values: dict[str, Any], path: Path) -> None:
    """Each value of the kind its field's default has (a list of the right items for the list fields)."""
    defaults = {f.name: f.default for f in fields(ExperimentConfig)}
    for name, value in values.items():
        if name in ("policy", "server_lrs", "variants"):
            continue
        if name in ITEM_TYPES:
            kind = ITEM_TYPES[name]
            ok = isinstance(value, tuple) and all(_fits(v, kind) for v in value)
            wanted = f"a list, each {KIND_NAMES[kind]}"
        else:
            kind = {"max_steps": int, "suite": str, "server_lr": float}.get(name) or type(defaults[name])
            ok = _fits(value, kind)
            wanted = KIND_NAMES.get(kind, kind.__name__)
        if not ok:
            raise UsageError(f"{path}: {name} = {value!r} should be {wanted}")


def check(cfg: ExperimentConfig, path: Path) -> None:
    from forgevla_cli.sim.suites import get_suite

    try:
        suite = get_suite(cfg.suite)
        for t in cfg.tasks:
            suite.task(t)
    except Exception as err:
        raise UsageError(f"{path}: {err}") from err
    logged = (suite.camera, *suite.extra_cameras)
    for cam in cfg.policy.get("cameras", []):
        if cam not in logged:
            raise UsageError(f"{path}: policy camera {cam!r}: {suite.name} logs {', '.join(logged)}")
    m = len(task_list(cfg))
    from dataclasses import asdict

    from forgevla_cli.federated.options import aggregate_options
    from forgevla_cli.training.options import round_options

    def label(name: str) -> str:
        return f"{path}: {name}"

    values = asdict(cfg)
    aggregate_options(values, label)  # the same ranges as forgevla aggregate's and local-round's flags
    round_options({**values, "epochs": cfg.local_epochs, "schedule": cfg.lr_schedule}, None, label)
    check_value(cfg.pretrain_lr, POSITIVE, label("pretrain_lr"))
    check_value(cfg.pretrain_epochs, NON_NEGATIVE_COUNT, label("pretrain_epochs"))
    check_value(cfg.server_epochs, NON_NEGATIVE_COUNT, label("server_epochs"))
    check_value(cfg.cooldown_rounds, NON_NEGATIVE_COUNT, label("cooldown_rounds"))
    if cfg.cooldown_rounds > cfg.rounds:
        raise UsageError(f"{path}: cooldown_rounds ({cfg.cooldown_rounds}) must not exceed rounds ({cfg.rounds})")
    check_value(cfg.classifier_epochs, COUNT, label("classifier_epochs"))
    if cfg.labels not in LABELS:
        raise UsageError(f"{path}: labels = {cfg.labels!r}: one of {', '.join(LABELS)}")
    if not 0 <= cfg.min_confidence < 1:
        raise UsageError(f"{path}: min_confidence must be in [0, 1)")
    unknown = [n for n in cfg.methods if not known_method(n)]
    if unknown:
        raise UsageError(
            f"{path}: unknown method(s) {', '.join(unknown)} (known: {', '.join(BASE_METHODS + CONTROLS)}, "
            f"and NAME{DATAFREE} or NAME{COLD} for NAME in {', '.join(SWEEPABLE)})"
        )
    if "fedavg-ratio" in cfg.methods and "forgevla" not in cfg.methods:
        raise UsageError(f"{path}: fedavg-ratio takes forgevla's measured norm ratio: run forgevla too")
    if cfg.state and cfg.state not in suite.state_names:
        raise UsageError(f"{path}: state = {cfg.state!r}: {suite.name} logs {', '.join(suite.state_names)}")
    if cfg.init_states:
        from forgevla_cli.jobs.evaluate import EvalOptions, check_options

        try:
            check_options(
                EvalOptions(cfg.suite, (), cfg.eval_episodes_per_task, 0, cfg.ks, init_states=cfg.init_states)
            )
        except UsageError as err:
            raise UsageError(f"{path}: [evaluate] {err}") from err
    if cfg.rollout_seeds not in ROLLOUT_SEEDS:
        raise UsageError(f"{path}: rollout_seeds = {cfg.rollout_seeds!r}: one of {', '.join(ROLLOUT_SEEDS)}")
    if not 0 < cfg.seed_fraction < 1:
        raise UsageError(f"{path}: seed_fraction must be in (0, 1)")
    if not 1 <= cfg.tasks_per_client <= m:
        raise UsageError(f"{path}: tasks_per_client must be 1..{m} (the suite has {m} tasks)")
    if cfg.clients * cfg.tasks_per_client < m:
        raise UsageError(f"{path}: {cfg.clients} clients x {cfg.tasks_per_client} tasks cannot cover the {m} tasks")
    from forgevla_cli.experiment.partition import partition, split_counts

    pool = cfg.episodes_per_task - seed_episodes(cfg)
    holders = max(len([c for c in partition(m, cfg.clients, cfg.tasks_per_client) if t in c]) for t in range(m))
    if min(split_counts(pool, holders)) < 1:
        raise UsageError(f"{path}: {pool} client episodes per task cannot be split over {holders} clients")
    grid = cfg.grid()
    if not grid:
        raise UsageError(f"{path}: [methods] run = []: the grid has no row (no method, sweep or variant)")
    for row in grid:  # each row's server lr (its own, else the config's) within its optimiser's range
        lr = row.server_lr if row.server_lr is not None else cfg.server_lr
        if lr is not None and not row.centralized:
            prefix = f"{path}: row {row.name}: "
            settings = {"server_opt": row.server_opt, "server_lr": lr, "server_momentum": cfg.server_momentum}
            aggregate_options(settings, prefix.__add__)
    names = [m.name for m in grid]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise UsageError(f"{path}: two rows of the grid are named {', '.join(twice)}; rename the variant")
    for name in ("rounds", "local_epochs", "batch_size", "clients", "eval_episodes_per_task", "workers"):
        if getattr(cfg, name) < 1:
            raise UsageError(f"{path}: {name} must be at least 1")


def task_list(cfg: ExperimentConfig) -> list[int]:
    """The suite's task indices the experiment uses."""
    from forgevla_cli.sim.suites import get_suite

    return list(cfg.tasks) if cfg.tasks else [t.index for t in get_suite(cfg.suite).tasks]


def state_layout(cfg: ExperimentConfig | dict[str, Any]) -> str:
    """The state layout a config's data holds, by name ("" resolved to its suite's default)."""
    from forgevla_cli.sim.suites import get_suite

    values = cfg if isinstance(cfg, dict) else {"suite": cfg.suite, "state": cfg.state}
    return str(values.get("state") or get_suite(str(values["suite"])).state_names[0])


def seed_episodes(cfg: ExperimentConfig) -> int:
    """Episodes per task in the public seed set: round(p x pool), at least one."""
    return max(1, round(cfg.seed_fraction * cfg.episodes_per_task))
