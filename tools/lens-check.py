"""The predicted depth's scale by field of view (docs/depth.md, "The camera as an input").

    python3 tools/lens-check.py CHECKPOINT OUT_DIR ROOM...

ROOM is a synthetic NYU-style room without its suffix (data/lens-check/NYUtrain/NYU0001_0000). Each room runs
through `monomrn infer` (MONOMRN_BIN, or target/release/monomrn) with its own camera (`_camera.txt`; NYU's
when there is none) and its depth map as the judge; then `depth.npy` is compared with that depth map cropped
and resized as `infer` fitted the image (nearest pixel), on the pixels with depth in (0.1 m, 10 m). Per room:
the median of predicted / true depth, abs_rel, and abs_rel once that median is divided out; printed by the
horizontal field of view at the model input, with the medians over rooms. Needs numpy and Pillow; the project
itself does not.
"""
import json, math, os, subprocess, sys

import numpy as np
from PIL import Image

NYU_CAMERA = (518.8579, 519.4696, 325.5824, 253.7362)
BINS = [(0, 40), (40, 50), (50, 60), (60, 180), (0, 180)]


def room_depth_m(png):
    raw = np.array(Image.open(png)).astype(np.uint32)
    return (((raw >> 3) | (raw << 13)) & 0xFFFF).astype(np.float32) / 1000.0  # SSCNet's rotated bits, mm


def measure(binary, checkpoint, out, room):
    name = os.path.basename(room)
    folder, report = os.path.join(out, name), os.path.join(out, name + ".json")
    camera = room + "_camera.txt"
    k = NYU_CAMERA
    if os.path.exists(camera):
        k = tuple(float(x) for x in open(camera).read().split("\n")[1].split()[:4])
    if not os.path.exists(report):
        subprocess.run([binary, "infer", "--checkpoint", checkpoint, "--image", room + "_color.jpg",
                        "--depth", room + ".png", "--intrinsics", ",".join(map(str, k)),
                        "--free-space", "keep", "--out", folder, "--json", report],
                       check=True, stdout=subprocess.DEVNULL)
    scene = json.load(open(report))["scene"]
    u0, v0, cw, ch = scene["crop"]
    predicted = np.load(os.path.join(folder, "depth.npy"))
    truth = room_depth_m(room + ".png")[v0:v0 + ch, u0:u0 + cw]
    h, w = predicted.shape
    cols = np.minimum(((np.arange(w) + 0.5) * cw / w).astype(int), cw - 1)
    rows = np.minimum(((np.arange(h) + 0.5) * ch / h).astype(int), ch - 1)
    truth = truth[rows][:, cols]
    valid = (truth > 0.1) & (truth < 10.0)
    p, t = predicted[valid], truth[valid]
    ratio = float(np.median(p / t))
    hfov = math.degrees(2 * math.atan(0.5 * w / scene["model_camera"]["fx"]))
    return hfov, ratio, float(np.mean(np.abs(p - t) / t)), float(np.mean(np.abs(p / ratio - t) / t))


def main():
    checkpoint, out, rooms = sys.argv[1], sys.argv[2], sys.argv[3:]
    binary = os.environ.get("MONOMRN_BIN", "target/release/monomrn")
    os.makedirs(out, exist_ok=True)
    rows = [measure(binary, checkpoint, out, r) for r in rooms]
    print("field of view | rooms | abs_rel | median predicted / true | abs_rel, scale divided out")
    for lo, hi in BINS:
        b = [r for r in rows if lo <= r[0] < hi]
        if b:
            label = "all" if (lo, hi) == (0, 180) else f"{lo}-{hi}"
            print(f"{label} | {len(b)} | {np.mean([r[2] for r in b]):.3f} | "
                  f"{np.median([r[1] for r in b]):.3f} | {np.mean([r[3] for r in b]):.3f}")


if __name__ == "__main__":
    main()
