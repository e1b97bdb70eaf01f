"""Figures for the notebooks: camera renderings and F/T plots (matplotlib, no global style)."""

from __future__ import annotations

import contextlib
import io
from collections.abc import Sequence

import matplotlib.pyplot as plt
import mujoco
import numpy as np

from .paper import FIG_8_GEAR_SUCCESS_BY_RATE_HZ, TABLE_I

__all__ = ["render_cameras", "show_images", "plot_compensation", "draw_tracking", "frames_html", "plot_grid_tables"]

_AXIS_COLORS = ("tab:red", "tab:green", "tab:blue")


def render_cameras(model: mujoco.MjModel, data: mujoco.MjData, cameras: Sequence[str], *,
                   width_px: int = 320, height_px: int = 240) -> list[np.ndarray]:
    """RGB images (height_px, width_px, 3) uint8 of the named cameras, in order.

    The renderer is closed before returning, since GL contexts are a scarce resource on CPU
    back ends (EGL/OSMesa).
    """
    renderer = mujoco.Renderer(model, height_px, width_px)
    try:
        images = []
        for name in cameras:
            if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, name) < 0:
                raise KeyError(f"model has no camera named {name!r}")
            renderer.update_scene(data, camera=name)
            images.append(renderer.render().copy())
        return images
    finally:
        renderer.close()


def show_images(images: Sequence[np.ndarray], titles: Sequence[str], *, width_in: float = 12.0):
    """A row of images with titles; returns the figure."""
    fig, axes = plt.subplots(1, len(images), figsize=(width_in, width_in / len(images) * 0.8))
    for ax, image, title in zip(np.atleast_1d(axes), images, titles):
        ax.imshow(image)
        ax.set_title(title)
        ax.axis("off")
    fig.tight_layout()
    return fig


def plot_compensation(times_s: np.ndarray, raw: np.ndarray, compensated: np.ndarray, *,
                      force_band_n: float | None = None, torque_band_nm: float | None = None,
                      shaded: Sequence[tuple[float, float]] = (), title: str = ""):
    """The paper's Fig. 4 layout: force (top) and torque (bottom), raw (left) vs compensated (right).

    Args:
        times_s: (N,); raw, compensated: (N, 6) wrenches [N, Nm].
        force_band_n, torque_band_nm: draw +-band lines (the paper's +-1 N / +-0.15 Nm).
        shaded: (start_s, end_s) intervals to shade, e.g. the rests.
    """
    fig, axes = plt.subplots(2, 2, figsize=(12, 5.5), sharex=True, sharey="row")
    for col, (wrench, name) in enumerate(((raw, "raw"), (compensated, "compensated"))):
        for row, (offset, unit, band) in enumerate(((0, "N", force_band_n), (3, "Nm", torque_band_nm))):
            ax = axes[row, col]
            for k, color in enumerate(_AXIS_COLORS):
                label = ("F" if offset == 0 else "τ") + "xyz"[k]
                ax.plot(times_s, wrench[:, offset + k], color=color, lw=0.8, label=label)
            if band is not None:
                for sign in (-1, 1):
                    ax.axhline(sign * band, color="k", ls="--", lw=0.8)
            for start, end in shaded:
                ax.axvspan(start, end, color="0.9", zorder=0)
            ax.set_ylabel(f"{'force' if offset == 0 else 'torque'} [{unit}]")
            ax.grid(alpha=0.3)
            if row == 0:
                ax.set_title(name)
            if col == 1:
                ax.legend(loc="upper right", fontsize=8, ncol=3)
    for ax in axes[1]:
        ax.set_xlabel("time [s]")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


def draw_tracking(image: np.ndarray, detections: dict, K: np.ndarray, dist: np.ndarray,
                  poses: Sequence[np.ndarray] = (), axis_m: float = 0.04) -> np.ndarray:
    """Copy of an RGB image with detected marker corners (green, first corner red) and the
    axes of each (4, 4) pose T_cam_frame in ``poses`` (x red, y green, z blue)."""
    import cv2

    out = np.ascontiguousarray(image.copy())
    for marker_id, corners in detections.items():
        pts = np.round(corners).astype(int)
        cv2.polylines(out, [pts.reshape(-1, 1, 2)], True, (0, 200, 0), 1, cv2.LINE_AA)
        cv2.circle(out, tuple(pts[0]), 3, (220, 0, 0), -1)
        cv2.putText(out, str(marker_id), tuple(pts[0] + [4, -4]), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 120, 0), 1)
    for T in poses:
        rvec = cv2.Rodrigues(np.asarray(T)[:3, :3])[0]
        # OpenCV draws axes in BGR order; the image is RGB, so swap x and z colours back.
        bgr = cv2.cvtColor(out, cv2.COLOR_RGB2BGR)
        cv2.drawFrameAxes(bgr, K, dist, rvec, np.asarray(T)[:3, 3], axis_m, 2)
        out = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    return out


