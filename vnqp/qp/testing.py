"""Random force-QP instances and a KKT-certified float64 reference (tests and benchmarks).

The reference takes an active set from OSQP (or any solver), solves the equality KKT system
on it exactly in float64 numpy, checks primal feasibility and the multiplier signs, and
repairs the active set (add the most violated row / drop the most negative multiplier) until
the point is certified. Apex feet (F_i = 0) are handled as in :mod:`vnqp.qp.interior_point`.
The rows are written out here again in numpy on purpose: the reference shares no code with
what it checks.
Only numpy/scipy/osqp maths here; nothing on the jitted path imports this module.
"""

from typing import NamedTuple

import numpy as np

from vnqp.ocp.config import OCPConfig
from vnqp.robot import FRICTION, GRAVITY, solo12_constants

MASS = solo12_constants().mass  # ForceQPParams' defaults: Solo12's mass, inertia, μ
MU = FRICTION
INERTIA = np.asarray(solo12_constants().inertia)
NOMINAL_FEET = np.array([[0.19, 0.15, 0.0], [0.19, -0.15, 0.0], [-0.19, 0.15, 0.0],
                         [-0.19, -0.15, 0.0]])
_OCP = OCPConfig()  # ForceQPParams' defaults: the OCP's knot interval, force bound, weight
COM_HEIGHT = _OCP.com_height
DT = _OCP.dt
FZ_MAX = _OCP.fz_max
R = _OCP.r


class Instances(NamedTuple):
    """A batch of inputs: g [N, 6], H [N, 6, 6], v [N, 6], com [N, 3], foot_pos [N, 4, 3],
    contact [N, 4] bool."""

    g: np.ndarray
    H: np.ndarray
    v: np.ndarray
    com: np.ndarray
    foot_pos: np.ndarray
    contact: np.ndarray

    def arrays(self, i: int | None = None) -> list[np.ndarray]:
        """The fields in ``solve_force_qp``'s argument order: the batch, or instance ``i``."""
        return [a if i is None else a[i] for a in self]


def velocity_matrix_np(com, foot_pos, mass=MASS, inertia=INERTIA, dt=DT):
    """B_F [6, 12], B_0 [6] in float64 numpy (independent of the JAX code)."""
    inv = np.linalg.inv(inertia)
    cols = []
    for r in foot_pos:
        a = r - com
        skew = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
        cols.append(np.vstack([np.eye(3) / mass, inv @ skew]))
    return dt * np.hstack(cols), dt * np.array([0, 0, -GRAVITY, 0, 0, 0])


def random_instances(n: int, seed: int = 0, dtype=np.float64, h_decades: float = 4.0) -> Instances:
    """``n`` random instances: PD H (eigenvalues log-uniform in [1, 10**h_decades], random basis),
    feet within ±4 cm of nominal, 2–4 feet in contact, and g = −H v* with a target v*
    reached by forces that often leave the pyramid or exceed fz_max."""
    rng = np.random.default_rng(seed)
    out = {k: [] for k in Instances._fields}
    for _ in range(n):
        com = np.array([*rng.uniform(-0.02, 0.02, 2), COM_HEIGHT + rng.uniform(-0.02, 0.02)])
        feet = NOMINAL_FEET.copy()
        feet[:, :2] += com[:2] + rng.uniform(-0.04, 0.04, (4, 2))
        k = rng.integers(2, 5)
        contact = np.zeros(4, bool)
        contact[rng.choice(4, k, replace=False)] = True
        q_, _ = np.linalg.qr(rng.normal(size=(6, 6)))
        H = (q_ * 10.0 ** rng.uniform(0, h_decades, 6)) @ q_.T
        v = np.concatenate([rng.uniform(-0.3, 0.3, 3), rng.uniform(-0.5, 0.5, 3)])
        b_f, b_0 = velocity_matrix_np(com, feet)
        f_star = np.stack([rng.normal(0, 6, 4), rng.normal(0, 6, 4), rng.uniform(-8, 40, 4)], 1)
        f_star *= contact[:, None]
        v_star = v + b_f @ f_star.ravel() + b_0 + rng.normal(0, 0.005, 6)
        g = -H @ v_star
        for key, val in zip(Instances._fields, (g, H, v, com, feet, contact), strict=True):
            out[key].append(val)
    arrs = {k: np.stack(vs) for k, vs in out.items()}
    return Instances(**{k: (a if k == "contact" else a.astype(dtype)) for k, a in arrs.items()})


