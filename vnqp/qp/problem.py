"""The one-step force QP (paper eq. "min_qp_min_final", DESIGN §6), built once.

With the learned value expansion ``g`` [6], ``H`` [6, 6] of the next velocity
``v' = v + B^F F + B^0`` (:func:`vnqp.dynamics.velocity_input_matrix`)::

    min_F  gᵀv' + ½ v'ᵀ H̃ v' + ½ Fᵀ diag(r) F          H̃ = project_psd(H, psd_floor)
    s.t.   G_f F_i ≤ h_f   for each foot i in contact,   F_i = 0 for feet in swing

i.e. ``min ½ Fᵀ P F + qᵀ F`` with ``P = Bᵀ H̃ B + diag(r)`` and ``q = Bᵀ (g + H̃ (v + B^0))``
[12]. Swing feet are pinned by masking (identity block in ``P``, zero in ``q``, rows off), so
every instance has the same shapes and ``vmap`` applies. ``F = 0`` is always feasible.

Row layout (:func:`foot_rows`, the only definition of the constraints), ``R = faces + 2``
rows per foot, feet in the order FL, FR, HL, HR::

    face k (k < faces):  d_kᵀ (F_x, F_y) − μ F_z ≤ 0      friction pyramid
    fz_min (k = faces):  −F_z ≤ 0                          implied by the faces
    fz_max (k + 1):      F_z ≤ fz_max

The faces come in opposite pairs, pair j at the angle ``2πj / faces`` (:func:`face_directions`):
``faces = 4`` is the paper's pyramid ``|F_x| ≤ μF_z, |F_y| ≤ μF_z`` (rows ``+x, −x, +y, −y``),
more faces a finer pyramid circumscribing the Coulomb cone ``‖F_xy‖ ≤ μF_z``. A solver's
``active`` set and warm start are masks over these rows [4R]; a foot with ``F_i = 0``
("apex") is held as faces 0, 1, 2 (the active set) or as ``fz_min`` with faces 0 and 2 (the
interior point); either is accepted as a warm start.
"""

import math
from enum import IntFlag
from typing import NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from vnqp.dynamics import velocity_input_matrix
from vnqp.ocp.config import OCPConfig
from vnqp.qp import linalg
from vnqp.qp.linalg import inv3, matmul, vany, vdot, vmax, vsum
from vnqp.qp.psd import project_psd_jacobi
from vnqp.robot.constants import FRICTION, GRAVITY, solo12_constants

NFEET = 4
NV = 3 * NFEET
_OCP = OCPConfig()  # the knot interval, force bound and weight the value is learned with


class QPStatus(IntFlag):
    """Status of a force-QP solve, a bit set (``int32`` in results).

    ``SOLVED`` (0) alone means a KKT-certified solution; ``H_PROJECTED`` alone also gives one,
    of the problem with ``H`` replaced by its PD projection. Any of ``MAX_ITER``,
    ``POLISH_FAILED`` means the forces are the best iterate (feasible up to clipping, less
    accurate). ``NONFINITE_INPUT`` means NaN/inf in the inputs: forces are zero (finite)
    and the caller picks the fallback. ``NO_CONTACT``: all feet in swing, forces exactly zero.
    """

    SOLVED = 0
    H_PROJECTED = 1  # H had eigenvalues below the floor (non-PD) and was clamped
    MAX_ITER = 2  # the solver stopped at max_iter before its tolerance
    POLISH_FAILED = 4  # the final point is not KKT-certified
    NO_CONTACT = 8  # no foot in contact: F = 0
    NONFINITE_INPUT = 16  # NaN or inf in g, H, v, com, foot_pos or r: F = 0

    @staticmethod
    def accurate(status) -> jax.Array:
        """True where ``status`` certifies the forces (SOLVED, H_PROJECTED, NO_CONTACT)."""
        bad = QPStatus.MAX_ITER | QPStatus.POLISH_FAILED | QPStatus.NONFINITE_INPUT
        return (jnp.asarray(status) & int(bad)) == 0


