#!/usr/bin/env python3
"""The reference paper's method (Baeg et al. 2008, shared/spec/method.md) in OpenCV and NumPy,
single-threaded: the baseline that `holesight replay` is compared with (a benchmark, not a test).

    pip install opencv-python-headless numpy     # measured with OpenCV 5.1.0, NumPy 2.4.6
    python3 benches/opencv_paper.py DATASET [--report FILE]

DATASET is a gauge-dataset/1 folder with truth in the sensor frame (e.g.
../shared/datasets/sample-mitsuba/sensor, or one from `holesight synth plate --count 24`).
It prints, per capture, the 3D centre error against the truth and the time, and at the end the
whole process's wall time per capture (interpreter start and imports included, as for the
`holesight replay` process it is compared with).

The method, as the paper gives it, with what OpenCV offers for each step:
1. laser stripes: per column (line x) and per row (line y) the grey-level centroid of the
   pixels above a threshold, columns or rows whose bright run is wider than a stripe skipped
   (there the scan runs along the other line); lens distortion removed (cv2.undistortPoints);
   each ray intersected with its calibrated laser sheet;
2. plane A X + B Y + C Z = 1 by ordinary least squares through the points of both lines;
3. hole: median filter, Otsu threshold, connected components filtered by size and aspect
   (Gao et al., FCCSP paper), the one nearest the image centre; its boundary pixels
   (cv2.findContours), undistorted and back-projected onto the plane;
4. the conic a X^2 + b XY + c Y^2 + d X + e Y + 1 = 0 by least squares on the X-Y
   projection (centred and scaled), its centre in closed form, Z from the plane.
"""

import json
import math
import os
import sys
import time

START = time.perf_counter()

import cv2  # noqa: E402
import numpy as np  # noqa: E402

cv2.setNumThreads(1)


def load_sensor(path):
    """The calibration file's camera and laser sheets (sensor-model.md), without a TOML library."""
    camera, lasers, section = {}, [], None
    for raw in open(path, encoding="utf-8"):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        if line.startswith("[["):
            section = line.strip("[]")
            if section == "laser":
                lasers.append({})
            continue
        if line.startswith("["):
            section = line.strip("[]")
            continue
        key, value = (s.strip() for s in line.split("=", 1))
        value = json.loads(value) if value[0] in "[0123456789-" else value.strip('"')
        if section == "camera":
            camera[key] = value
        elif section == "laser":
            lasers[-1][key] = value
    k = np.array([[camera["fx"], 0, camera["cx"]], [0, camera["fy"], camera["cy"]], [0, 0, 1]], float)
    dist = np.array(camera.get("distortion", [0, 0, 0, 0, 0]), float)
    sheets = {l["name"]: (np.array(l["normal"], float), float(l["offset_mm"])) for l in lasers}
    return k, dist, sheets


def stripe_centres(img, axis, threshold, max_run=24):
    """Grey-level centroid of each column (axis 0) or row (axis 1) above the threshold."""
    a = img.astype(np.float32)
    if axis == 1:
        a = a.T
    w = np.where(a > threshold, a - threshold, 0.0)
    count = (w > 0).sum(axis=0)
    total = w.sum(axis=0)
    idx = np.arange(a.shape[0], dtype=np.float32)[:, None]
    centre = (w * idx).sum(axis=0) / np.maximum(total, 1e-9)
    keep = (count > 0) & (count <= max_run)
    scan = np.nonzero(keep)[0].astype(np.float64)
    pos = centre[keep].astype(np.float64)
    if axis == 0:
        return np.stack([scan, pos], axis=1)  # (u, v) per column
    return np.stack([pos, scan], axis=1)  # (u, v) per row


def undistort(px, k, dist):
    """Undistorted normalised coordinates of pixels."""
    if len(px) == 0:
        return np.zeros((0, 2))
    return cv2.undistortPoints(px.reshape(-1, 1, 2).astype(np.float64), k, dist).reshape(-1, 2)


def triangulate(px, k, dist, sheet):
    normal, offset = sheet
    xy = undistort(px, k, dist)
    rays = np.hstack([xy, np.ones((len(xy), 1))])
    z = offset / (rays @ normal)
    return rays * z[:, None]