def control_sequence(n_steps: int, seed: int = 0, dtype=np.float64,
                     h_decades: float = 4.0) -> Instances:
    """``n_steps`` instances that drift slowly, as at successive control steps: every field
    interpolated linearly between two :func:`random_instances` (convex in H, so H stays PD),
    the first one's contact pattern throughout."""
    a, b = (Instances(*(x[i] for x in random_instances(2, seed, np.float64, h_decades)))
            for i in (0, 1))
    s = np.linspace(0.0, 1.0, n_steps)
    out = {}
    for k in Instances._fields:
        x0, x1 = getattr(a, k), getattr(b, k)
        if k == "contact":
            out[k] = np.broadcast_to(x0, (n_steps, 4)).copy()
        else:
            w = s.reshape((-1,) + (1,) * x0.ndim)
            out[k] = ((1 - w) * x0 + w * x1).astype(dtype)
    return Instances(**out)


def qp_data_np(inst: Instances, i: int, r=R, mu=MU, fz_max=FZ_MAX):
    """Dense float64 QP of instance ``i`` (PD H assumed): P, q, G, h, row_mask, B_F, B_0."""
    g, H, v = (np.asarray(a[i], np.float64) for a in (inst.g, inst.H, inst.v))
    com, feet = np.asarray(inst.com[i], np.float64), np.asarray(inst.foot_pos[i], np.float64)
    contact = np.asarray(inst.contact[i], bool)
    H = 0.5 * (H + H.T)
    b_f, b_0 = velocity_matrix_np(com, feet)
    vm = np.repeat(contact, 3)
    b_f = b_f * vm[None, :]
    P = b_f.T @ H @ b_f + np.diag(np.broadcast_to(r, (12,)))
    P = np.where(vm[:, None] & vm[None, :], P, np.eye(12))
    q = b_f.T @ (g + H @ (v + b_0))
    foot = np.array([[1, 0, -mu], [-1, 0, -mu], [0, 1, -mu], [0, -1, -mu], [0, 0, -1],
                     [0, 0, 1.0]])
    G = np.kron(np.eye(4), foot)
    h = np.tile([0, 0, 0, 0, 0, fz_max], 4).astype(float)
    return P, q, G, h, np.repeat(contact, 6), b_f, b_0


def _eq_kkt(P, q, G, h, active):
    a = np.flatnonzero(active)
    n = P.shape[0]
    K = np.zeros((n + a.size, n + a.size))
    K[:n, :n] = P
    K[n:, :n] = G[a]
    K[:n, n:] = G[a].T
    sol = np.linalg.solve(K, np.concatenate([-q, h[a]]))
    lam = np.zeros(G.shape[0])
    lam[a] = sol[n:]
    return sol[:n], lam


def _normalise(active, row_mask):
    act = (active & row_mask).reshape(4, 6).copy()
    apex = (act[:, 0] & act[:, 1]) | (act[:, 2] & act[:, 3]) | act[:, 4]
    act[apex] = [True, False, True, False, True, False]
    return act.ravel() & row_mask, apex


