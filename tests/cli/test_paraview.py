#!/usr/bin/python3
"""voxstream against ParaView 5.11 itself (pvpython through tools/bench/paraview_peer.py): the
camera for the same settings, the default opacity unit, every preset ParaView ships, and
rendered images. Skipped, saying so, where pvpython or xvfb-run is not installed (Debian:
paraview, python3-paraview, xvfb).

usage: test_paraview.py VOXSTREAM_BINARY SCRATCH_DIR
"""
import json
import os
import sys
import unittest

import numpy as np

import vxtest
from vxtest import path, run

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "tools", "bench"))
import paraview_compare  # noqa: E402  (ParaView's side, the CT-like volume and the image comparison)

HAVE_PARAVIEW = None not in paraview_compare.paraview_tools()
SKIP = "pvpython or xvfb-run not installed (Debian: paraview python3-paraview xvfb): no ParaView to compare with"
HERE = os.path.dirname(os.path.abspath(__file__))
PVCC = os.path.join(HERE, "..", "stages", "cameras", "paraview_5_11.pvcc")


def paraview(tasks):
    return paraview_compare.run_paraview(tasks, vxtest.SCRATCH)


def stats(*args):
    return json.loads(run("render", *args, "--stats", "-").stdout)


@unittest.skipUnless(HAVE_PARAVIEW, SKIP)
class AgainstParaView(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.grid = path("grid.raw")
        run("make", "sphere", "-o", cls.grid, "--dims", "30,20,12", "--dtype", "u8", "--spacing", "0.957,0.957,1.5",
            "--origin", "-5,3,2")

    def test_cameras_are_paraviews(self):
        # The same set-up on both sides (stages/camera.hpp; the peer's set_up_camera): position,
        # focal point, view-up, view angle and parallel scale agree to rounding.
        grid = {"dims": [30, 20, 12], "spacing": [0.957, 0.957, 1.5], "origin": [-5, 3, 2]}
        raw = self.grid
        cases = [
            ([], {}),
            (["--view", "+x"], {"view": "+x"}),
            (["--view", "-x"], {"view": "-x"}),
            (["--view", "+y"], {"view": "+y"}),
            (["--view", "-y"], {"view": "-y"}),
            (["--view", "+z"], {"view": "+z"}),
            (["--view", "-z"], {"view": "-z"}),
            (["--view", "+x", "--azimuth", "30", "--elevation", "-20", "--roll", "10", "--zoom", "1.5", "--dolly", "2"],
             {"view": "+x", "azimuth": 30, "elevation": -20, "roll": 10, "zoom": 1.5, "dolly": 2}),
            (["--position", "40,-30,25", "--focal-point", "8,12,9", "--view-up", "0,0.3,1", "--azimuth", "25",
              "--elevation", "15", "--roll", "-40"],
             {"position": [40, -30, 25], "focal_point": [8, 12, 9], "view_up": [0, 0.3, 1], "azimuth": 25,
              "elevation": 15, "roll": -40}),
            (["--focal-point", "0,0,0"], {"focal_point": [0, 0, 0]}),
            (["--position", "9,-60,4"], {"position": [9, -60, 4]}),
            (["--view", "-y", "--view-angle", "20"], {"view": "-y", "view_angle": 20}),
            (["--view", "+z", "--ortho", "--zoom", "2"], {"view": "+z", "parallel": True, "zoom": 2}),
            (["--camera", PVCC, "--azimuth", "15"], {"camera_file": PVCC, "azimuth": 15}),
            (["--camera", PVCC, "--view-angle", "40", "--view-up", "1,0,0"], {"camera_file": PVCC, "view_angle": 40,
                                                                              "view_up": [1, 0, 0]}),
        ]
        theirs = paraview([dict(task, kind="camera", grid=grid) for _, task in cases])
        for (options, _), want in zip(cases, theirs):
            with self.subTest(options=" ".join(options)):
                got = stats(raw, "-o", path("cam.png"), "--width", 8, "--height", 8, *options)["camera"]
                for key in ("position", "focal_point", "view_up"):
                    # (ParaView fits the bounds of its outline, float geometry: 1e-7 relative)
                    np.testing.assert_allclose(got[key], want[key], rtol=1e-6, atol=1e-6, err_msg=key)
                self.assertAlmostEqual(got["view_angle"], want["view_angle"], places=9)
                self.assertAlmostEqual(got["parallel_scale"], want["parallel_scale"], delta=1e-6 * want["parallel_scale"])

    def test_default_opacity_unit_is_paraviews(self):
        # Two anisotropic grids: ParaView's volume representation's ScalarOpacityUnitDistance.
        grids = [([30, 20, 12], [0.957, 0.957, 1.5]), ([17, 40, 9], [2.0, 0.5, 3.0])]
        theirs = paraview([{"kind": "unit", "grid": {"dims": d, "spacing": s}} for d, s in grids])
        for (dims, spacing), want in zip(grids, theirs):
            raw = path("unit.raw")
            run("make", "sphere", "-o", raw, "--dims", ",".join(map(str, dims)), "--dtype", "u8", "--spacing",
                ",".join(map(str, spacing)))
            got = stats(raw, "-o", path("unit.png"), "--width", 8, "--height", 8)["opacity_unit"]
            self.assertAlmostEqual(got, want["unit"], places=12, msg=f"{dims} {spacing}")

    def test_every_preset_paraview_ships_loads_and_colors_as_paraview(self):
        # ParaView's own preset collection: each loads by FILE:NAME (none refused), and its
        # colors at chosen values are ParaView's (MIP shows the TF color of each ray's value).
        # Values: midway between the points (no Step or duplicated-point edge in reach of the
        # 4096-entry table); indexed presets at their annotated values (or, without, the
        # integers of the range), annotated in ParaView the same way, as many as the preset has
        # colors (past them ParaView takes the nodes of whatever continuous map the lookup
        # table held before; voxstream cycles the colors).
        collection = path("paraview_presets.json")
        paraview([{"kind": "presets", "out": collection}])
        with open(collection) as f:
            presets = json.load(f)
        self.assertGreater(len(presets), 150)
        names = [p["Name"] for p in presets]
        # Several presets without a name: refused, listing the names.
        p = run("render", self.grid, "-o", path("never.png"), "--tf", collection, check=False)
        self.assertEqual(p.returncode, 2)
        self.assertIn(f"holds {len(presets)} presets, pick one with {collection}:NAME: \"{names[0]}\"", p.stderr)
        tasks, plans = [], []
        for k, preset in enumerate(presets):
            if names.index(preset["Name"]) != k:
                continue  # a repeated name ("Blues"): FILE:NAME gives the first, as ParaView's GetFirstPresetWithName
            if "IndexedColors" in preset:
                colors = len(preset["IndexedColors"]) // 3
                annotations = [float(v) for v in preset.get("Annotations", [])[::2]]
                values = (annotations or [float(v) for v in range(colors)])[:min(colors, 12)]
                lo, hi = min(values), max(values) if len(values) > 1 else min(values) + 1
                task = {"kind": "colors", "preset": preset["Name"], "range": [lo, hi], "values": values,
                        "annotate": annotations or values}
            else:
                xs = np.array(preset["RGBPoints"][::4], float)
                lo, hi = xs[0], xs[-1]
                xs = np.unique((xs - lo) / (hi - lo))
                mids = (xs[:-1] + xs[1:]) / 2
                values = list(mids[np.linspace(0, len(mids) - 1, min(len(mids), 6)).round().astype(int)])
                lo, hi = 0.0, 1.0
                task = {"kind": "colors", "preset": preset["Name"], "range": [lo, hi], "values": values}
            tasks.append(task)
            plans.append((preset["Name"], lo, hi, values))
        theirs = paraview(tasks)
        worst, unmapped = 0.0, []
        for (name, lo, hi, values), want in zip(plans, theirs):
            with self.subTest(preset=name):
                got = self.mip_colors(collection, name, lo, hi, values)  # (loads, or the run fails)
                if want["categorical"] and want["annotated"] == 0:
                    unmapped.append(name)  # ParaView colors none of these values: nothing to compare
                    continue
                # ParaView's colors are 8-bit (MapScalars); ours pass through the table.
                err = np.abs(got - np.array(want["colors"])).max()
                worst = max(worst, err)
                self.assertLessEqual(err, 2.5 / 255, f"{name}: ours {got.tolist()} ParaView's {want['colors']}")
        print(f"\n{len(plans)} presets load; largest color difference {worst * 255:.2f}/255; ParaView's lookup colors "
              f"no value of {unmapped} (only annotations active in the data)", file=sys.stderr)
        self.assertLessEqual(len(unmapped), 1)

    def mip_colors(self, collection, name, lo, hi, values):
        """The TF colors voxstream gives `values` over [lo, hi]: a MIP down -z of blocks of
        4 voxels along x, one value each; pixels of half a voxel, two inside each block."""
        n = len(values)
        vol = np.repeat(np.array(values, np.float32), 4)[None, None, :].repeat(2, 1).repeat(2, 0)
        raw = path("blocks.raw")
        vol.tofile(raw)
        radius = 0.5 * np.sqrt((4 * n - 1) ** 2 + 2)
        width, height = 8 * n, 8
        out = path("blocks.npy")
        run("render", raw, "--dims", f"{4 * n},2,2", "--dtype", "f32", "-o", out, "--width", width, "--height", height,
            "--ortho", "--zoom", radius / (0.25 * height), "--mode", "mip", "--tf", f"{collection}:{name}",
            "--tf-range", f"{lo!r},{hi!r}")
        img = np.load(out)
        return np.array([img[height // 2, 8 * k + 3, :3] for k in range(n)], float)

    def test_images_are_paraviews(self):
        # The CT-like volume of tools/bench/paraview_compare.py, small: the same preset (exported
        # by ParaView, at its own range), default opacity unit and camera on both sides.
        rows = paraview_compare.compare(vxtest.BIN, vxtest.SCRATCH, [48, 48, 20], 96)
        for r in rows:
            with self.subTest(view=r["view"]):
                print(f"\n{r['view']:32} mean {r['mean']:.3f} p99 {r['p99']:.2f} max {r['max']:.0f} (/255)", file=sys.stderr)
                self.assertAlmostEqual(r["voxstream_unit"], r["paraview_unit"], places=12)
                self.assertLess(r["mean"], 0.5)  # a mirrored or turned view differs by tens of 1/255
                self.assertLessEqual(r["p99"], 4)


if __name__ == "__main__":
    vxtest.main()