def measure(laser, led, k, dist, sheets):
    # 1. Laser stripes -> points on the sheets.
    background = float(np.median(laser))
    threshold = background + 0.25 * (float(laser.max()) - background)
    points = [
        triangulate(stripe_centres(laser, 0, threshold), k, dist, sheets["x"]),
        triangulate(stripe_centres(laser, 1, threshold), k, dist, sheets["y"]),
    ]
    phi = np.vstack(points)
    if len(phi) < 30:
        raise ValueError("laser lines not found")
    # 2. A X + B Y + C Z = 1, ordinary least squares.
    abc, *_ = np.linalg.lstsq(phi, np.ones(len(phi)), rcond=None)
    # 3. The hole: median filter, Otsu, blobs, boundary pixels.
    img8 = led if led.dtype == np.uint8 else (led / 257).astype(np.uint8)
    smooth = cv2.medianBlur(img8, 5)
    _, dark = cv2.threshold(smooth, 0, 255, cv2.THRESH_BINARY_INV + cv2.THRESH_OTSU)
    n, labels, stats, centroids = cv2.connectedComponentsWithStats(dark, connectivity=8)
    h, w = led.shape
    best = None
    for i in range(1, n):
        x, y, bw, bh, area = stats[i]
        if area < 500 or x == 0 or y == 0 or x + bw >= w or y + bh >= h:
            continue
        if not 0.3 <= bw / bh <= 3.0:
            continue
        d = math.hypot(centroids[i][0] - w / 2, centroids[i][1] - h / 2)
        if best is None or d < best[0]:
            best = (d, i)
    if best is None:
        raise ValueError("no hole")
    mask = (labels == best[1]).astype(np.uint8)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    boundary = max(contours, key=len).reshape(-1, 2).astype(np.float64)
    xy = undistort(boundary, k, dist)
    rays = np.hstack([xy, np.ones((len(xy), 1))])
    rim = rays / (rays @ abc)[:, None]
    # 4. Conic on the X-Y projection, centred and scaled; centre in closed form.
    m = rim[:, :2].mean(axis=0)
    s = rim[:, :2].std()
    X, Y = ((rim[:, 0] - m[0]) / s, (rim[:, 1] - m[1]) / s)
    design = np.stack([X * X, X * Y, Y * Y, X, Y], axis=1)
    (a, b, c, d, e), *_ = np.linalg.lstsq(design, -np.ones(len(X)), rcond=None)
    den = 4 * a * c - b * b
    x0 = (b * e - 2 * c * d) / den * s + m[0]
    y0 = (b * d - 2 * a * e) / den * s + m[1]
    z0 = (1 - abc[0] * x0 - abc[1] * y0) / abc[2]
    return np.array([x0, y0, z0])


def main():
    args = sys.argv[1:]
    if not args or args[0] in ("-h", "--help"):
        print(__doc__)
        return 2
    root = args[0]
    report_path = args[args.index("--report") + 1] if "--report" in args else None
    dataset = json.load(open(os.path.join(root, "dataset.json"), encoding="utf-8"))
    k, dist, sheets = load_sensor(os.path.join(root, dataset["sensor"]))
    rows, errors = [], []
    for capture in dataset["captures"]:
        t = time.perf_counter()
        laser = cv2.imread(os.path.join(root, capture["laser_image"]), cv2.IMREAD_UNCHANGED)
        led = cv2.imread(os.path.join(root, capture["led_image"]), cv2.IMREAD_UNCHANGED)
        try:
            centre = measure(laser, led, k, dist, sheets)
            error = None
            truth = capture.get("truth")
            if truth and truth.get("frame") == "sensor":
                error = float(np.linalg.norm(centre - np.array(truth["center_mm"]))) * 1000
                errors.append(error)
            rows.append({"id": capture["id"], "ok": True, "center_mm": centre.tolist(), "error_um": error})
        except ValueError as why:
            rows.append({"id": capture["id"], "ok": False, "error": str(why)})
        ms = (time.perf_counter() - t) * 1000
        rows[-1]["ms"] = ms
        shown = f"{rows[-1]['error_um']:.1f} um" if rows[-1].get("error_um") is not None else rows[-1].get("error", "")
        print(f"  {capture['id']:10} {ms:7.1f} ms  3D centre error {shown}")
    total = time.perf_counter() - START
    n = len(dataset["captures"])
    if errors:
        rms = math.sqrt(sum(e * e for e in errors) / len(errors))
        print(f"3D centre error: RMS {rms:.1f} um, max {max(errors):.1f} um ({len(errors)} of {n} measured)")
    print(
        f"opencv {cv2.__version__}, numpy {np.__version__}, one thread: {n} captures in {total:.2f} s, "
        f"{total / n * 1000:.1f} ms per capture (whole process)"
    )
    if report_path:
        json.dump({"dataset": dataset["name"], "captures": rows, "seconds": total}, open(report_path, "w"), indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
