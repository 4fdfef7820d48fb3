"""The quadruped's symmetries, acting on states, features φ and value targets.

A symmetric robot walking a symmetric gait has the same optimal control problem after a
half turn about the vertical or a mirror through a vertical plane, with its legs relabelled.
The value is invariant, so each solved sample gives another sample for free: the transformed
features with the transformed targets (``vnqp.valuenet.TrainConfig.symmetries`` adds them
to the training split). Three transformations (with the identity they form a group):

    turn      half turn about z:      (x, y, z) → (−x, −y, z);  legs FL↔HR, FR↔HL
    mirror_y  mirror through x–z:     (x, y, z) → (x, −y, z);   legs FL↔FR, HL↔HR
    mirror_x  mirror through y–z:     (x, y, z) → (−x, y, z);   legs FL↔HL, FR↔HR

Positions, velocities, foot positions and forces transform as vectors (``vec``); roll,
pitch, yaw and the angular velocity as a rotation (``rot``: for a mirror, a pseudovector,
``det(M) M ω``). With ``Q = diag`` of the state's signs, ``V'(Qx) = V(x)`` gives
``∇V' = Q ∇V`` and ``∇²V' = Q ∇²V Q``: g and V^vv take the signs of the velocity part.

A transformation applies where both are invariant under it:
* the gait (:func:`gait_allows`): the relabelled legs' phase offsets are the gait's own up to
  one common shift (trot, bound, pace and pronk allow all three);
* the robot (:func:`robot_allows`): its inertia, shoulders and neutral footholds map onto
  themselves within 1e-3 of their size. Solo12 passes all three (its largest asymmetry,
  I_xy = −6.7e-7 kg m², is 2e-5 of its inertia); Go2 only ``mirror_y`` (its CoM sits
  3.4 mm ahead of the hips' centre, 1.4 % of the foot distance, and I_xz is 3 % of I_zz).
  Within that tolerance the targets a symmetry gives differ from a solve's by about as
  much, an order below the ValueNet's validation error.
The OCP's costs and bounds are diagonal and sign-symmetric; the test
``tests/test_symmetry.py`` checks the whole claim against BoxDDP solves of transformed
problems.
"""

from typing import NamedTuple

import numpy as np

from vnqp.data.features import PHI


class Symmetry(NamedTuple):
    """One transformation: ``legs[i]`` is the leg whose data becomes leg ``i``'s (FL, FR, HL,
    HR); ``vec`` the signs of a vector's (x, y, z), ``rot`` those of (roll, pitch, yaw) and
    of ω."""

    name: str
    legs: tuple[int, int, int, int]
    vec: tuple[float, float, float]
    rot: tuple[float, float, float]

    @property
    def state_signs(self) -> np.ndarray:
        """[12] signs of x = [c, (roll, pitch, yaw), ċ, ω]."""
        return np.array(self.vec + self.rot + self.vec + self.rot)

    def state(self, x):
        """x [..., 12] → the transformed state."""
        return x * self.state_signs.astype(np.asarray(x).dtype)

    def per_leg(self, a):
        """Per-leg data [..., 4] (contact, time to switch) → relabelled."""
        return a[..., list(self.legs)]

    def feet(self, p):
        """Per-leg vectors [..., 4, 3] (foot positions, forces) → transformed."""
        return p[..., list(self.legs), :] * np.array(self.vec, np.asarray(p).dtype)

    def features(self, phi):
        """φ [..., 32] → φ of the transformed state and plan."""
        index, signs = _feature_map(self)
        return phi[..., index] * signs.astype(np.asarray(phi).dtype)

    def targets(self, g, Vvv):
        """(g [..., 6], V^vv [..., 6, 6]) → the transformed value's."""
        return _gradient_and_hessian(g, Vvv, self.state_signs[6:])

    def expansion(self, Vx, Vxx):
        """The value's expansion in the whole state (V^x [..., 12], V^xx [..., 12, 12]) →
        the transformed value's."""
        return _gradient_and_hessian(Vx, Vxx, self.state_signs)


def _gradient_and_hessian(grad, hess, signs):
    """A gradient and Hessian under x → Qx, Q = diag(signs): (Q grad, Q hess Q)."""
    s = signs.astype(np.asarray(grad).dtype)
    return grad * s, hess * (s[:, None] * s[None, :])


SYMMETRIES = {
    "turn": Symmetry("turn", (3, 2, 1, 0), (-1.0, -1.0, 1.0), (-1.0, -1.0, 1.0)),
    "mirror_y": Symmetry("mirror_y", (1, 0, 3, 2), (1.0, -1.0, 1.0), (-1.0, 1.0, -1.0)),
    "mirror_x": Symmetry("mirror_x", (2, 3, 0, 1), (-1.0, 1.0, 1.0), (1.0, -1.0, -1.0)),
}


