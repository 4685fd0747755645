"""PNG plots of closed-loop runs (Figs. 8-11, 14-15) and sweeps (Fig. 12b, 12c)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from flexjax.files import atomic_write  # noqa: E402


def plot_walk(tr: dict, out_dir, title: str, cop_margins=(0.06, 0.06, 0.04, 0.04)) -> list:
    """Write walk_xy.png (CoM/CoP/footholds in the plane, Figs. 8-9) and walk_time.png (Figs. 10-11)."""
    paths = []
    fig, ax = plt.subplots(figsize=(10, 4))
    for f in tr["footholds_m"]:
        ax.add_patch(plt.Rectangle((f[0] - cop_margins[0], f[1] - cop_margins[2]), cop_margins[0] + cop_margins[1],
                                   cop_margins[2] + cop_margins[3], fill=False, color="0.5"))
    ax.plot(tr["cop_m"][:, 0], tr["cop_m"][:, 1], "r-", lw=1, label="CoP")
    ax.plot(tr["com_m"][:, 0], tr["com_m"][:, 1], "b-", lw=2, label="CoM")
    if "push_index" in tr and tr["push_index"] >= 0:
        i = int(tr["push_index"])
        ax.plot(*tr["com_m"][i], "k*", ms=12, label="push")
    ax.set_xlabel("x [m]"); ax.set_ylabel("y [m]"); ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(title); ax.legend(loc="best")
    p = f"{out_dir}/walk_xy.png"; fig.tight_layout(); save(fig, p); plt.close(fig); paths.append(p)

    fig, axs = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    t = tr["t_s"]
    for a, lab in enumerate("xy"):
        axs[0].plot(t, tr["com_m"][:, a], label=f"CoM {lab}")
        axs[0].plot(t, tr["cop_m"][:, a], "--", label=f"CoP {lab}")
        axs[1].plot(t, tr["com_vel_mps"][:, a], label=f"CoM velocity {lab}")
    axs[0].set_ylabel("position [m]"); axs[0].legend(ncol=4, fontsize=8)
    axs[1].set_ylabel("velocity [m/s]"); axs[1].legend(fontsize=8)
    axs[2].step(t, tr["planned_step_duration_s"], where="post", label="planned step duration")
    starts = np.concatenate([[0.0], np.cumsum(tr["step_durations_s"])[:-1]])
    axs[2].bar(starts, tr["step_durations_s"], width=tr["step_durations_s"], align="edge", alpha=0.3, label="realised steps")
    if float(tr.get("fall_time_s", -1.0)) >= 0:  # the state is frozen from the fall on
        for ax in axs:
            ax.axvspan(float(tr["fall_time_s"]), float(t[-1]), color="0.85", zorder=0)
        axs[0].text(float(tr["fall_time_s"]), axs[0].get_ylim()[1], " fallen (capture point outside the viable region)",
                    va="top", fontsize=8)
    axs[2].set_ylabel("step duration [s]"); axs[2].set_xlabel("t [s]"); axs[2].legend(fontsize=8)
    axs[0].set_title(title)
    p = f"{out_dir}/walk_time.png"; fig.tight_layout(); save(fig, p); plt.close(fig); paths.append(p)
    return paths


def plot_sweep(rows: list, out_dir) -> list:
    """sweep_polar.png (max recoverable push per direction with the capture limit, and each method's
    own step-timing limit where it is tighter, Fig. 12b) and
    sweep_recovery_time.png (Fig. 12c)."""
    methods = sorted({r["method"] for r in rows})
    paths = []
    fig = plt.figure(figsize=(7, 5))
    ax = fig.add_subplot(111, projection="polar")
    limit_drawn = False
    for m in methods:
        rs = sorted([r for r in rows if r["method"] == m], key=lambda r: r["direction_deg"])
        th = np.deg2rad([r["direction_deg"] for r in rs])
        (line,) = ax.plot(th, [r["max_push_mps"] for r in rs], "o-", ms=3, label=m)
        if not limit_drawn:
            ax.plot(th, [r["capture_limit_mps"] for r in rs], "k--", lw=1, label="capturability limit")
            limit_drawn = True
        own = [r["timing_limit_mps"] for r in rs]
        if not np.allclose(own, [r["capture_limit_mps"] for r in rs]):  # fixed timing: steps no sooner than t_step
            ax.plot(th, own, ":", color=line.get_color(), lw=1.2, label=f"limit with {m} timing")
    ax.set_thetamin(0); ax.set_thetamax(180)
    ax.yaxis.set_major_locator(plt.MaxNLocator(4))  # fewer radial labels: they share the 0 deg baseline
    ax.set_title("max recoverable push [m/s] (90 deg = +x, 0 deg = -y)")
    ax.legend(loc="lower left", bbox_to_anchor=(-0.1, -0.25), ncol=3, fontsize=8)
    p = f"{out_dir}/sweep_polar.png"; fig.tight_layout(); save(fig, p); plt.close(fig); paths.append(p)

    fig, ax = plt.subplots(figsize=(7, 4))
    for m in methods:
        rs = sorted([r for r in rows if r["method"] == m], key=lambda r: r["direction_deg"])
        ax.plot([r["direction_deg"] for r in rs], [r["recovery_time_common_s"] for r in rs], "o-", ms=3, label=m)
    ax.set_xlabel("push direction [deg]"); ax.set_ylabel("recovery time [s]")
    ax.set_title("recovery time at the common recoverable push (min over methods)")
    ax.legend()
    p = f"{out_dir}/sweep_recovery_time.png"; fig.tight_layout(); save(fig, p); plt.close(fig); paths.append(p)
    return paths


def plot_replay(tr: dict, ref: dict, summary: dict, tol_mps: float, out_dir, title: str) -> str:
    """replay_velocity.png: a pushed run's CoM velocity against its unpushed reference's (x, y),
    and the distance of their averages (`recovery.velocity_deviation`) against the tolerance over
    the window, with the push, the window's end and the first failed sample marked. tr, ref:
    `trajectory.npz` arrays (`cli.trajectory_arrays`; tr with "deviation_mps")."""
    fig, axs = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    t = tr["t_s"]
    for a, lab in enumerate("xy"):
        axs[a].plot(ref["t_s"], ref["com_vel_mps"][:, a], "k-", lw=1, label="unpushed")
        axs[a].plot(t, tr["com_vel_mps"][:, a], "b-", lw=1.5, label="pushed")
        axs[a].set_ylabel(f"CoM velocity {lab} [m/s]")
    axs[2].plot(t, tr["deviation_mps"], "b-", label="|averaged velocity - unpushed|")
    axs[2].axhline(tol_mps, color="r", ls="--", lw=1, label=f"tolerance {tol_mps:g} m/s")
    axs[2].set_ylabel("deviation [m/s]"); axs[2].set_xlabel("t [s]")
    for ax in axs:
        if summary["push_time_s"] is not None:  # None: the unpushed run never reached the push step
            ax.axvline(summary["push_time_s"], color="k", ls=":", lw=1)
            ax.axvline(summary["window_end_time_s"], color="0.5", ls="--", lw=1)
        if summary["failure"]:
            ax.axvline(summary["failure"]["t_s"], color="r", lw=1)
    if summary["failure"]:
        axs[0].text(summary["failure"]["t_s"], axs[0].get_ylim()[1], " " + ", ".join(summary["failure"]["reasons"]),
                    va="top", fontsize=8, color="r")
    rt = summary["recovery_time_s"]
    verdict = f"recovered in {rt:.3g} s" if summary["recovered"] else "not recovered"
    axs[0].set_title(f"{title}: {verdict} (push: dotted, window end: dashed)")
    axs[0].legend(fontsize=8); axs[2].legend(fontsize=8)
    p = f"{out_dir}/replay_velocity.png"; fig.tight_layout(); save(fig, p); plt.close(fig)
    return p


def save(fig, path):
    """Save `fig` as a PNG at `path` atomically (an interrupted run leaves no truncated plot)."""
    atomic_write(path, lambda f: fig.savefig(f, format="png", dpi=110), "wb")
