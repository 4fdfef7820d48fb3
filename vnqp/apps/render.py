"""GIF of a rollout from logged ``qpos`` with MuJoCo's offscreen renderer.

MuJoCo picks its OpenGL backend from ``MUJOCO_GL`` when ``mujoco`` is first imported
(``egl``: a GPU with EGL drivers; ``osmesa``: software rendering, Debian package
``libosmesa6``; ``glfw``: needs a display). vnqp imports MuJoCo early, so rendering runs in a
subprocess (``python -m vnqp.apps.render IN.npz OUT.gif``) with a backend that works:
``MUJOCO_GL`` if set, else the first of ``egl``, ``osmesa`` that can make a context
(:func:`gl_backend`, probed once per process). Without any, :func:`render_log` prints why
and returns ``None``; the evaluation goes on.

For the centroidal simulator there is no whole-body state: :func:`qpos_from_centroidal`
places the base from the CoM and roll/pitch/yaw with the legs at the standing pose (the
feet slide with the base; it shows the body motion only).
"""

import functools
import os
import subprocess
import sys
import tempfile

import numpy as np

BACKENDS = ("egl", "osmesa")
_PROBE = ("import mujoco; m = mujoco.MjModel.from_xml_string('<mujoco/>'); "
          "r = mujoco.Renderer(m, 16, 16); r.render(); r.close()")


@functools.cache
def gl_backend() -> tuple[str | None, str]:
    """(a working ``MUJOCO_GL`` value or None, what was tried and why it failed)."""
    tried = []
    env_gl = os.environ.get("MUJOCO_GL")
    for gl in [env_gl] if env_gl else BACKENDS:
        env = dict(os.environ, MUJOCO_GL=gl)
        if gl == "osmesa":
            env.setdefault("PYOPENGL_PLATFORM", "osmesa")
        try:
            out = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True,
                                 text=True, timeout=120)
        except subprocess.TimeoutExpired:
            tried.append(f"{gl}: timed out")
            continue
        if out.returncode == 0:
            return gl, ""
        last = (out.stderr.strip().splitlines() or ["?"])[-1]
        tried.append(f"{gl}: {last[:200]}")
    return None, "; ".join(tried)


def _rpy_to_quat(rpy: np.ndarray) -> np.ndarray:
    """[T, 3] roll/pitch/yaw (R = Rz Ry Rx) -> [T, 4] quaternion (w, x, y, z)."""
    r, p, y = (rpy[:, i] / 2 for i in range(3))
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.stack([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy], axis=-1)


def _quat_to_mat(q: np.ndarray) -> np.ndarray:
    w, x, y, z = (q[:, i] for i in range(4))
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], axis=-2)


def qpos_from_centroidal(x: np.ndarray, robot: str = "solo12") -> np.ndarray:
    """x [T, 12] centroidal states -> qpos [T, 19] of ``robot``: base placed so the
    whole-body CoM (legs at the standing pose) is at c with orientation α; joints at the
    standing keyframe."""
    from vnqp.robot import robot_constants

    robot = robot_constants(robot)
    x = np.asarray(x, np.float64)
    quat = _rpy_to_quat(x[:, 3:6])
    offset = _quat_to_mat(quat) @ np.asarray(robot.com_offset)
    qpos = np.tile(np.asarray(robot.qpos_standing, np.float64), (len(x), 1))
    qpos[:, 0:3] = x[:, 0:3] - offset
    qpos[:, 3:7] = quat
    return qpos


def load_render_model(obstacles=(), robot: str = "solo12"):
    """``robot``'s committed MjModel, with boxes ``(x, y, sx, sy, height)`` on the floor."""
    import mujoco

    from vnqp.robot import robot_spec

    spec = mujoco.MjSpec.from_file(str(robot_spec(robot).mjcf))
    for i, (x, y, sx, sy, h) in enumerate(obstacles):
        spec.worldbody.add_geom(name=f"render_obstacle{i}", type=mujoco.mjtGeom.mjGEOM_BOX,
                                pos=[x, y, h / 2], size=[sx / 2, sy / 2, h / 2],
                                rgba=[0.6, 0.4, 0.3, 1], contype=0, conaffinity=0)
    return spec.compile()


