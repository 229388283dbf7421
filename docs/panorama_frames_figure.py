"""Draws docs/images/panorama_frames.png: where each `--frame` puts the compass and the client's axes.

    .venv/bin/python docs/panorama_frames_figure.py [-o docs/images/panorama_frames.png]

One strip per frame of atmos_warp.cameras.PANORAMA_FRAMES (the only place the frames are
defined), as the lat-long map is laid out: the zenith at the top, the horizon in the middle,
columns from left to right. Each compass point is marked at its column with the client's world
axis that points there, and the sun of `--sun-zenith 40 --sun-azimuth 120` where it lands.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from atmos_warp.cameras import PANORAMA_FRAMES, direction_from_zenith_azimuth  # noqa: E402

SUN_ZENITH_DEG, SUN_AZIMUTH_DEG = 40.0, 120.0


def axis_name(frame, enu_direction) -> str:
    """The client's axis (with its sign) along an ENU direction, e.g. '+Y' or '-Z'."""
    client = frame.client_direction(enu_direction)
    index = int(np.argmax(np.abs(client)))
    letters = "XYZ" if frame.name == "unreal" else "xyz"
    return ("+" if client[index] > 0 else "-") + letters[index]


def column_of(frame, azimuth_deg: float) -> float:
    """u in [0, 1) of a compass azimuth: column c -> azimuth yaw + (c + 0.5)/W x 360."""
    return ((azimuth_deg - frame.yaw_deg) % 360.0) / 360.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("-o", "--output", type=Path, default=Path(__file__).resolve().parent / "images" / "panorama_frames.png")
    args = parser.parse_args()
    frames = list(PANORAMA_FRAMES.values())
    figure, axes = plt.subplots(len(frames), 1, figsize=(8.0, 1.9 * len(frames)))
    for ax, frame in zip(axes, frames):
        ax.add_patch(plt.Rectangle((0, 0), 1, 0.5, facecolor="#dfe9f5", edgecolor="black"))
        ax.add_patch(plt.Rectangle((0, 0), 1, 0.25, facecolor="#e8e2d6", edgecolor="none"))
        ax.plot([0, 1], [0.25, 0.25], color="grey", lw=0.8)
        for azimuth, name in ((0.0, "N"), (90.0, "E"), (180.0, "S"), (270.0, "W")):
            u = column_of(frame, azimuth)
            east_north_up = direction_from_zenith_azimuth(math.pi / 2, math.radians(azimuth))
            ax.plot([u, u], [0, 0.5], color="black", lw=0.6, ls=":")
            ax.text(u, 0.27, f"{name}\n{axis_name(frame, east_north_up)}", ha="center", va="bottom", fontsize=8)
        ax.text(0.5, 0.47, f"zenith {axis_name(frame, (0.0, 0.0, 1.0))}", ha="center", va="top", fontsize=8)
        sun_u = column_of(frame, SUN_AZIMUTH_DEG)
        sun_v = 0.5 - SUN_ZENITH_DEG / 180.0 * 0.5
        ax.plot(sun_u, sun_v, "o", color="#f0a000", markersize=9, markeredgecolor="black")
        ax.text(sun_u + 0.012, sun_v, "sun (az 120, zen 40)", fontsize=7, va="center")
        ax.set_xlim(-0.01, 1.01)
        ax.set_ylim(-0.02, 0.52)
        ax.set_xticks([0, 0.25, 0.5, 0.75, 1.0])
        ax.set_xticklabels(["0", "W/4", "W/2", "3W/4", "W"], fontsize=7)
        ax.set_yticks([])
        ax.set_title(f"--frame {frame.name}: {frame.client}; axes {frame.axes}", fontsize=8, loc="left")
    figure.suptitle("Where each --frame puts the compass (column 0 at the left) and the client's axes", fontsize=9)
    figure.tight_layout()
    args.output.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(args.output, dpi=110)
    print(f"wrote {args.output}")


if __name__ == "__main__":
    main()
