"""The committed ValueNets shipped with the package (``vnqp/assets/valuenet/<gait>/``)."""

import os

COMMITTED_VALUENETS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                                   "assets", "valuenet")


def committed_valuenets() -> list[str]:
    """Gaits with a committed ValueNet."""
    root = COMMITTED_VALUENETS
    if not os.path.isdir(root):
        return []
    return sorted(d for d in os.listdir(root) if os.path.isdir(os.path.join(root, d)))


def committed_checkpoint(gait: str) -> str:
    """The checkpoint directory of ``gait``'s committed ValueNet; ValueError naming the
    committed gaits when there is none."""
    if gait not in committed_valuenets():
        raise ValueError(f"no committed ValueNet for gait {gait!r} (committed: "
                         f"{committed_valuenets()})")
    return os.path.join(COMMITTED_VALUENETS, gait)