def _feature_map(sym: Symmetry):
    """(index [32], signs [32]) with φ'[k] = signs[k] φ[index[k]] (layout :data:`PHI`)."""
    index = np.arange(PHI.size)
    signs = np.ones(PHI.size)
    xs = sym.state_signs
    signs[PHI.pose] = xs[2:6]  # z, roll, pitch, yaw
    signs[PHI.velocity] = xs[6:12]
    feet = np.arange(PHI.feet.start, PHI.feet.stop).reshape(4, 3)
    index[PHI.feet] = feet[list(sym.legs)].ravel()
    signs[PHI.feet] = np.tile(sym.vec, 4)
    for block in (PHI.contact, PHI.time_to_switch):
        index[block] = np.arange(block.start, block.stop)[list(sym.legs)]
    signs[PHI.command] = sym.vec[:2]
    return index, signs


def get(name: str) -> Symmetry:
    """The symmetry of that name; ValueError naming it and the known ones."""
    if name not in SYMMETRIES:
        raise ValueError(f"unknown symmetry {name!r}; known: {sorted(SYMMETRIES)}")
    return SYMMETRIES[name]


def gait_allows(gait, sym: Symmetry, tol: float = 1e-9) -> bool:
    """True when relabelling the legs of ``gait`` (a :class:`vnqp.gait.Gait`) gives the same
    gait shifted in time: ``offsets[legs[i]] − offsets[i]`` is one number modulo 1."""
    off = np.asarray(gait.offsets, np.float64)
    d = np.mod(off[list(sym.legs)] - off, 1.0)
    return bool(np.all(np.abs(np.mod(d - d[0] + 0.5, 1.0) - 0.5) <= tol))


def robot_allows(robot, sym: Symmetry, tol: float = 1e-3) -> bool:
    """True when ``robot`` (:class:`vnqp.robot.RobotConstants`) maps onto itself: inertia
    ``Q I Qᵀ = I`` (Q = diag(vec)), shoulders and neutral footholds relabelled and mirrored
    equal themselves, within ``tol`` (relative to the inertia's and the feet's size)."""
    q = np.array(sym.vec)
    inertia = np.asarray(robot.inertia)
    ok = np.abs(q[:, None] * inertia * q[None, :] - inertia).max() <= tol * np.abs(inertia).max()
    for p in (np.asarray(robot.shoulders), np.asarray(robot.nominal_feet)):
        ok &= np.abs(sym.feet(p) - p).max() <= tol * np.abs(p).max()
    return bool(ok)


AUTO = "auto"


def allowed(gait_config, robot_name: str) -> list[Symmetry]:
    """Every symmetry that holds for the gait (a :class:`vnqp.gait.GaitConfig`) and the
    robot, in :data:`SYMMETRIES`' order."""
    from vnqp.robot import robot_constants

    gait, robot = gait_config.gait(), robot_constants(robot_name)
    return [s for s in SYMMETRIES.values() if gait_allows(gait, s) and robot_allows(robot, s)]


def resolve(names, gait_config, robot_name: str) -> list[Symmetry]:
    """``["auto"]``: :func:`allowed`; otherwise :func:`check`."""
    if list(names) == [AUTO]:
        return allowed(gait_config, robot_name)
    return check(names, gait_config, robot_name)


def check_names(names) -> list[str]:
    """``names`` if they are ``["auto"]``, or known symmetries without repeats; ValueError
    naming the first bad one otherwise."""
    names = list(names)
    if names == [AUTO]:
        return names
    if AUTO in names:
        raise ValueError(f"symmetries: {AUTO!r} stands alone (every symmetry that holds), got "
                         f"{names}")
    for name in names:
        get(name)
    if len(set(names)) != len(names):
        raise ValueError(f"symmetries must not repeat, got {names}")
    return names


def check(names, gait_config, robot_name: str) -> list[Symmetry]:
    """The symmetries ``names`` after checking each against the gait (a
    :class:`vnqp.gait.GaitConfig`) and the robot; ValueError naming the first that does not
    hold, or a repeated one."""
    from vnqp.robot import robot_constants

    names = check_names(names)
    if names == [AUTO]:
        raise ValueError(f"symmetries: {AUTO!r} is resolved by resolve(), not check()")
    syms = [get(n) for n in names]
    gait, robot = gait_config.gait(), robot_constants(robot_name)
    for s in syms:
        if not gait_allows(gait, s):
            raise ValueError(f"symmetry {s.name!r} does not hold for gait {gait_config.name!r} "
                             f"(phase offsets {tuple(gait.offsets)}, legs relabelled "
                             f"{s.legs})")
        if not robot_allows(robot, s):
            raise ValueError(f"symmetry {s.name!r} does not hold for robot {robot_name!r}: "
                             "its inertia or its shoulders/neutral footholds are not "
                             "symmetric under it")
    return syms


def augment(features, g, Vvv, syms) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The rows followed by one transformed copy per symmetry, in order:
    (features [N (1 + k), F], g [N (1 + k), 6], V^vv [N (1 + k), 6, 6])."""
    fs, gs, vs = [np.asarray(features)], [np.asarray(g)], [np.asarray(Vvv)]
    for s in syms:
        fs.append(s.features(fs[0]))
        g2, v2 = s.targets(gs[0], vs[0])
        gs.append(g2)
        vs.append(v2)
    return np.concatenate(fs), np.concatenate(gs), np.concatenate(vs)