@struct.dataclass
class ForceQPParams:
    """Parameters of the force QP (a pytree; ``constrained``, ``solver``, ``max_iter``,
    ``tol``, ``fallback`` and ``faces`` are static).

    Attributes:
      mass: total mass [kg]; inertia: [3, 3] world-frame inertia about the CoM [kg m²]
        (defaults: Solo12's, :func:`vnqp.robot.solo12_constants`; the controller passes its
        robot's);
      dt: knot interval of the learned value [s] (default: the OCP's, ``OCPConfig().dt``);
      mu: friction coefficient (default :data:`vnqp.robot.FRICTION`; the controller passes
        its ``ControllerConfig.mu``);
      fz_max: normal-force bound [N]; r: force weight, scalar or [12] (defaults: the OCP's);
      psd_floor: eigenvalue floor of the projection of ``H``;
      constrained: False drops friction, unilateral and fz bounds (ablation);
      solver: a name in :data:`vnqp.qp.SOLVERS`: ``"active_set"`` (default; dual active set,
        :mod:`vnqp.qp.active_set`), ``"ipm"`` (interior point + polish,
        :mod:`vnqp.qp.interior_point`), ``"ipm_lapack"`` (the same on ``jnp.linalg``; CPU:
        benchmarks only, it warns) or ``"jaxopt"`` (:class:`jaxopt.BoxOSQP`);
      max_iter, tol: the solver's iteration cap and tolerance (None: the solver's default);
      fallback: ``"active_set"`` only: re-solve an uncertified solve in the careful mode
        (under ``vmap`` it then runs for the whole batch; batched callers that accept an
        uncertified status on ill-conditioned float32 problems may pass False);
      faces: faces of the friction pyramid (even, ≥ 4; 4 = the paper's; module docstring).
    """

    mass: float = struct.field(default_factory=lambda: solo12_constants().mass)
    inertia: jax.Array = struct.field(
        default_factory=lambda: jnp.asarray(solo12_constants().inertia))
    dt: float = _OCP.dt
    mu: float = FRICTION
    fz_max: float = _OCP.fz_max
    r: jax.Array | float = _OCP.r
    psd_floor: float = 1e-6
    constrained: bool = struct.field(pytree_node=False, default=True)
    solver: str = struct.field(pytree_node=False, default="active_set")
    max_iter: int | None = struct.field(pytree_node=False, default=None)
    tol: float | None = struct.field(pytree_node=False, default=None)
    fallback: bool = struct.field(pytree_node=False, default=True)
    faces: int = struct.field(pytree_node=False, default=4)


class ForceQPResult(NamedTuple):
    """Result of :func:`vnqp.qp.solve_force_qp`.

    Attributes:
      forces: [12] world-frame foot forces, exactly 0 for swing feet.
      status: int32 bit set of :class:`QPStatus` (0 = SOLVED).
      violation: max constraint violation of ``forces`` [N] (0 when unconstrained).
      iterations: solver iterations (int32; for ``"active_set"`` rows added + dropped).
      objective: gᵀv' + ½v'ᵀH̃v' + ½FᵀRF at ``forces`` (with the projected H̃).
      active: [4R] bool rows of the layout (:func:`foot_rows`) held as equalities at the
        solution, the warm start (``active0``) of the next control step.
    """

    forces: jax.Array
    status: jax.Array
    violation: jax.Array
    iterations: jax.Array
    objective: jax.Array
    active: jax.Array | None = None


class QPSolution(NamedTuple):
    """What every solver returns: x [12]; active [4R] rows of the layout held (apex feet: module
    docstring); status int32 (``MAX_ITER`` / ``POLISH_FAILED`` bits or 0);
    iterations int32; Z [12, 12] the reduced inverse on the final active set (None unless
    the solver forms it; :mod:`vnqp.qp.implicit` forms it otherwise)."""

    x: jax.Array
    active: jax.Array
    status: jax.Array
    iterations: jax.Array
    Z: jax.Array | None = None


class SolverOptions(NamedTuple):
    """Static settings of one solve (hashable). None: the solver's default."""

    max_iter: int | None = None
    tol: float | None = None
    fallback: bool = True
    sensitivity: bool = False  # also return Z


# ------------------------------------------------------------------------------ row layout
def check_faces(faces: int) -> int:
    """``faces`` if it is an even integer ≥ 4, else ValueError naming it."""
    if not isinstance(faces, int) or faces < 4 or faces % 2:
        raise ValueError(f"ForceQPParams.faces must be an even integer >= 4, got {faces!r}")
    return faces


