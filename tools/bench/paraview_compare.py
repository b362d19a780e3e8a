#!/usr/bin/python3
"""voxstream beside ParaView 5.11 on a CT-like volume: the same camera (several views, among
them --view +x and a ParaView camera file), the same transfer function (a preset in Hounsfield
units exported by ParaView itself, applied at its own range) and ParaView's default opacity unit
on both sides. Prints a table of the image differences (mean, 99th percentile and largest
channel difference, in 1/255) and writes them as JSON.

    tools/bench/paraview_compare.py [--voxstream build/release/bin/voxstream] [--size 512]
        [--dims 256,256,108] [--json tools/bench/results/paraview-compare.json]

Needs ParaView's pvpython and xvfb-run (Debian: paraview, python3-paraview, xvfb); ParaView's
side runs in tools/bench/paraview_peer.py. tests/cli/test_paraview.py runs the same comparison
on a small volume.
"""
import argparse
import datetime
import json
import platform
import os
import shutil
import subprocess
import sys
import tempfile

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
PEER = os.path.join(HERE, "paraview_peer.py")
SPACING = [0.957, 0.957, 1.5]

# An oblique ParaView camera, saved as ParaView's "Save Camera" writes it (written by the peer).
CAMERA_FILE_SETUP = {"view": "-y", "azimuth": 35, "elevation": 25, "roll": 10}

# (name, voxstream camera options, the peer's camera set-up)
VIEWS = [
    ("default (-z)", [], {}),
    ("--view +x", ["--view", "+x"], {"view": "+x"}),
    ("--view -y", ["--view", "-y"], {"view": "-y"}),
    ("--view +z --roll 30", ["--view", "+z", "--roll", "30"], {"view": "+z", "roll": 30}),
    ("--azimuth 30 --elevation 20", ["--azimuth", "30", "--elevation", "20"], {"azimuth": 30, "elevation": 20}),
    ("--camera FILE", ["--camera", "{camera_file}"], {"camera_file": "{camera_file}"}),
    ("--view -x --ortho --zoom 1.3", ["--view", "-x", "--ortho", "--zoom", "1.3"], {"view": "-x", "parallel": True, "zoom": 1.3}),
]


def paraview_tools():
    """pvpython and xvfb-run, or None for each that is missing."""
    return shutil.which("pvpython"), shutil.which("xvfb-run")


def run_paraview(tasks, scratch):
    """The peer's results for tasks (one pvpython process); HOME is a scratch folder, since
    ImportPresets records presets in ParaView's settings."""
    pvpython, xvfb = paraview_tools()
    job, out = os.path.join(scratch, "paraview_job.json"), os.path.join(scratch, "paraview_out.json")
    home = os.path.join(scratch, "paraview_home")
    os.makedirs(home, exist_ok=True)
    with open(job, "w") as f:
        json.dump({"tasks": tasks}, f)
    env = dict(os.environ, HOME=home)
    for attempt in range(3):
        p = subprocess.run([xvfb, "-a", "-s", "-screen 0 1280x1024x24", pvpython, PEER, job, out], capture_output=True,
                           text=True, env=env, timeout=1800)
        # xvfb-run -a can pick a display number another X server takes first: try again
        if "bad X server connection" not in p.stdout + p.stderr:
            break
    if p.returncode != 0 or not os.path.exists(out):
        # (ParaView's own error lines, not its stack trace)
        said = [line for line in (p.stdout + p.stderr).splitlines() if "ERR|" in line or "Error" in line or "error" in line]
        raise RuntimeError(f"pvpython {PEER} failed ({p.returncode}): " + " / ".join(said[:5]))
    with open(out) as f:
        return json.load(f)["results"]


def voxstream(binary, *args):
    p = subprocess.run([binary, *map(str, args)], capture_output=True, text=True, timeout=1800)
    if p.returncode != 0:
        raise RuntimeError(f"voxstream {' '.join(map(str, args))} failed ({p.returncode}): {p.stderr}")
    return p


def ct_phantom(dims):
    """An int16 head-like volume in Hounsfield units, (z, y, x) as a raw file stores it: air,
    a skin and soft-tissue ellipsoid, a bone shell, brain, two ventricles of fluid, and two
    features that tell the sides apart (a nose toward +y, a bone ridge toward +x)."""
    nx, ny, nz = dims
    z, y, x = np.meshgrid(np.linspace(-1, 1, nz), np.linspace(-1, 1, ny), np.linspace(-1, 1, nx), indexing="ij")
    r = np.sqrt((x / 0.8) ** 2 + (y / 0.9) ** 2 + (z / 0.85) ** 2)
    hu = np.full(x.shape, -1000.0)
    hu[r < 1.0] = 30.0                                      # skin and soft tissue
    hu[(r < 0.93) & (r >= 0.83)] = 1100.0                   # skull
    hu[r < 0.83] = 40.0                                     # brain
    for cx in (-0.15, 0.15):                                # ventricles
        hu[np.sqrt(((x - cx) / 0.08) ** 2 + (y / 0.3) ** 2 + (z / 0.2) ** 2) < 1] = 5.0
    nose = np.sqrt((x / 0.12) ** 2 + ((y - 0.92) / 0.15) ** 2 + ((z + 0.1) / 0.25) ** 2) < 1
    hu[nose] = 20.0
    ridge = (np.abs(x - 0.72) < 0.05) & (np.abs(y) < 0.4) & (np.abs(z - 0.3) < 0.08)
    hu[ridge] = 1400.0
    rng = np.random.default_rng(25)
    hu += rng.normal(0.0, 8.0, hu.shape)                    # scanner noise
    return np.clip(np.round(hu), -1024, 3071).astype(np.int16)


