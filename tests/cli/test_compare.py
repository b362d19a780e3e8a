#!/usr/bin/python3
"""`voxstream compare` end to end: metrics of identical and known-different images checked
against numpy, one-line refusal of mismatched shapes, the heat map PNG.

usage: test_compare.py VOXSTREAM_BINARY SCRATCH_DIR
"""
import json
import math
import os
import unittest

import numpy as np

import vxtest
from vxtest import path, run







def save(name, img):
    target = path(name)
    np.save(target, np.ascontiguousarray(img, dtype="<f4"))
    return target


class CompareTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        rng = np.random.default_rng(7)
        cls.img = rng.random((24, 32, 4), dtype=np.float32)
        cls.a = save("a.npy", cls.img)
        cls.same = save("same.npy", cls.img.copy())

    def test_identical_images(self):
        p = run("compare", self.a, self.same)
        self.assertIn("psnr:      inf", p.stdout)
        j = json.loads(run("compare", self.a, self.same, "--json").stdout)
        self.assertEqual(j["rmse"], 0)
        self.assertEqual(j["max_abs"], 0)
        self.assertEqual(j["p99_abs"], 0)
        self.assertIsNone(j["psnr_db"])  # infinite
        self.assertEqual((j["width"], j["height"]), (32, 24))

    def test_known_difference(self):
        b = self.img.copy()
        b[3, 5, 0] += 0.5     # R
        b[10, 7, 3] -= 0.25   # A
        b[20, 30, 1] += 0.1   # G
        bp = save("b.npy", b)
        j = json.loads(run("compare", bp, self.a, "--json").stdout)
        d = (b.astype(np.float64) - self.img.astype(np.float64))
        mse = float(np.mean(d * d))
        self.assertAlmostEqual(j["rmse"], math.sqrt(mse), places=7)
        self.assertAlmostEqual(j["psnr_db"], -10 * math.log10(mse), places=4)
        self.assertAlmostEqual(j["max_abs"], 0.5, places=6)
        self.assertAlmostEqual(j["max_abs_255"], 127.5, places=3)
        self.assertAlmostEqual(j["channels"]["r"]["max_abs"], 0.5, places=6)
        self.assertAlmostEqual(j["channels"]["g"]["max_abs"], 0.1, places=6)
        self.assertEqual(j["channels"]["b"]["max_abs"], 0)
        self.assertAlmostEqual(j["channels"]["a"]["max_abs"], 0.25, places=6)
        self.assertAlmostEqual(j["channels"]["r"]["rmse"], math.sqrt(float(np.mean(d[..., 0] ** 2))), places=7)
        # 3 of 768 pixels differ: the 99th percentile (nearest rank) is 0.
        self.assertEqual(j["p99_abs"], 0)
        text = run("compare", bp, self.a).stdout
        self.assertIn("max abs:   0.5 (127.5000/255)", text)

    def test_p99_over_pixels(self):
        # 2 % of the pixels off by 0.01 in B: p99 (max over channels, per pixel) is 0.01.
        b = self.img.copy().reshape(-1, 4)
        n = b.shape[0] * 2 // 100
        b[:n, 2] += 0.01
        bp = save("p99.npy", b.reshape(self.img.shape))
        j = json.loads(run("compare", bp, self.a, "--json").stdout)
        self.assertAlmostEqual(j["p99_abs"], 0.01, places=5)
        self.assertAlmostEqual(j["channels"]["b"]["p99_abs"], 0.01, places=5)
        self.assertEqual(j["channels"]["r"]["p99_abs"], 0)

    def test_mismatched_shapes(self):
        other = save("other.npy", np.zeros((24, 31, 4), np.float32))
        p = run("compare", self.a, other, check=False)
        self.assertEqual(p.returncode, 2)
        lines = p.stderr.strip().splitlines()
        self.assertEqual(len(lines), 1, p.stderr)
        self.assertIn(self.a, lines[0])
        self.assertIn(other, lines[0])
        self.assertEqual(p.stdout, "")

    def test_missing_file_and_bad_diff(self):
        p = run("compare", self.a, path("nope.npy"), check=False)
        self.assertEqual(p.returncode, 2)
        self.assertEqual(len(p.stderr.strip().splitlines()), 1)
        p = run("compare", self.a, self.same, "--diff", path("d.npy"), check=False)
        self.assertEqual(p.returncode, 2)
        self.assertFalse(os.path.exists(path("d.npy")))

    def test_diff_heat_map(self):
        b = self.img.copy()
        b[0, 0, 0] += 0.5
        b[1, 1, 1] += 0.25
        bp = save("heat.npy", b)
        target = path("diff.png")
        run("compare", bp, self.a, "--diff", target)
        with open(target, "rb") as f:
            self.assertEqual(f.read(8), b"\x89PNG\r\n\x1a\n")
        self.assertEqual([f for f in os.listdir(vxtest.SCRATCH) if ".tmp" in f], [])
        try:
            import matplotlib.image as mpimg  # decode when available
        except ImportError:
            return
        png = mpimg.imread(target)
        self.assertEqual(png.shape[:2], (24, 32))
        self.assertTrue(np.allclose(png[0, 0, :3], 1.0, atol=1 / 255))     # the largest error: white
        self.assertTrue(np.allclose(png[5, 5, :3], 0.0, atol=1 / 255))     # no error: black
        self.assertFalse(np.allclose(png[1, 1, :3], 0.0, atol=1 / 255))    # half the largest: colored
        # --diff-max 0.25: both differing pixels saturate to white.
        run("compare", bp, self.a, "--diff", target, "--diff-max", "0.25")
        png = mpimg.imread(target)
        self.assertTrue(np.allclose(png[1, 1, :3], 1.0, atol=1 / 255))


if __name__ == "__main__":
    vxtest.main()