def face_directions(faces: int) -> tuple[tuple[float, float], ...]:
    """Unit directions d_k (Python floats) of the pyramid's faces: opposite pairs, pair j at
    the angle 2πj/faces (exact 0 and ±1 on the axes)."""
    out = []
    for j in range(check_faces(faces) // 2):
        a = 2.0 * math.pi * j / faces
        c, s = (0.0 if abs(t) < 1e-15 else t for t in (math.cos(a), math.sin(a)))
        out += [(c, s), (-c, -s)]
    return tuple(out)


def foot_rows(mu, fz_max, faces: int, dtype) -> tuple[jax.Array, jax.Array]:
    """One foot's rows (module docstring): Gf [R, 3], hf [R]."""
    mu, fz_max = jnp.asarray(mu, dtype), jnp.asarray(fz_max, dtype)
    one, z = jnp.ones((), dtype), jnp.zeros((), dtype)

    def num(t):
        return {0.0: z, 1.0: one, -1.0: -one}.get(t, jnp.asarray(t, dtype))

    faces_g = [jnp.stack([num(c), num(s), -mu]) for c, s in face_directions(faces)]
    Gf = jnp.stack(faces_g + [jnp.stack([z, z, -one]), jnp.stack([z, z, one])])
    return Gf, jnp.stack([z] * (faces + 1) + [fz_max])


# ------------------------------------------------------------------------------- problem
class ForceQP(NamedTuple):
    """The QP of one robot. P [12, 12], q [12]; its factored form ``P = Bᵀ H B + diag(d)``,
    ``q = Bᵀ (g + H w0)`` (B [6, 12] the masked B^F, H [6, 6] projected, d [12], g [6],
    w0 = v + B^0 [6]; solvers refine residuals with it); r [12]; rows: Gf [R, 3],
    hf [R] per foot, on [4] feet whose rows hold, var_mask [12] free variables; mu, fz_max;
    finite (inputs all finite), projected (H̃ ≠ ½(H + Hᵀ)); faces (static)."""

    P: jax.Array
    q: jax.Array
    B: jax.Array
    H: jax.Array
    d: jax.Array
    g: jax.Array
    w0: jax.Array
    r: jax.Array
    Gf: jax.Array
    hf: jax.Array
    on: jax.Array
    var_mask: jax.Array
    mu: jax.Array
    fz_max: jax.Array
    finite: jax.Array
    projected: jax.Array

    @property
    def faces(self) -> int:
        return self.Gf.shape[0] - 2

    @property
    def row_mask(self) -> jax.Array:
        """[4R] rows that hold."""
        return jnp.repeat(self.on, self.Gf.shape[0])

    def dense_rows(self) -> tuple[jax.Array, jax.Array]:
        """G [4R, 12], h [4R] of all four feet (for solvers that take G)."""
        return jnp.kron(jnp.eye(NFEET, dtype=self.Gf.dtype), self.Gf), jnp.tile(self.hf, NFEET)


class Inputs(NamedTuple):
    """The differentiable inputs: g [6], H [6, 6], v [6], com [3], foot_pos [4, 3], r [12]."""

    g: jax.Array
    H: jax.Array
    v: jax.Array
    com: jax.Array
    foot_pos: jax.Array
    r: jax.Array


def physical(params: ForceQPParams, dtype) -> tuple:
    """(mass, inertia [3, 3], dt, mu, fz_max) of ``params`` as arrays of ``dtype``."""
    return tuple(jnp.asarray(getattr(params, k), dtype)
                 for k in ("mass", "inertia", "dt", "mu", "fz_max"))


def sanitise(x: Inputs) -> tuple[jax.Array, Inputs]:
    """(finite, inputs with non-finite ones replaced by a harmless instance). The test is
    one sum of ``x·0`` (0 for finite x, NaN for NaN/inf), where-guarded so that neither
    values nor derivatives become NaN."""
    finite = vsum(jnp.concatenate([jnp.ravel(a) for a in x]) * 0.0) == 0.0
    fill = Inputs(0.0, jnp.eye(6, dtype=x.H.dtype), 0.0, 0.0, 0.0, 1.0)
    return finite, Inputs(*(jnp.where(finite, a, f) for a, f in zip(x, fill, strict=True)))


def input_matrix(com, foot_pos, mass, inertia_inv, dt):
    """:func:`vnqp.dynamics.velocity_input_matrix` (B_F [6, 12], B_0 [6]) in elementwise
    form (``I⁻¹ [a]ₓ`` column by column, no 3×3 ``dot``s); equal up to round-off."""
    a = foot_pos - com
    i = inertia_inv
    cols = [a[:, 2, None] * i[None, :, 1] - a[:, 1, None] * i[None, :, 2],  # I⁻¹ (a × e_x)
            a[:, 0, None] * i[None, :, 2] - a[:, 2, None] * i[None, :, 0],
            a[:, 1, None] * i[None, :, 0] - a[:, 0, None] * i[None, :, 1]]
    ang = jnp.stack(cols, axis=2).transpose(1, 0, 2).reshape(3, NV)
    lin = jnp.tile(jnp.eye(3, dtype=com.dtype) / mass, (1, NFEET))
    b_0 = jnp.zeros(6, com.dtype).at[2].set(-GRAVITY)
    return dt * jnp.concatenate([lin, ang], axis=0), dt * b_0


def build(x: Inputs, contact, phys, floor, faces: int = 4, constrained: bool = True,
          elementwise: bool = True) -> ForceQP:
    """The problem from raw inputs (non-finite ones sanitised; ``H`` symmetrised and, where
    ``½(H + Hᵀ) − floor·I`` is not PD, projected by Jacobi rotations): no LAPACK call, so it
    fuses into a solver's kernel. contact [4] bool; phys from :func:`physical`;
    ``elementwise``: B^F and P from unrolled elementwise products (else from ``dot``s and
    multiply-reduces; the same values up to round-off)."""
    finite, (g, H, v, com, foot_pos, r) = sanitise(x)
    A = 0.5 * (H + H.T)
    pd = linalg.positive_definite(A, floor)
    hp = project_psd_jacobi(A, floor, skip=pd)
    mass, inertia, dt, mu, fz_max = phys
    dtype = g.dtype
    b_matrix = input_matrix if elementwise else velocity_input_matrix
    b_f, b_0 = b_matrix(com, foot_pos, mass, inv3(inertia), dt)
    var_mask = jnp.repeat(contact, 3)
    b_f = b_f * var_mask[None, :].astype(dtype)
    P = matmul(b_f.T, matmul(hp, b_f, elementwise), elementwise) + jnp.diag(r)
    P = jnp.where(var_mask[:, None] & var_mask[None, :], P, jnp.eye(NV, dtype=dtype))
    P = 0.5 * (P + P.T)
    w0 = v + b_0
    q = b_f.T @ (g + hp @ w0)
    Gf, hf = foot_rows(mu, fz_max, faces, dtype)
    d = jnp.where(var_mask, r, 1.0)
    on = contact & constrained
    return ForceQP(P, q, b_f, hp, d, g, w0, r, Gf, hf, on, var_mask, mu, fz_max, finite, ~pd)


def objective(forces, g, H, w0, B, r):
    """gᵀv' + ½v'ᵀ H v' + ½Fᵀdiag(r)F with v' = w0 + B F; forces [12] -> scalar."""
    vn = w0 + B @ forces
    return vdot(g, vn) + 0.5 * vdot(vn, H @ vn) + 0.5 * vdot(r * forces, forces)


def clip_to_cone(x, qp: ForceQP):
    """Round-off clean-up: each constrained foot moved into its pyramid (by at most the
    violation): F_z clipped to [0, fz_max], then the 4-face pyramid's F_x, F_y clipped, a
    finer one's (F_x, F_y) scaled."""
    f = x.reshape(NFEET, 3)
    mu, fz = qp.mu, jnp.clip(f[:, 2], 0.0, qp.fz_max)
    if qp.faces == 4:
        fxy = jnp.clip(f[:, :2], -(mu * fz)[:, None], (mu * fz)[:, None])
    else:
        d = qp.Gf[:-2, :2]  # [faces, 2] the faces' directions
        worst = vmax(f[:, None, 0] * d[None, :, 0] + f[:, None, 1] * d[None, :, 1], 1)
        fxy = f[:, :2] * jnp.minimum(1.0, mu * fz / jnp.maximum(worst, 1e-30))[:, None]
    out = jnp.concatenate([fxy, fz[:, None]], axis=1)
    return jnp.where(qp.on[:, None], out, f).ravel()


def finish(qp: ForceQP, sol: QPSolution) -> ForceQPResult:
    """The result from a solver's solution: forces cleaned (clipped, zero for swing feet and
    non-finite input), violation, status bits, objective, active rows."""
    forces = clip_to_cone(sol.x, qp)
    forces = jnp.where(qp.finite & qp.var_mask, forces, 0.0)
    viol = linalg.rows_apply(qp.Gf, forces) - jnp.tile(qp.hf, NFEET)
    viol = vmax(jnp.where(qp.row_mask, viol, 0.0))
    status = sol.status | jnp.where(qp.projected, int(QPStatus.H_PROJECTED), 0)
    status = jnp.where(vany(qp.var_mask), status, int(QPStatus.NO_CONTACT))
    status = jnp.where(qp.finite, status, int(QPStatus.NONFINITE_INPUT)).astype(jnp.int32)
    violation = jnp.where(qp.finite, jnp.maximum(viol, 0.0), 0.0).astype(qp.g.dtype)
    obj = objective(forces, qp.g, qp.H, qp.w0, qp.B, qp.r)
    active = sol.active & qp.row_mask & qp.finite
    return ForceQPResult(forces, status, violation, sol.iterations, obj, active)
