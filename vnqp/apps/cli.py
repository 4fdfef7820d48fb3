"""Hydra entry points. With :mod:`vnqp.apps.hydra_callbacks` (the sweep summary), the only
module that imports Hydra/OmegaConf.

``vnqp``: the main job (so far: batched BoxDDP solves of the configured gait, with plots and
``metrics.json`` in the run directory). ``vnqp-datagen``: dataset generation into
``<run dir>/dataset``; rerun with the same overrides to resume. ``vnqp-train
train_data=DIR``: ValueNet training from a dataset on disk. The config schema is
:class:`vnqp.apps.config.Config`, registered in Hydra's ConfigStore, so an unknown key or a wrong
type fails at start; its defaults are the schema's (the YAML files under ``vnqp/conf/`` hold
presets). Every job first calls :func:`vnqp.distributed.initialize_from_env`
(``jax.distributed`` across hosts when the environment says so; docs/sweeps.md, "Scaling").
"""

import hashlib
import logging
import os
import shutil
import sys
from importlib import resources

import hydra
from hydra.core.config_store import ConfigStore
from hydra.core.hydra_config import HydraConfig
from hydra.errors import HydraException
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from vnqp.apps.config import Config
from vnqp.ocp.config import ROBOT_FIELDS

# The Hydra configs ship inside the package (vnqp/conf/), so every install finds them.
CONF_DIR = str(resources.files("vnqp") / "conf")

# Characters of an override string a directory name must not keep: a path separator would
# make a run a tree, and orbax finishes no checkpoint under a path holding glob characters
# (``commands=[[0.3,0.0]]``: its arrays' metadata is never written, the restore fails).
_NAME_CHARS = str.maketrans({os.sep: "%", "[": "(", "]": ")", "*": "%", "?": "%"})


def run_name(overrides: str) -> str:
    """A directory name from the override string: itself when short, else a readable
    prefix and a hash (file names are limited to 255 bytes); "default" when empty. Path
    separators in values (``eval.checkpoint=runs/a/checkpoints``) become ``%`` so that a
    run is one directory, not a tree; list brackets become parentheses and ``*``, ``?``
    become ``%`` (orbax cannot checkpoint under glob characters); the hash is of the
    original string."""
    if not overrides:
        return "default"
    name = overrides.translate(_NAME_CHARS)
    if len(name) <= 120:
        return name
    digest = hashlib.sha1(overrides.encode()).hexdigest()[:12]
    return f"{name[:100]}..{digest}"


OmegaConf.register_new_resolver("vnqp_run_name", run_name, replace=True)

# Orbax logs every checkpoint step through absl at INFO; Hydra's logging shows INFO.
logging.getLogger("absl").setLevel(logging.WARNING)
log = logging.getLogger("vnqp")



def _schema() -> DictConfig:
    """The structured schema of :class:`Config`, with the OCP's robot-dependent numbers
    (:data:`vnqp.ocp.config.ROBOT_FIELDS`) left None, so that the composed config derives
    them from the composed ``ocp.robot`` unless a preset sets them."""
    schema = OmegaConf.structured(Config)
    for name in ROBOT_FIELDS:
        schema.ocp[name] = None
    return schema


# The schema: the root config's first default (vnqp/conf/config.yaml). The stage groups
# need no schema entries of their own (the root one types them), so --help lists only the
# presets as their options.
ConfigStore.instance().store(name="config_schema", node=_schema())


def to_config(cfg: DictConfig, in_job: bool = True) -> Config:
    """The composed Hydra config as a validated :class:`Config`; ``out_dir`` is the run
    directory when called in a Hydra job (``in_job``), else the schema's default."""
    obj = OmegaConf.to_object(cfg)
    assert isinstance(obj, Config)
    if in_job and HydraConfig.initialized():
        out = OmegaConf.select(HydraConfig.get(), "runtime.output_dir", default=None,
                               throw_on_missing=False)
        if out is not None:  # None: composed outside a job (tests, --cfg)
            obj.out_dir = out
    return obj.validate()


def compose_config(overrides=()) -> Config:
    """The main config composed with Hydra ``overrides`` outside an app (scripts, notebooks),
    as :func:`to_config` returns it: ``compose_config(["gait=bound"])`` is the config
    ``vnqp gait=bound`` runs with."""
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return to_config(compose(config_name="config", overrides=list(overrides)),
                         in_job=False)


