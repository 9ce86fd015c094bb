"""The plan figure (the only numerical-side module that imports matplotlib, called by the CLI):
sky plot with the keyhole, joint angles (reference and plan), rates against limits, and the
pointing error of the plan and each baseline."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def plot_plan(plan, path: Path, title: str = "") -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(13, 8))
    sky = fig.add_subplot(2, 2, 1, projection="polar")
    u = plan.los_enu
    az = np.arctan2(u[:, 0], u[:, 1])
    zen = 90.0 - np.degrees(np.arcsin(np.clip(u[:, 2], -1, 1)))
    b = plan.mount.forward(plan.q_deg)
    baz = np.arctan2(b[:, 0], b[:, 1])
    bzen = 90.0 - np.degrees(np.arcsin(np.clip(b[:, 2], -1, 1)))
    sky.set_theta_zero_location("N")
    sky.set_theta_direction(-1)
    sky.plot(az, zen, "k-", lw=1.5, label="satellite")
    sky.plot(baz, bzen, "r--", lw=1, label="plan boresight")
    for w in plan.windows:
        sel = (plan.t_s >= w.start_s) & (plan.t_s <= w.end_s)
        sky.plot(az[sel], zen[sel], color="orange", lw=4, alpha=0.4)
    sky.set_rlim(0, 90)
    sky.set_title("sky (zenith at centre); keyhole windows in orange", fontsize=9)
    sky.legend(loc="lower left", fontsize=7)

    ax1 = fig.add_subplot(2, 2, 2)
    for i, name in enumerate(plan.mount.axis_names):
        ax1.plot(plan.t_s, plan.reference_q_deg[:, i], ":", label=f"{name} reference")
        ax1.plot(plan.t_s, plan.q_deg[:, i], label=f"{name} plan")
    ax1.set(xlabel="s from AOS", ylabel="deg", title="joint angles")
    ax1.legend(fontsize=7)

    ax2 = fig.add_subplot(2, 2, 3)
    for i, axl in enumerate(plan.mount.axes):
        line, = ax2.plot(plan.t_s, plan.rate_deg_s[:, i], label=f"{axl.name} rate")
        ax2.axhline(axl.max_rate_deg_s, color=line.get_color(), ls=":", lw=0.8)
        ax2.axhline(-axl.max_rate_deg_s, color=line.get_color(), ls=":", lw=0.8)
    ax2.set(xlabel="s from AOS", ylabel="deg/s", title="plan rates and their limits")
    ax2.legend(fontsize=7)

    ax3 = fig.add_subplot(2, 2, 4)
    ax3.semilogy(plan.t_s, np.maximum(plan.error_deg, 1e-6), "k", lw=1.5, label="plan")
    for name, bl in plan.baselines.items():
        ax3.semilogy(bl.t_s, np.maximum(bl.error_deg, 1e-6), lw=0.8, label=name)
    ax3.axhline(plan.options.tolerance_deg, color="r", ls=":", lw=0.8, label="tolerance")
    ax3.set(xlabel="s from AOS", ylabel="deg", title="pointing error", ylim=(1e-4, 180))
    ax3.legend(fontsize=7)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