def render_frames(qpos: np.ndarray, *, obstacles=(), width: int = 320, height: int = 240,
                  distance: float = 0.9, azimuth: float = 120.0, elevation: float = -20.0,
                  robot: str = "solo12") -> list[np.ndarray]:
    """RGB frames [height, width, 3] uint8 of qpos [T, nq], camera following the base.
    Needs a working GL backend in this process (``MUJOCO_GL`` set before importing mujoco)."""
    import mujoco

    model = load_render_model(obstacles, robot)
    data = mujoco.MjData(model)
    cam = mujoco.MjvCamera()
    cam.distance, cam.azimuth, cam.elevation = distance, azimuth, elevation
    frames = []
    with mujoco.Renderer(model, height, width) as r:
        for q in np.asarray(qpos, np.float64):
            data.qpos[:] = q
            mujoco.mj_forward(model, data)
            cam.lookat[:] = [q[0], q[1], 0.15]
            r.update_scene(data, camera=cam)
            frames.append(r.render().copy())
    return frames


def write_gif(frames, path: str, fps: float) -> None:
    from PIL import Image

    images = [Image.fromarray(f) for f in frames]
    images[0].save(path, save_all=True, append_images=images[1:], loop=0,
                   duration=int(round(1000 / fps)), optimize=False)


def render_gif(qpos: np.ndarray, path: str, *, dt: float, fps: float = 25, obstacles=(),
               width: int = 320, height: int = 240, robot: str = "solo12") -> str | None:
    """Write a GIF of qpos [T, nq] sampled every ``dt`` s at ``fps`` frames per second, in a
    subprocess with a working GL backend. Returns ``path``, or None (printing why) when no
    backend works."""
    gl, why = gl_backend()
    if gl is None:
        print(f"[render] skipped {path}: no OpenGL backend for MuJoCo's offscreen renderer "
              f"({why}). Install libosmesa6 (MUJOCO_GL=osmesa) or use a GPU with EGL.")
        return None
    stride = max(1, int(round(1.0 / (fps * dt))))
    qpos = np.asarray(qpos)[::stride]
    env = dict(os.environ, MUJOCO_GL=gl)
    if gl == "osmesa":
        env.setdefault("PYOPENGL_PLATFORM", "osmesa")
    with tempfile.TemporaryDirectory(prefix="vnqp_render_") as tmp:
        src = os.path.join(tmp, "qpos.npz")
        np.savez(src, qpos=qpos, obstacles=np.asarray(obstacles, np.float64).reshape(-1, 5),
                 fps=1.0 / (stride * dt), size=np.asarray([width, height]), robot=robot)
        out = subprocess.run([sys.executable, "-m", "vnqp.apps.render", src, path], env=env,
                             capture_output=True, text=True, timeout=1800)
    if out.returncode != 0:
        print(f"[render] failed for {path} with MUJOCO_GL={gl}: {out.stderr[-1500:]}")
        return None
    return path


def render_log(log, cfg, path: str, obstacles=()) -> str | None:
    """GIF of robot ``cfg.eval.render_robot`` of an evaluation log (``vnqp.apps.evaluate``):
    its logged qpos (MJX) or the base pose from the centroidal state. Returns the file
    name (relative to its directory) or None when skipped. ``obstacles``: boxes
    ``(x, y, sx, sy, height)`` to draw."""
    ev = cfg.eval
    i = ev.render_robot
    if i >= log.x.shape[0]:
        print(f"[render] skipped: eval.render_robot={i} is not among the {log.x.shape[0]} "
              "logged robots (raise eval.plot_robots)")
        return None
    robot = cfg.ocp.robot
    qpos = log.qpos[i] if log.qpos is not None else qpos_from_centroidal(log.x[i], robot)
    done = render_gif(qpos, path, dt=ev.log_every / ev.controller.control_hz, fps=ev.render_fps,
                      obstacles=obstacles, robot=robot)
    return None if done is None else os.path.basename(done)


def _main(argv) -> None:
    src, dst = argv
    d = np.load(src)
    width, height = (int(v) for v in d["size"])
    frames = render_frames(d["qpos"], obstacles=[tuple(o) for o in d["obstacles"]],
                           width=width, height=height, robot=str(d["robot"]))
    write_gif(frames, dst, float(d["fps"]))


if __name__ == "__main__":
    _main(sys.argv[1:])