def compilation_cache() -> str | None:
    """Turn on JAX's persistent compilation cache for the apps: ``$VNQP_JAX_CACHE``, else
    ``~/.cache/vnqp/jax`` (an empty ``VNQP_JAX_CACHE`` turns it off). Compiles of the same
    program (a rerun, the runs of a sweep that vary only runtime arrays) are then read back
    instead of redone. Returns the directory (None: off)."""
    import jax

    path = os.environ.get("VNQP_JAX_CACHE",
                          os.path.join(os.path.expanduser("~"), ".cache", "vnqp", "jax"))
    if not path:
        return None
    jax.config.update("jax_compilation_cache_dir", os.path.abspath(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    return path


def _processes(job: str, split_ok: bool = False):
    """``jax.distributed.initialize`` when the environment says so (:mod:`vnqp.distributed`,
    docs/sweeps.md, "Scaling"); independent processes (no coordinator) only for ``split_ok`` jobs.
    Also turns on the persistent compilation cache (:func:`compilation_cache`)."""
    from vnqp.distributed import initialize_from_env

    compilation_cache()

    info = initialize_from_env()
    if info.mode == "independent" and not split_ok:
        raise ValueError(f"{job}: VNQP_NUM_PROCESSES/VNQP_PROCESS_ID without VNQP_COORDINATOR "
                         "split only vnqp-datagen; set VNQP_COORDINATOR=host:port for a "
                         "jax.distributed run")
    return info



def _report(text: str) -> None:
    """The run's results: on the console and in the run's log file (``<app>.log``)."""
    log.info("results\n" + text)


def _main(cfg: DictConfig) -> None:
    from vnqp.apps import pipeline

    _processes("vnqp")
    c = to_config(cfg)
    metrics = pipeline.run(c)
    _report(pipeline.summary(metrics))
    log.info(f"outputs in {os.path.abspath(c.out_dir)}")


def main() -> None:
    """``vnqp``: the main job (run directory ``outputs/vnqp/<overrides>/``)."""
    _launch("vnqp", _main)


def _datagen(cfg: DictConfig) -> None:
    from vnqp.data import generate

    info = _processes("vnqp-datagen", split_ok=True)
    c = to_config(cfg)
    out = os.path.join(c.out_dir, "dataset")
    ds = generate(c.data, c.gait, c.ocp, out_dir=out, process_index=info.index,
                  process_count=info.count)
    _report(f"{len(ds)} samples in {os.path.abspath(out)}\n"
            f"train a ValueNet on them: vnqp-train \"train_data='{_shown(out)}'\"")


def datagen() -> None:
    """``vnqp-datagen``: generate a dataset into ``<run dir>/dataset``, the run directory
    being ``outputs/vnqp-datagen/<overrides>/`` (rerun the same command to resume)."""
    _launch("vnqp-datagen", _datagen)


def _train(cfg: DictConfig) -> None:
    from vnqp.apps import pipeline
    from vnqp.data import load_dataset

    _processes("vnqp-train")
    c = to_config(cfg)
    _check_train(c)
    metrics = pipeline.train_and_evaluate(c, load_dataset(c.train_data))
    _report(pipeline.summary_train(metrics))
    log.info(f"outputs in {os.path.abspath(c.out_dir)}")


def train() -> None:
    """``vnqp-train train_data=DIR``: train the ValueNet (run directory
    ``outputs/vnqp-train/<overrides>/``); rerun the same command to resume."""
    _launch("vnqp-train", _train)


def _evaluate(cfg: DictConfig) -> None:
    from vnqp.apps import evaluate as ev

    _processes("vnqp-eval")
    c = to_config(cfg)
    metrics = ev.run(c)
    _report(ev.summary(metrics))
    log.info(f"outputs in {os.path.abspath(c.out_dir)}")


def evaluate() -> None:
    """``vnqp-eval eval.checkpoint=DIR|auto``: run the closed-loop scenario ``eval.*``
    (metrics.json, plots; run directories under outputs/vnqp-eval/, multirun/vnqp-eval/)."""
    _launch("vnqp-eval", _evaluate)


# ----------------------------------------------------------------------------- launching


def _shown(path: str) -> str:
    """``path`` relative to the working directory when it lies below it, else absolute."""
    rel = os.path.relpath(os.path.abspath(path))
    return os.path.abspath(path) if rel.startswith("..") else rel


def _check_train(c: Config) -> None:
    if not c.train_data:
        raise ValueError("vnqp-train needs train_data=<dataset dir> (vnqp-datagen writes "
                         "outputs/vnqp-datagen/<overrides>/dataset)")
    if not os.path.isfile(os.path.join(c.train_data, "manifest.json")):
        raise ValueError(f"train_data={c.train_data!r}: no dataset there (no manifest.json; "
                         "vnqp-datagen writes outputs/vnqp-datagen/<overrides>/dataset)")


def _check_eval(c: Config) -> None:
    from vnqp.apps.evaluate import checked

    checked(c)


# What each app checks at start besides Config.validate (a ValueError naming the field).
CHECKS = {"vnqp": None, "vnqp-datagen": None, "vnqp-train": _check_train,
          "vnqp-eval": _check_eval}


def check(app: str, overrides=(), run: bool = True) -> Config:
    """The config ``app`` runs with under ``overrides`` (a single run), validated
    (:meth:`Config.validate`) and, with ``run``, checked as the app checks it before it
    starts (:data:`CHECKS`: what it needs to run, e.g. a checkpoint): ValueError naming the
    first bad field."""
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        c = to_config(compose(config_name=app, overrides=list(overrides)), in_job=False)
    if run and CHECKS[app] is not None:
        CHECKS[app](c)
    return c


def sweep_jobs(app: str, overrides) -> list[list[str]]:
    """The override lists of the jobs ``app -m overrides`` launches: the command line's
    sweeps combined with the config's ``hydra.sweeper.params`` (an experiment preset's), as
    Hydra's basic sweeper combines them."""
    from hydra import compose, initialize_config_dir

    # Hydra's default sweeper: its static splitting is what a multirun launches.
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.override_parser.overrides_parser import OverridesParser

    parser = OverridesParser.create()
    fixed = [o.input_line for o in parser.parse_overrides(list(overrides))
             if not o.is_sweep_override()]
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose(config_name=app, overrides=fixed, return_hydra_config=True)
    params = OmegaConf.select(cfg, "hydra.sweeper.params") or {}
    lines = [f"{k}={v}" for k, v in params.items()] + list(overrides)
    return [job for batch in BasicSweeper.split_arguments(parser.parse_overrides(lines), None)
            for job in batch]


def _launch(app: str, task) -> None:
    """Run ``task`` as the Hydra app ``app``: primary config ``vnqp/conf/<app>.yaml`` (the
    main config under the job name ``app``, so each app has its own run directories).

    Before Hydra starts, the config of every job the command line asks for is composed
    and checked (:func:`check`): a bad value prints one line naming the field and exits
    with status 2 before any run directory exists (``--cfg`` too). ``-m ... --cfg job``
    prints the config of each job of the sweep (Hydra itself allows only one of the two).
    """
    from hydra._internal.utils import get_args_parser  # the parser hydra.main uses

    args = get_args_parser().parse_args()
    custom = args.config_path or args.config_name or args.config_dir
    if not (args.help or args.hydra_help or args.shell_completion or args.info or custom
            or args.experimental_rerun):
        try:
            jobs = (sweep_jobs(app, args.overrides) if args.multirun
                    else [list(args.overrides)])
            configs = [check(app, job, run=not args.cfg) for job in jobs]
        except (HydraException, OmegaConfBaseException):
            pass  # Hydra reports a malformed override or an unknown key itself
        except ValueError as e:
            _fail(app, e)
        else:
            if args.multirun and args.cfg:
                _show_jobs(app, jobs, configs, args)
                return

    def job(cfg: DictConfig) -> None:
        _run_task(app, task, cfg)

    hydra.main(version_base="1.3", config_path=CONF_DIR, config_name=app)(job)()


def _show_jobs(app: str, jobs, configs, args) -> None:
    """``-m ... --cfg job|hydra|all``: each job's config, as ``--cfg`` prints one."""
    from hydra import compose, initialize_config_dir

    for i, job in enumerate(jobs):
        with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
            cfg = compose(config_name=app, overrides=job,
                          return_hydra_config=args.cfg != "job")
        if args.cfg == "hydra":
            cfg = OmegaConf.create({"hydra": cfg.hydra})
        node = OmegaConf.select(cfg, args.package) if args.package else cfg
        print(f"# job {i}: {' '.join(job) or '(no overrides)'}")
        print(OmegaConf.to_yaml(node, resolve=args.resolve))


def _run_task(app: str, task, cfg: DictConfig) -> None:
    """``task(cfg)``; a setup error found once the job runs (a checkpoint that does not fit
    the config) ends it like a bad value: one line, and a run directory that holds nothing
    but Hydra's own files is removed."""
    from vnqp.apps.checkpoints import EvalSetupError
    from vnqp.valuenet import CheckpointMismatchError

    try:
        task(cfg)
    except (EvalSetupError, CheckpointMismatchError) as e:
        _remove_empty_run_dir(HydraConfig.get().runtime.output_dir)
        _fail(app, e)


def _remove_empty_run_dir(path: str) -> None:
    """Remove run directory ``path`` if it holds only what Hydra writes at a job's start
    (``.hydra/``, the job's log), then its parents that became empty, up to the working
    directory."""
    path = os.path.abspath(path)
    if not os.path.isdir(path) or any(
            n != ".hydra" and not n.endswith(".log") for n in os.listdir(path)):
        return
    shutil.rmtree(path)
    cwd, parent = os.getcwd(), os.path.dirname(path)
    while parent.startswith(cwd + os.sep) and not os.listdir(parent):
        os.rmdir(parent)
        parent = os.path.dirname(parent)


def _fail(app: str, e: Exception) -> None:
    sys.stderr.write(f"{app}: {e}\n")
    sys.exit(2)


if __name__ == "__main__":  # python -m vnqp.apps.cli (the main job)
    main()
