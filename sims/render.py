"""Pictures of one walk of the biped: a stick-figure animation and the robot against the LIP closed loop
(matplotlib, always), and MuJoCo's own renderer's frames where an OpenGL backend exists."""

from __future__ import annotations

import os

import numpy as np

from sims import robot

# the stick figure's chains, by body name: trunk to foot for each leg
_CHAIN = ("trunk", "{s}_hip_yaw", "{s}_shank", "{s}_ankle")


def _chains(model):
    import mujoco

    ids = {}
    for side in robot.SIDES:
        ids[side] = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, n.format(s=side)) for n in _CHAIN]
    return ids


def stick_figure(path: str, bodies: np.ndarray, t: np.ndarray, spec: robot.BipedSpec, model, every: int = 2,
                 fps: int = 10) -> str:
    """A GIF of the robot from the side (x-z) and from behind (y-z): bodies (K, nbody, 3) [m] at times t (K,)."""
    import matplotlib.pyplot as plt
    from matplotlib.animation import FuncAnimation, PillowWriter

    ids = _chains(model)
    fig, (side, back) = plt.subplots(1, 2, figsize=(9, 4.5), gridspec_kw={"width_ratios": [2, 1]})
    frames = range(0, len(t), every)
    half = spec.sole[0] / 2

    def draw(k):
        for ax, (h, name) in ((side, (0, "x")), (back, (1, "y"))):
            ax.clear()
            trunk = bodies[k, ids["left"][0]]
            for s, colour in (("left", "tab:blue"), ("right", "tab:red")):
                pts = bodies[k, ids[s]]
                ax.plot(pts[:, h], pts[:, 2], "-o", color=colour, ms=3, lw=2)
                ankle = pts[-1]
                sole = ankle[2] - spec.ankle_height
                if h == 0:
                    ax.plot([ankle[0] - half, ankle[0] + half], [sole, sole], color=colour, lw=3)
                else:
                    ax.plot([ankle[1] - spec.sole[1] / 2, ankle[1] + spec.sole[1] / 2], [sole, sole], color=colour, lw=3)
            top = trunk + np.array([0.0, 0.0, spec.trunk_size[2]])
            ax.plot([trunk[h], top[h]], [trunk[2], top[2]], color="k", lw=5)
            ax.axhline(0.0, color="0.5", lw=1)
            centre = trunk[h]
            ax.set_xlim(centre - (1.0 if h == 0 else 0.5), centre + (1.0 if h == 0 else 0.5))
            ax.set_ylim(-0.05, 1.6)
            ax.set_aspect("equal")
            ax.set_xlabel(f"{name} [m]")
        side.set_ylabel("z [m]")
        side.set_title(f"t = {t[k]:.2f} s")

    anim = FuncAnimation(fig, draw, frames=frames)
    anim.save(path, writer=PillowWriter(fps=fps))
    plt.close(fig)
    return path


def against_lip(path: str, robot_tr, body, lip_tr, push_time: float | None = None) -> str:
    """CoM, CoP and footholds of the robot (measured) against the LIP closed loop's, per axis over time."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    for a, ax in enumerate(axes):
        ax.plot(lip_tr.t, lip_tr.com[:, a], color="0.4", lw=2, label="LIP: CoM")
        ax.plot(lip_tr.t, lip_tr.cop[:, a], color="0.4", lw=1, ls="--", label="LIP: CoP")
        ax.plot(robot_tr.t, robot_tr.com[:, a], color="tab:blue", lw=1.5, label="robot: CoM (measured)")
        ax.plot(robot_tr.t, robot_tr.cop[:, a], color="tab:green", lw=1, ls="--", label="robot: planned CoP")
        ax.plot(robot_tr.t + (robot_tr.t[1] - robot_tr.t[0]), body.cop[:, a], color="tab:orange", lw=0.8,
                label="robot: measured CoP")
        ax.step(robot_tr.t, robot_tr.stance[:, a], where="post", color="tab:red", lw=0.8, label="robot: stance foot")
        if push_time is not None:
            ax.axvline(push_time, color="k", lw=0.8, ls=":")
        ax.set_ylabel(f"{'xy'[a]} [m]")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, ncol=3)
    axes[1].set_xlabel("t [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def mujoco_frames(out_dir: str, model, qpos: np.ndarray, every: int = 2, size=(480, 640)) -> str | None:
    """PNG frames of MuJoCo's renderer for qpos (K, nq) into out_dir/frames/, or None where no OpenGL backend
    can be made (set MUJOCO_GL=egl on a GPU machine, osmesa with libosmesa on a CPU)."""
    import mujoco

    try:
        renderer = mujoco.Renderer(model, height=size[0], width=size[1])
    except Exception:  # no OpenGL context of any kind
        return None
    import matplotlib.pyplot as plt

    d = mujoco.MjData(model)
    frames = os.path.join(out_dir, "frames")
    os.makedirs(frames, exist_ok=True)
    cam = mujoco.MjvCamera()
    cam.distance, cam.elevation, cam.azimuth = 3.0, -15.0, 120.0
    for n, k in enumerate(range(0, len(qpos), every)):
        d.qpos[:] = qpos[k]
        mujoco.mj_forward(model, d)
        cam.lookat[:] = [d.qpos[0], d.qpos[1], 0.7]
        renderer.update_scene(d, camera=cam)
        plt.imsave(os.path.join(frames, f"{n:04d}.png"), renderer.render())
    renderer.close()
    return frames