def write_raw(path, volume, spacing, origin=(0, 0, 0)):
    """A raw file and the sidecar voxstream reads it with."""
    volume.tofile(path)
    nz, ny, nx = volume.shape
    dtype = {np.dtype(np.int16): "i16", np.dtype(np.uint8): "u8", np.dtype(np.float32): "f32"}[volume.dtype]
    with open(path + ".json", "w") as f:
        json.dump({"format": "voxstream-raw", "version": 1, "file": os.path.basename(path), "dims": [nx, ny, nz], "dtype": dtype,
                   "byte_order": "little", "spacing": list(spacing), "origin": list(origin)}, f)
    return {"file": path, "dims": [nx, ny, nz], "dtype": dtype, "spacing": list(spacing), "origin": list(origin)}


def read_png(path):
    """RGB as floats in [0, 255]."""
    from PIL import Image
    with Image.open(path) as im:
        return np.asarray(im.convert("RGB"), dtype=np.float64)


def difference(a, b):
    """Mean, 99th percentile and largest absolute channel difference, in 1/255."""
    d = np.abs(a - b)
    return {"mean": float(d.mean()), "p99": float(np.percentile(d, 99)), "max": float(d.max())}


def compare(binary, scratch, dims, size, views=VIEWS):
    """One row per view: the two images' difference, and the opacity unit each side used."""
    vol = write_raw(os.path.join(scratch, "ct.raw"), ct_phantom(dims), SPACING)
    preset = os.path.join(scratch, "ct_preset.json")
    camera_file = os.path.join(scratch, "oblique.pvcc")
    grid = {"dims": vol["dims"], "spacing": vol["spacing"], "origin": vol["origin"]}
    # ParaView writes the transfer function (its "Cool to Warm" over -1000..1500 HU, opacity
    # faint in soft tissue, rising through bone) and the camera file both sides then read.
    setup = [{"kind": "export", "preset": "Cool to Warm", "name": "CT head (HU)", "range": [-1000, 1500],
              "opacity_points": [-1000, 0, 0.5, 0, 0, 0, 0.5, 0, 60, 0.02, 0.5, 0, 200, 0.02, 0.5, 0, 500, 0.3, 0.5, 0,
                                 1500, 0.8, 0.5, 0], "out": preset},
             dict(CAMERA_FILE_SETUP, kind="save_camera", grid=grid, out=camera_file)]
    run_paraview(setup, scratch)
    tasks, runs = [], []
    for name, options, camera in views:
        options = [o.format(camera_file=camera_file) for o in options]
        camera = {k: (v.format(camera_file=camera_file) if isinstance(v, str) else v) for k, v in camera.items()}
        ours = os.path.join(scratch, f"voxstream_{len(runs)}.png")
        theirs = os.path.join(scratch, f"paraview_{len(runs)}.png")
        stats = json.loads(voxstream(binary, "render", vol["file"], "-o", ours, "--width", size, "--height", size,
                                     "--tf", preset + ":CT head (HU)", "--tf-range", "preset", "--stats", "-", *options).stdout)
        runs.append((name, ours, theirs, stats))
        tasks.append(dict(camera, kind="render", volume=vol, preset_file=preset, preset="CT head (HU)", tf_range="preset",
                          width=size, height=size, out=theirs))
    results = run_paraview(tasks, scratch)
    rows = []
    for (name, ours, theirs, stats), result in zip(runs, results):
        rows.append(dict(difference(read_png(ours), read_png(theirs)), view=name, voxstream_unit=stats["opacity_unit"],
                         paraview_unit=result["unit"]))
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--voxstream", default=os.path.join(ROOT, "build", "release", "bin", "voxstream"))
    ap.add_argument("--size", type=int, default=512, help="image width and height")
    ap.add_argument("--dims", default="256,256,108")
    ap.add_argument("--json", default=os.path.join(HERE, "results", "paraview-compare.json"))
    a = ap.parse_args()
    if None in paraview_tools():
        sys.exit("paraview_compare: needs pvpython and xvfb-run (Debian: paraview python3-paraview xvfb)")
    dims = [int(v) for v in a.dims.split(",")]
    with tempfile.TemporaryDirectory(prefix="paraview_compare_") as scratch:
        rows = compare(a.voxstream, scratch, dims, a.size)
    print(f"CT-like int16 {dims[0]}x{dims[1]}x{dims[2]}, spacing {SPACING}, {a.size}x{a.size}, "
          f"default opacity unit (voxstream {rows[0]['voxstream_unit']:.6g}, ParaView {rows[0]['paraview_unit']:.6g})")
    print(f"{'view':32} {'mean':>8} {'p99':>8} {'max':>8}   (/255)")
    for r in rows:
        print(f"{r['view']:32} {r['mean']:8.3f} {r['p99']:8.3f} {r['max']:8.1f}")
    os.makedirs(os.path.dirname(a.json), exist_ok=True)
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    with open(a.json, "w") as f:
        json.dump({"command": "tools/bench/paraview_compare.py " + " ".join(sys.argv[1:]),
                   "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
                   "commit": head or "-", "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
                   "volume": {"dims": dims, "spacing": SPACING, "dtype": "i16"}, "size": a.size,
                   "paraview": "5.11 (pvpython, Debian bookworm)", "rows": rows}, f, indent=1)
    print(f"wrote {a.json}")
    subprocess.run([os.path.join(HERE, "report")])  # docs/BENCHMARKS.md shows the new figures


if __name__ == "__main__":
    main()