def frames_html(frames: dict[str, np.ndarray], *, scale_m: float = 0.05, boxes: dict | None = None) -> str:
    """A self-contained HTML page (meshcat) showing coordinate frames as RGB triads.

    Args:
        frames: name -> (4, 4) pose in a common frame, metres.
        boxes: optional name -> ((4, 4) pose, (3,) size in metres, 0xRRGGBB colour) boxes.

    The page needs no server or network to view; the meshcat server started to build it is
    shut down before returning.
    """
    import meshcat
    import meshcat.geometry as g

    with contextlib.redirect_stdout(io.StringIO()):  # it prints the URL of a server we shut down
        vis = meshcat.Visualizer()
    try:
        for name, T in frames.items():
            vis[f"frames/{name}"].set_object(g.triad(scale_m))
            vis[f"frames/{name}"].set_transform(np.asarray(T, dtype=np.float64))
        for name, (T, size, colour) in (boxes or {}).items():
            vis[f"boxes/{name}"].set_object(g.Box(list(size)), g.MeshLambertMaterial(color=colour, opacity=0.6))
            vis[f"boxes/{name}"].set_transform(np.asarray(T, dtype=np.float64))
        return vis.static_html()
    finally:
        server = getattr(vis.window, "server_proc", None)
        if server is not None:
            server.kill()
            server.wait()


def plot_grid_tables(tables: dict):
    """Table I, Fig. 7 and Fig. 8 of an experiment grid (``Grid.tables()``: DataFrames with
    ``task``, ``method``, ``success_rate``, ``ci95_low``, ``ci95_high``; Fig. 8's with
    ``ft_rate_hz``) as one figure of three panels, each rate with its Wilson 95 % interval, the
    paper's real-robot numbers beside them (black squares). Returns the figure."""
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.2), gridspec_kw={"width_ratios": [1.6, 1, 1]})

    def bars(ax, table, group: str, members: str) -> dict[str, float]:
        """Grouped bars; the offset of each member's bar from its group's centre."""
        groups = list(dict.fromkeys(table[group]))
        names = list(dict.fromkeys(table[members]))
        width = 0.8 / max(len(names), 1)
        offsets = {name: (j - (len(names) - 1) / 2) * width for j, name in enumerate(names)}
        for j, name in enumerate(names):
            rows = table[table[members] == name].set_index(group).reindex(groups)
            x = np.arange(len(groups)) + offsets[name]
            rate = rows["success_rate"].to_numpy(float)
            err = [rate - rows["ci95_low"].to_numpy(float), rows["ci95_high"].to_numpy(float) - rate]
            ax.bar(x, rate, width, yerr=err, capsize=3, color=f"C{j}", label=name)
        ax.set_xticks(range(len(groups)), groups, rotation=10)
        ax.set_ylim(0, 1.05)
        ax.set_ylabel("success rate (95 % CI)")
        ax.grid(alpha=0.3, axis="y")
        ax.legend(fontsize=7)
        return offsets

    table_i = tables["table_i"]
    if len(table_i):
        offsets = bars(axes[0], table_i, "task", "method")
        for k, task in enumerate(dict.fromkeys(table_i["task"])):
            for variant, value in TABLE_I.get(task, {}).items():
                if variant in offsets:  # over the variant's bar (its training seeds pooled)
                    axes[0].plot(k + offsets[variant], value, "ks", ms=6)
    axes[0].set_title("Table I (black: the paper's FMT and RGB-only)")
    if len(tables["fig_7"]):
        bars(axes[1], tables["fig_7"], "task", "method")
    axes[1].set_title("Fig. 7: ablations")
    fig_8 = tables["fig_8"]
    for j, task in enumerate(dict.fromkeys(fig_8["task"]) if len(fig_8) else ()):
        rows = fig_8[fig_8["task"] == task].sort_values("ft_rate_hz")
        rate = rows["success_rate"].to_numpy(float)
        axes[2].errorbar(rows["ft_rate_hz"], rate, yerr=[rate - rows["ci95_low"].to_numpy(float),
                                                         rows["ci95_high"].to_numpy(float) - rate],
                         fmt="o-", capsize=3, color=f"C{j}", label=task)
    axes[2].plot(list(FIG_8_GEAR_SUCCESS_BY_RATE_HZ), list(FIG_8_GEAR_SUCCESS_BY_RATE_HZ.values()), "ks",
                 label="paper, gear assembly")
    axes[2].set_xscale("log")
    axes[2].set_xticks([30, 60, 120, 200], ["30", "60", "120", "200"])
    axes[2].xaxis.set_minor_formatter(plt.NullFormatter())
    axes[2].set_xlabel("F/T rate [Hz]")
    axes[2].set_ylim(0, 1.05)
    axes[2].grid(alpha=0.3)
    axes[2].legend(fontsize=7)
    axes[2].set_title("Fig. 8: F/T rate")
    fig.tight_layout()
    return fig
