"""Which ValueNet checkpoint an app runs, and whether it fits the config.

:func:`resolve_checkpoint` turns ``eval.checkpoint=auto`` into the gait's committed net;
:func:`load_valuenet` restores a checkpoint and checks its feature layout and the gait and
knot interval it was trained for against the config (:class:`EvalSetupError` naming what
differs).
"""

import os

from vnqp.apps.config import NEEDS_CHECKPOINT, Config
from vnqp.data.features import NUM_FEATURES
from vnqp.ocp import problem_record
from vnqp.valuenet.committed import committed_checkpoint, committed_valuenets

GAIT_FIELDS = ("gait_name", "cycle", "stance_fraction", "dt")  # must match the checkpoint's


class EvalSetupError(ValueError):
    """The evaluation cannot run as configured (checkpoint, simulator or scenario)."""


def resolve_checkpoint(cfg: Config) -> str | None:
    """``eval.checkpoint``, with ``auto`` meaning the committed ValueNet of ``gait`` for
    ``ocp.robot`` (:func:`vnqp.valuenet.committed.committed_checkpoint`; None when there is
    none and the source is BoxDDP)."""
    ck = cfg.eval.checkpoint
    if ck != "auto":
        return ck
    robot = cfg.ocp.robot
    if cfg.gait.name in committed_valuenets(robot):
        return committed_checkpoint(cfg.gait.name, robot)
    if cfg.eval.source == "valuenet":
        raise EvalSetupError(f"eval.checkpoint=auto: no committed {robot} ValueNet for gait="
                             f"{cfg.gait.name} (committed: {committed_valuenets(robot)}); "
                             "pass a checkpoint directory")
    return None


def load_valuenet(cfg: Config):
    """Restore ``cfg.eval.checkpoint`` (epoch ``eval.checkpoint_step``) and check that it
    fits ``cfg``'s gait and OCP settings (:func:`load_checked`)."""
    ev = cfg.eval
    if not ev.checkpoint:
        raise EvalSetupError(NEEDS_CHECKPOINT)
    return load_checked(ev.checkpoint, ev.checkpoint_step, cfg.gait, cfg.ocp,
                        require_gait=ev.require_gait, name="eval.checkpoint")


def load_checked(path: str, step, gait, ocp, *, require_gait: bool = True,
                 name: str = "checkpoint"):
    """Restore the checkpoint ``path`` (epoch ``step``; None: latest) and check that it
    fits: the feature layout (φ of :mod:`vnqp.data.features`) and the gait it was trained
    for (``gait``, ``ocp``: :class:`vnqp.gait.GaitConfig`, :class:`vnqp.ocp.OCPConfig`).

    Returns ``(Checkpoint, info dict)``; raises :class:`EvalSetupError` (a missing path,
    another gait; naming the setting ``name``) or
    :class:`vnqp.valuenet.CheckpointMismatchError` (feature layout).
    """
    from vnqp.valuenet import CheckpointMismatchError, load_checkpoint

    if not os.path.isdir(path):
        raise EvalSetupError(f"{name}={path!r}: no such directory")
    try:
        ckpt = load_checkpoint(path, step, feature_dim=NUM_FEATURES)
    except CheckpointMismatchError:
        raise
    except (FileNotFoundError, ValueError, KeyError, OSError) as e:
        first = (str(e).splitlines() or [""])[0][:300]
        raise EvalSetupError(f"{name}={path!r} cannot be restored "
                             f"({type(e).__name__}: {first})") from e
    problem = dict(ckpt.problem) if ckpt.problem else None
    want = problem_record(gait, ocp)
    info = {"path": ckpt.path, "epoch": ckpt.epoch, "step": ckpt.step,
            "dataset_hash": ckpt.dataset_hash, "problem": problem, "warnings": []}
    if problem is None:
        msg = (f"checkpoint {ckpt.path} records no gait (its training data recorded no "
               f"problem settings)")
        if require_gait:
            raise EvalSetupError(msg + "; set eval.require_gait=false to evaluate it with "
                                 f"gait={gait.name} anyway")
        info["warnings"].append(msg)
        return ckpt, info
    bad = [f"{k}: checkpoint {problem.get(k)!r}, config {want[k]!r}" for k in GAIT_FIELDS
           if not _same(problem.get(k), want[k])]
    if bad:
        raise EvalSetupError(
            f"checkpoint {ckpt.path} was trained for another gait or knot interval ("
            + "; ".join(bad) + f"): select gait={problem.get('gait_name')} (and its cycle) "
            "or another checkpoint")
    info["warnings"] += [f"{k}: checkpoint {problem.get(k)!r}, config {want[k]!r}"
                         for k in want if k not in GAIT_FIELDS and k in problem
                         and not _same(problem[k], want[k])]
    return ckpt, info


def _same(a, b) -> bool:
    if isinstance(a, (list, tuple)) or isinstance(b, (list, tuple)):
        return a is not None and b is not None and len(a) == len(b) and all(
            _same(u, v) for u, v in zip(a, b, strict=True))
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        return abs(a - b) <= 1e-9 * max(1.0, abs(a), abs(b))
    return a == b
