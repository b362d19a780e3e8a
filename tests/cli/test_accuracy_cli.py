#!/usr/bin/python3
"""The accuracy options end to end: --jitter, --preintegrate, --max-error (render and profile),
--dolly, and the one note about NaN/Inf voxels, on small generated volumes.

usage: test_accuracy_cli.py VOXSTREAM_BINARY SCRATCH_DIR
"""
import json
import os
import unittest

import numpy as np

import vxtest
from vxtest import path, run


def compare(a, b):
    return json.loads(run("compare", a, b, "--json").stdout)


class AccuracyCliTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.ml = path("ml.raw")
        run("make", "marschner-lobb", "-o", cls.ml, "--dims", "32,32,32")
        cls.view = ["--width", "48", "--height", "48", "--azimuth", "30", "--elevation", "20"]
        cls.ref = path("ref.npy")
        run("render", cls.ml, "-o", cls.ref, "--reference", "--step", "0.125", *cls.view)

    def test_jitter_and_preintegrate_render_near_the_reference(self):
        plain, jit, pre = path("plain.npy"), path("jitter.npy"), path("pre.npy")
        run("render", self.ml, "-o", plain, "--step", "2", *self.view)
        run("render", self.ml, "-o", jit, "--step", "2", "--jitter", *self.view)
        run("render", self.ml, "-o", pre, "--step", "2", "--preintegrate", *self.view)
        e = {k: compare(v, self.ref) for k, v in (("plain", plain), ("jitter", jit), ("pre", pre))}
        for k, v in e.items():
            self.assertLess(v["rmse_255"], 3.0, k)  # all three are step-2 images of the same scene
        self.assertGreater(compare(jit, plain)["max_abs"], 0)  # jitter moved the samples
        self.assertGreater(compare(pre, plain)["max_abs"], 0)
        # Deterministic: the same command gives the same bits.
        again = path("jitter2.npy")
        run("render", self.ml, "-o", again, "--step", "2", "--jitter", *self.view)
        self.assertEqual(compare(again, jit)["max_abs"], 0)

    def test_max_error_prints_its_choice_and_holds(self):
        out = path("auto.npy")
        p = run("render", self.ml, "-o", out, "--max-error", str(4 / 255), *self.view)
        lines = [l for l in p.stderr.splitlines() if "--max-error" in l]
        self.assertEqual(len(lines), 1, p.stderr)
        self.assertIn("chose step", lines[0])
        self.assertIn("against the reference", lines[0])
        self.assertLessEqual(compare(out, self.ref)["p99_abs"], 4 / 255)
        p = run("profile", self.ml, "--frames", "2", "--max-error", str(4 / 255), *self.view)
        self.assertIn("--max-error", p.stderr)

    def test_max_error_on_a_store_chooses_a_level_too(self):
        store = path("sn.h5")
        run("make", "supernova", "-o", store, "--store", "--dims", "48,48,48", "--chunk", "16")
        ref = path("sn_ref.npy")
        run("render", store, "-o", ref, "--reference", "--step", "0.125", *self.view)
        out = path("sn_auto.npy")
        p = run("render", store, "-o", out, "--max-error", str(4 / 255), *self.view)
        line = [l for l in p.stderr.splitlines() if "--max-error" in l][0]
        self.assertRegex(line, r"chose step [0-9.]+, lod [0-2], ert")
        self.assertLessEqual(compare(out, ref)["p99_abs"], 4 / 255)

    def test_bad_values_are_one_line_input_errors(self):
        for args in (["--max-error=-0.01"], ["--max-error", "2"], ["--max-error", "0.01", "--reference"], ["--dolly", "0"]):
            p = run("render", self.ml, "-o", path("bad.npy"), *args, check=False)
            self.assertEqual(p.returncode, 2, (args, p.stderr))
            self.assertEqual(len(p.stderr.strip().splitlines()), 1, (args, p.stderr))
            self.assertFalse(os.path.exists(path("bad.npy")))

    def test_dolly_puts_the_camera_inside(self):
        inside = path("inside.npy")
        run("render", self.ml, "-o", inside, "--dolly", "10", "--width", "32", "--height", "32")
        img = np.load(inside)
        self.assertTrue(np.isfinite(img).all())
        self.assertGreater(float(img[..., 3].min()), 0.0)  # every ray starts inside the volume

    def test_non_finite_voxels_are_transparent_and_reported_once(self):
        n = 24
        v = np.fromfunction(lambda z, y, x: (x + y + z) / (3.0 * (n - 1)), (n, n, n)).astype("<f4")
        v[5, 5, 5] = np.nan
        v[10, 8, 16] = np.inf  # on the x = 16 brick face at --brick 8
        v[8, 8, 8] = -np.inf   # on a brick corner
        raw = path("bad.raw")
        v.tofile(raw)
        stats = path("bad.json")
        out = path("bad_img.npy")
        p = run("render", raw, "--dims", f"{n},{n},{n}", "--dtype", "f32", "-o", out, "--frames", "3", "--brick", "8",
                "--no-empty-skip", "--stats", stats, "--width", "32", "--height", "32")
        notes = [l for l in p.stderr.splitlines() if "NaN/Inf" in l]
        self.assertEqual(len(notes), 1, p.stderr)
        self.assertIn("3 NaN/Inf voxels", notes[0])
        self.assertEqual(json.load(open(stats))["non_finite_voxels"], 3)
        self.assertTrue(np.isfinite(np.load(out)).all())


if __name__ == "__main__":
    vxtest.main()