def kkt_reference(P, q, G, h, row_mask, mu=MU, x_guess=None, tol=1e-9, max_repair=30):
    """KKT-certified solution (float64). Returns (x [12], certified bool, active [24]).

    The initial active set comes from ``x_guess`` (rows with slack < 1e-5, apex feet with
    |F| < 1e-4); then the equality KKT is solved exactly and the set repaired until primal
    feasibility and multiplier signs hold to ``tol`` (scaled).
    """
    if x_guess is None:
        x_guess = np.linalg.solve(P, -q)
    slack = h - G @ x_guess
    active = (slack < 1e-5) & row_mask
    f = x_guess.reshape(4, 3)
    apex0 = np.linalg.norm(f, axis=1) < 1e-4
    active.reshape(4, 6)[apex0] = [True, False, True, False, True, False]
    dscale = 1 + np.abs(q).max()
    for _ in range(max_repair):
        active, apex = _normalise(active, row_mask)
        x, lam = _eq_kkt(P, q, G, h, active)
        viol = np.where(row_mask & ~active, G @ x - h, -np.inf)
        grad = (P @ x + q).reshape(4, 3)
        cone = grad[:, 2] - mu * (np.abs(grad[:, 0]) + np.abs(grad[:, 1]))
        on = row_mask.reshape(4, 6)[:, 0]
        lam_f = np.where(apex[:, None], 0.0, lam.reshape(4, 6)).ravel()
        worst_viol = viol.max()
        worst_lam = lam_f.min()
        worst_cone = np.where(apex & on, cone, np.inf).min()
        if worst_viol <= tol * (1 + FZ_MAX) and worst_lam >= -tol * dscale and \
                worst_cone >= -tol * dscale:
            return x, True, active
        # repair: fix the largest offence
        if worst_viol > tol * (1 + FZ_MAX) and worst_viol >= -min(worst_lam, worst_cone):
            active[int(np.argmax(viol))] = True
        elif worst_cone < worst_lam:
            foot = int(np.argmin(np.where(apex & on, cone, np.inf)))
            active.reshape(4, 6)[foot] = False  # leave the apex; violated faces come back
        else:
            active[int(np.argmin(lam_f))] = False
    return x, False, active


def triu_csc(P):
    """Upper triangle of P [n, n] as CSC with the full dense pattern (explicit zeros kept), so
    that OSQP's ``update(Px=...)`` works for every instance."""
    import scipy.sparse as sp

    n = P.shape[0]
    i, j = np.triu_indices(n)
    m = sp.coo_matrix((P[i, j] + 0.0, (i, j)), shape=(n, n)).tocsc()
    if m.nnz != i.size:  # scipy dropped zeros: rebuild with the pattern forced
        m = sp.csc_matrix((np.ones(i.size), (i, j)), shape=(n, n))
        m.data[:] = P[i[np.lexsort((i, j))], j[np.lexsort((i, j))]]
    return m


def osqp_solver(P, q, G, h, row_mask, eps=1e-9, polishing=True):
    """An OSQP object for one instance (swing rows unbounded): returns the solver."""
    import osqp
    import scipy.sparse as sp

    u = np.where(row_mask, h, np.inf)
    s = osqp.OSQP()
    s.setup(P=triu_csc(P), q=q, A=sp.csc_matrix(G), l=np.full(24, -np.inf), u=u,
            eps_abs=eps, eps_rel=eps, polishing=polishing, verbose=False, max_iter=100000)
    return s


def objective_np(inst: Instances, i: int, x, r=R):
    """Paper objective gᵀv' + ½v'ᵀHv' + ½r|F|² of instance ``i`` at forces x [12] (float64)."""
    g, H, v = (np.asarray(a[i], np.float64) for a in (inst.g, inst.H, inst.v))
    b_f, b_0 = velocity_matrix_np(np.asarray(inst.com[i], np.float64),
                                  np.asarray(inst.foot_pos[i], np.float64))
    vn = v + b_f @ x + b_0
    return g @ vn + 0.5 * vn @ (0.5 * (H + H.T)) @ vn + 0.5 * np.sum(r * x * x)


def reference_batch(inst: Instances, r=R, mu=MU, fz_max=FZ_MAX):
    """Certified references for all instances: (x [N, 12], certified [N], osqp_x [N, 12])."""
    xs, oks, raw = [], [], []
    for i in range(inst.g.shape[0]):
        P, q, G, h, rm, _, _ = qp_data_np(inst, i, r, mu, fz_max)
        s = osqp_solver(P, q, G, h, rm)
        xo = s.solve(raise_error=False).x
        x, ok, _ = kkt_reference(P, q, G, h, rm, mu, x_guess=xo)
        xs.append(x)
        oks.append(ok)
        raw.append(xo)
    return np.stack(xs), np.array(oks), np.stack(raw)
