#!/usr/bin/python3
"""Rendering brick stores: level 0 equals the source, statistics skip unread bricks without
changing a pixel, levels of detail are chosen by the pixels, stats report what was read.

usage: test_store.py VOXSTREAM_BINARY SCRATCH_DIR
"""
import json
import os
import shutil
import subprocess
import sys
import unittest

import numpy as np

import vxtest
from vxtest import path, run







def stats(name):
    with open(path(name)) as f:
        return json.load(f)


class Store(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.src = path("sn.h5") + ":/density"
        run("make", "supernova", "-o", cls.src, "--dims", "100,90,80")
        cls.store = path("sn_store.h5")
        run("brick", cls.src, "-o", cls.store, "--chunk", "16", "--shuffle")
        # Values below 0.25 transparent: the empty space inside and around the shell.
        cls.tf = path("tf.json")
        with open(cls.tf, "w") as f:
            json.dump({"RGBPoints": [0, 1, 1, 1, 1, 1, 1, 1], "Points": [0, 0, 0.5, 0, 0.25, 0, 0.5, 0, 1, 1, 0.5, 0]}, f)

    def render(self, src, out, *extra):
        run("render", src, "-o", path(out), "--width", 80, "--height", 72, "--azimuth", 30, "--elevation", 20,
            "--tf", self.tf, "--tf-range", "0,1", "--memory", "2M", "--ert", 1, *extra)
        return np.load(path(out))

    def test_level_zero_of_the_store_equals_the_source(self):
        a = self.render(self.src, "src.npy", "--brick", 16)
        b = self.render(self.store, "lod0.npy", "--lod", 0)
        self.assertLessEqual(float(np.abs(a - b).max()), 1e-6)
        c = self.render(self.store + ":/levels/0", "dataset.npy", "--brick", 16)
        self.assertLessEqual(float(np.abs(a - c).max()), 1e-6)

    def test_bricks_unlike_chunks_assemble_exactly(self):
        # Bricks of 24 over chunks of 16: every brick gathers its apron from several chunks.
        a = self.render(self.src, "src24.npy", "--brick", 24)
        b = self.render(self.store, "store24.npy", "--brick", 24, "--lod", 0)
        self.assertLessEqual(float(np.abs(a - b).max()), 1e-6)

    def test_a_truncated_store_is_a_one_line_input_error(self):
        bad = path("truncated.h5")
        with open(self.store, "rb") as f:
            data = f.read()
        with open(bad, "wb") as f:
            f.write(data[: len(data) // 2])
        p = run("render", bad, "-o", path("truncated.png"), check=False)
        self.assertNotEqual(p.returncode, 0)
        lines = [l for l in p.stderr.splitlines() if l.strip()]
        self.assertEqual(len(lines), 1, p.stderr)
        self.assertIn("truncated.h5", lines[0])
        self.assertFalse(os.path.exists(path("truncated.png")))

    def test_rendering_a_volume_larger_than_the_budget_stays_inside_it(self):
        # 512 MiB of float voxels rendered with --memory 64M: peak RSS <= budget + 256 MiB.
        big = path("big_store.h5")
        run("make", "marschner-lobb", "-o", big, "--store", "--dims", "512,512,512", "--chunk", "64")
        script = ("import resource, subprocess, sys; subprocess.run(sys.argv[1:], check=True); "
                  "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)")
        p = subprocess.run([sys.executable, "-c", script, vxtest.BIN, "render", big, "-o", path("big.png"), "--lod", "0",
                            "--memory", "64M", "--width", "256", "--height", "256", "--stats", path("big.json")],
                           capture_output=True, text=True, timeout=600)
        self.assertEqual(p.returncode, 0, p.stderr)
        peak_kib = int(p.stdout.strip().splitlines()[-1])
        self.assertLess(peak_kib * 1024, (64 + 256) * 2**20, f"peak RSS {peak_kib} KiB")
        s = stats("big.json")
        self.assertFalse(s["resident"])
        self.assertGreater(s["io"]["bytes_decoded"], 0)

    def test_statistics_skip_unread_bricks_without_changing_a_pixel(self):
        a = self.render(self.store, "skip.npy", "--lod", 0, "--stats", path("skip.json"))
        b = self.render(self.store, "noskip.npy", "--lod", 0, "--no-empty-skip", "--stats", path("noskip.json"))
        np.testing.assert_array_equal(a, b)
        s, n = stats("skip.json"), stats("noskip.json")
        self.assertGreater(s["bricks"]["skipped_by_stats"], 0)
        self.assertLess(s["bricks"]["read"], n["bricks"]["read"])
        self.assertLess(s["io"]["bytes_read"], n["io"]["bytes_read"])

    def test_auto_lod_reads_coarser_levels_for_a_distant_view(self):
        self.render(self.store, "near.npy", "--lod", 0, "--stats", path("near.json"))
        self.render(self.store, "far.npy", "--zoom", 0.25, "--stats", path("far.json"))
        near, far = stats("near.json"), stats("far.json")
        levels = far["bricks"]["per_level"]
        self.assertGreater(sum(levels[1:]), 0)
        self.assertLess(far["io"]["bytes_decoded"], near["io"]["bytes_decoded"])

    def test_a_forced_level_beyond_the_pyramid_is_an_input_error(self):
        p = run("render", self.store, "-o", path("bad.png"), "--lod", 99, check=False)
        self.assertEqual(p.returncode, 2)
        self.assertIn("--lod", p.stderr)
        self.assertFalse(os.path.exists(path("bad.png")))

    def test_a_corrupt_chunk_is_a_one_line_input_error(self):
        import h5py
        bad = path("corrupt.h5")
        shutil.copy(self.store, bad)
        with h5py.File(bad, "r+") as f:
            d = f["levels/0"]
            mask, raw = d.id.read_direct_chunk((0, 0, 0))
            raw = bytearray(raw)
            for i in range(8, min(len(raw), 64)):
                raw[i] ^= 0x5A
            d.id.write_direct_chunk((0, 0, 0), bytes(raw), mask)
        p = run("render", bad, "-o", path("corrupt.png"), "--lod", 0, "--no-empty-skip", check=False)
        self.assertEqual(p.returncode, 2, p.stderr)
        lines = [l for l in p.stderr.splitlines() if l.strip()]
        self.assertEqual(len(lines), 1, p.stderr)
        self.assertIn("corrupt", lines[0])
        self.assertFalse(os.path.exists(path("corrupt.png")))


if __name__ == "__main__":
    vxtest.main()
