"""Procedural rooms: a contact sheet of 100 rooms, and generator / renderer speed.

    python benchmarks/synthetic_rooms.py [--sheet docs/rooms_contact_sheet.jpg]

Seeds 0-99; every tenth room from seed 8 is texture-less and from seed 9 repeated-pattern.
Prints the mean seconds to generate a room and frames per second of the renderer at
320x240 and 640x480.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import cv2
import numpy as np

from scrpriors.data.synthetic.renderer import Renderer
from scrpriors.data.synthetic.rooms import generate_room
from scrpriors.data.synthetic.trajectory import camera_path
from scrpriors.geometry import Intrinsics


def variant_of(seed: int) -> str:
    return {8: "textureless", 9: "repeated"}.get(seed % 10, "textured")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sheet", type=Path, default=Path("docs/rooms_contact_sheet.jpg"))
    parser.add_argument("--rooms", type=int, default=100)
    args = parser.parse_args()
    small, large = Intrinsics.from_focal(262.4, 320, 240), Intrinsics.from_focal(524.8, 640, 480)
    thumbnails, generate_s, render_small_s, render_large_s = [], [], [], []
    for seed in range(args.rooms):
        start = time.perf_counter()
        room = generate_room(seed, variant=variant_of(seed))
        renderer = Renderer(room)
        generate_s.append(time.perf_counter() - start)
        poses = camera_path(room, 20, np.random.default_rng(seed))
        start = time.perf_counter()
        rgb, _ = renderer.render(poses[0], small)
        render_small_s.append(time.perf_counter() - start)
        if seed % 10 == 0:
            start = time.perf_counter()
            renderer.render(poses[10], large)
            render_large_s.append(time.perf_counter() - start)
        thumbnail = cv2.resize(rgb, (160, 120), interpolation=cv2.INTER_AREA)
        label = f"{seed} {room.layout[:4]} {room.variant[:5]}"
        cv2.putText(thumbnail, label, (3, 114), cv2.FONT_HERSHEY_SIMPLEX, 0.33, (255, 255, 255), 1, cv2.LINE_AA)
        thumbnails.append(thumbnail)
    columns = 10
    while len(thumbnails) % columns:
        thumbnails.append(np.zeros_like(thumbnails[0]))
    rows = [np.concatenate(thumbnails[i : i + columns], 1) for i in range(0, len(thumbnails), columns)]
    args.sheet.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(
        str(args.sheet), cv2.cvtColor(np.concatenate(rows, 0), cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 85]
    )
    print(f"contact sheet: {args.sheet}\n")
    print("| what | mean | frames/s |")
    print("|---|---|---|")
    print(f"| generate a room (layout, materials, furniture, Embree BVH) | {np.mean(generate_s):.2f} s | |")
    print(
        f"| render 320x240 RGB + depth | {1000 * np.mean(render_small_s):.0f} ms | {1 / np.mean(render_small_s):.1f} |"
    )
    print(
        f"| render 640x480 RGB + depth | {1000 * np.mean(render_large_s):.0f} ms | {1 / np.mean(render_large_s):.1f} |"
    )


if __name__ == "__main__":
    main()
