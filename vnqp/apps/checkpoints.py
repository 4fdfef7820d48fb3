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
    """Restore ``cfg.eval.checkpoint`` and check that it fits ``cfg``: the feature layout
    (φ of :mod:`vnqp.data.features`) and the gait it was trained for.

    Returns ``(Checkpoint, info dict)``; raises :class:`EvalSetupError` (a missing path,
    another gait) or :class:`vnqp.valuenet.CheckpointMismatchError` (feature layout).
    """
    from vnqp.valuenet import CheckpointMismatchError, load_checkpoint

    ev = cfg.eval
    if not ev.checkpoint:
        raise EvalSetupError(NEEDS_CHECKPOINT)
    if not os.path.isdir(ev.checkpoint):
        raise EvalSetupError(f"eval.checkpoint={ev.checkpoint!r}: no such directory")
    try:
        ckpt = load_checkpoint(ev.checkpoint, ev.checkpoint_step, feature_dim=NUM_FEATURES)
    except CheckpointMismatchError:
        raise
    except (FileNotFoundError, ValueError, KeyError, OSError) as e:
        first = (str(e).splitlines() or [""])[0][:300]
        raise EvalSetupError(f"eval.checkpoint={ev.checkpoint!r} cannot be restored "
                             f"({type(e).__name__}: {first})") from e
    problem = dict(ckpt.problem) if ckpt.problem else None
    want = problem_record(cfg.gait, cfg.ocp)
    info = {"path": ckpt.path, "epoch": ckpt.epoch, "step": ckpt.step,
            "dataset_hash": ckpt.dataset_hash, "problem": problem, "warnings": []}
    if problem is None:
        msg = (f"checkpoint {ckpt.path} records no gait (its training data recorded no "
               f"problem settings)")
        if ev.require_gait:
            raise EvalSetupError(msg + "; set eval.require_gait=false to evaluate it with "
                                 f"gait={cfg.gait.name} anyway")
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
