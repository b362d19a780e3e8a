#!/usr/bin/python3
"""Integration tests: drive the voxstream binary on generated volumes.

usage: test_cli.py VOXSTREAM_BINARY SCRATCH_DIR
"""
import json
import os
import unittest

import numpy as np

import vxtest
from vxtest import path, run







class Make(unittest.TestCase):
    def test_every_kind_to_hdf5_and_raw(self):
        import h5py
        for kind in ["marschner-lobb", "sphere", "box", "shells", "supernova", "plume"]:
            h5 = path(f"{kind}.h5")
            run("make", kind, "-o", f"{h5}:/density", "--dims", "17,13,9")
            with h5py.File(h5, "r") as f:
                d = f["density"][...]
                self.assertEqual(d.shape, (9, 13, 17))  # (z, y, x)
                self.assertEqual(d.dtype, np.float32)
                self.assertGreaterEqual(d.min(), 0.0)
                self.assertLessEqual(d.max(), 1.0)
            raw = path(f"{kind}.raw")
            run("make", kind, "-o", raw, "--dims", "17,13,9", "--dtype", "u8")
            with open(raw + ".json") as f:
                side = json.load(f)
            self.assertEqual(side["dims"], [17, 13, 9])
            self.assertEqual(os.path.getsize(raw), 17 * 13 * 9)

    def test_info_reports_dims_and_dtype(self):
        h5 = path("info.h5")
        run("make", "sphere", "-o", f"{h5}:/v", "--dims", "10,11,12", "--dtype", "u16")
        out = run("info", f"{h5}:/v").stdout
        self.assertIn("10", out)
        self.assertIn("u16", out)


class Render(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.h5 = path("ml.h5")
        run("make", "marschner-lobb", "-o", f"{cls.h5}:/density", "--dims", "41,41,41")

    def test_png_and_npy_outputs(self):
        png, npy = path("ml.png"), path("ml.npy")
        run("render", f"{self.h5}:/density", "-o", png, "--width", 64, "--height", 48)
        with open(png, "rb") as f:
            self.assertEqual(f.read(8), b"\x89PNG\r\n\x1a\n")
        run("render", f"{self.h5}:/density", "-o", npy, "--width", 64, "--height", 48)
        img = np.load(npy)
        self.assertEqual(img.shape, (48, 64, 4))
        self.assertEqual(img.dtype, np.float32)
        self.assertGreater(img[..., 3].max(), 0.5)
        # premultiplied: color never exceeds alpha
        self.assertTrue(np.all(img[..., :3] <= img[..., 3:4] + 1e-6))

    def test_row_zero_is_the_top_and_hdf5_is_zyx(self):
        # A volume bright only where y is large shows up in the top rows (view-up +y), read
        # the same from raw (x fastest) and from HDF5 (z, y, x) as h5py writes it.
        import h5py
        vol = np.zeros((8, 16, 12), np.float32)  # (z, y, x)
        vol[:, 8:, :] = 1.0
        raw = path("top.raw")
        vol.tofile(raw)
        h5 = path("top.h5")
        with h5py.File(h5, "w") as f:
            f["v"] = vol
        images = []
        for src in ([raw, "--dims", "12,16,8", "--dtype", "f32"], [f"{h5}:/v"]):
            out = path("top.npy")
            run("render", *src, "-o", out, "--width", 40, "--height", 40, "--tf", "grayscale", "--ortho")
            img = np.load(out)
            images.append(img)
            alpha = img[..., 3]
            self.assertGreater(alpha[:20].sum(), 10 * alpha[20:].sum() + 1e-3)
        np.testing.assert_array_equal(images[0], images[1])

    def test_chunked_hdf5_with_a_userblock_reads_the_same(self):
        # Chunks are read with pread at HDF5's address plus the userblock: a file with one
        # (h5py userblock_size) must give the same image as the same data without it.
        import h5py
        z, y, x = np.indices((20, 18, 22))
        vol = np.sin(x * 0.4) * np.cos(y * 0.3) + z * 0.05
        images = []
        for name, kw in (("plain.h5", {}), ("ub.h5", {"userblock_size": 1024})):
            h5 = path(name)
            with h5py.File(h5, "w", **kw) as f:
                f.create_dataset("v", data=vol.astype(np.float32), chunks=(8, 8, 8), compression="gzip", shuffle=True)
            out = path(name + ".npy")
            run("render", f"{h5}:/v", "-o", out, "--width", 32, "--height", 32, "--brick", 8, "--memory", "512K")
            images.append(np.load(out))
        self.assertGreater(images[0][..., 3].max(), 0.1)
        np.testing.assert_array_equal(images[0], images[1])

    def test_stats_json(self):
        stats = path("stats.json")
        run("render", f"{self.h5}:/density", "-o", path("s.png"), "--width", 32, "--height", 32,
            "--brick", 16, "--memory", "512K", "--stats", stats)
        with open(stats) as f:
            s = json.load(f)
        self.assertEqual(s["bricks"]["total"], 27)
        self.assertGreater(s["samples"], 0)
        self.assertGreater(s["fragments"], 0)
        stages = {st["stage"] for st in s["stages"]}
        for name in ("read", "map", "partition", "sort", "reduce", "stitch"):
            self.assertIn(name, stages)

    def test_resident_and_streamed_frames_are_identical(self):
        # --memory decides whether the volume is held in memory; the image must not change.
        a, b = path("res.npy"), path("str.npy")
        run("render", f"{self.h5}:/density", "-o", a, "--width", 48, "--height", 40, "--brick", 8,
            "--azimuth", 33, "--frames", 2)
        run("render", f"{self.h5}:/density", "-o", b, "--width", 48, "--height", 40, "--brick", 8,
            "--azimuth", 33, "--memory", "512K")  # (streamed: the volume is over half of what the frame leaves)
        np.testing.assert_array_equal(np.load(a), np.load(b))

    def test_verbose_prints_stage_times(self):
        p = run("render", f"{self.h5}:/density", "-o", path("v.png"), "--width", 32, "--height", 32, "-v")
        self.assertIn("map", p.stderr)
        self.assertIn("reduce", p.stderr)

    def test_transfer_functions_color_what_they_say(self):
        # Through a constant volume every sample has the same value v, so a DVR pixel is the
        # TF's color at v times its alpha (premultiplied), and alpha is the homogeneous medium's
        # 1 - (1 - a(v))^(L / unit); MIP shows the TF's color of the ray's largest value.
        n, v = 16, 0.65
        const = path("const.raw")
        np.full((n, n, n), v, np.float32).tofile(const)
        block = path("block.raw")
        vol = np.full((n, n, n), 0.25, np.float32)
        vol[4:12, 6:10, 6:10] = 0.8  # (z, y, x): on the central ray, off the ray through x = y = 2
        vol.tofile(block)
        size = 33  # odd: the center pixel's ray runs down the volume's center line
        # --ortho: the parallel scale is the bounding sphere's radius, over half the height.
        pixel = 2 * (0.5 * np.sqrt(3 * (n - 1) ** 2)) / size
        corner = (int(size / 2 + (7.5 - 2) / pixel), int(size / 2 - (7.5 - 2) / pixel))  # (row, col) at x = y = 2

        def center(src, *args):
            out = path("tf.npy")
            run("render", src, "--dims", f"{n},{n},{n}", "--dtype", "f32", "-o", out, "--width", size, "--height", size,
                "--ortho", *args)
            return np.load(out)

        def unpremultiplied(px):
            self.assertGreater(px[3], 0.5)
            return px[:3] / px[3]

        # A preset file: blue at 0 to red at 1 in RGB, opacity 0 to 0.2.
        preset = path("preset.json")
        with open(preset, "w") as f:
            json.dump([{"Name": "t", "ColorSpace": "RGB", "RGBPoints": [0, 0, 0, 1, 1, 1, 0, 0],
                        "Points": [0, 0, 0.5, 0, 1, 0.2, 0.5, 0]}], f)
        px = center(const, "--tf", preset, "--tf-range", "0,1")[size // 2, size // 2]
        np.testing.assert_allclose(unpremultiplied(px), [v, 0, 1 - v], atol=4e-3)
        unit = np.sqrt(3 * (n - 1) ** 2) / (n - 1)  # ParaView's default: the diagonal over the cube root of the cells
        self.assertAlmostEqual(px[3], 1 - (1 - 0.2 * v) ** ((n - 1) / unit), delta=2e-3)

        # A built-in over --tf-range: v sits at 3/4 of [0.2, 0.8] (matplotlib's viridis samples,
        # which the built-in interpolates in RGB).
        from matplotlib import colormaps
        samples = np.array(colormaps["viridis"].colors)
        at = 0.75 * 255
        want = samples[int(at)] + (at - int(at)) * (samples[int(at) + 1] - samples[int(at)])
        img = center(const, "--tf", "viridis", "--tf-range", "0.2,0.8")
        np.testing.assert_allclose(unpremultiplied(img[size // 2, size // 2]), want, atol=4e-3)

        # MIP, gray over [0, 1]: the value itself, opaque.
        img = center(block, "--mode", "mip", "--tf", "grayscale", "--tf-range", "0,1")
        np.testing.assert_allclose(img[size // 2, size // 2], [0.8, 0.8, 0.8, 1], atol=4e-3)
        np.testing.assert_allclose(img[corner], [0.25, 0.25, 0.25, 1], atol=4e-3)

    def test_help_for_every_subcommand(self):
        # Every subcommand `voxstream --help` lists (the names under "Subcommands:").
        top = run("--help").stdout
        self.assertIn("Usage: voxstream [OPTIONS] SUBCOMMAND", top)
        listed = top[top.index("Subcommands:"):].splitlines()[1:]
        names = [line.split()[0] for line in listed if line.startswith("  ") and line.strip()]
        self.assertLessEqual({"make", "info", "render", "brick", "profile", "compare", "version"}, set(names))
        for sub in names:
            p = run(sub, "--help")
            self.assertEqual(p.returncode, 0)
            self.assertIn(f"Usage: voxstream {sub} ", p.stdout)  # the name, not the binary's path
            self.assertIn("-h,--help", p.stdout)
            self.assertEqual(p.stderr, "")

    def test_unknown_subcommands_and_bad_option_values_are_one_line_errors(self):
        p = run("bogus", check=False)
        self.assertEqual((p.returncode, p.stderr),
                         (2, "voxstream: error: unknown command 'bogus'; the commands: make, info, render, brick, profile, "
                             "compare, version\n"))
        p = run(check=False)
        self.assertEqual((p.returncode, p.stderr),
                         (2, "voxstream: error: a command is required: make, info, render, brick, profile, compare, version "
                             "(see --help)\n"))
        for args, says in ((["--threads", "2147483647"], "--threads: Value 2147483647 not in range 0 to 4096"),
                           (["--slots", "100000000"], "--slots: Value 100000000 not in range 1 to 1024"),
                           (["--slots", "-1"], "--slots: Value -1 not in range 1 to 1024"),
                           (["--slots", "4294967295"], "--slots: Value 4294967295 not in range 1 to 1024"),
                           (["--partition", "spiral"], "--partition: spiral not in {round-robin,tiles}"),
                           (["--mpi-timeout", "-1"], "--mpi-timeout: Value -1 not in range 0 to 86400"),
                           (["--background", "2,0,0"], "--background: '2,0,0': each value must lie in [0, 1] (or none)")):
            p = run("render", "in.h5:/v", "-o", path("never.png"), *args, check=False)
            self.assertEqual(p.returncode, 2, args)
            self.assertEqual(p.stderr, f"voxstream render: error: {says} (see voxstream render --help)\n")
            self.assertFalse(os.path.exists(path("never.png")))

    def test_stats_and_profile_json_to_stdout(self):
        # "-" is stdout, not a file named "-".
        p = run("render", f"{self.h5}:/density", "-o", path("o.png"), "--width", 16, "--height", 16, "--stats", "-",
                cwd=vxtest.SCRATCH)
        self.assertEqual(json.loads(p.stdout)["width"], 16)
        p = run("profile", f"{self.h5}:/density", "--frames", 2, "--width", 16, "--height", 16, "--json", "-",
                cwd=vxtest.SCRATCH)
        self.assertEqual(json.loads(p.stdout)["frames"], 2)
        self.assertFalse(os.path.exists(path("-")))


class BadInput(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        import h5py
        cls.h5 = path("bad.h5")
        with h5py.File(cls.h5, "w") as f:
            f["vol"] = np.ones((4, 4, 4), np.float32)
            f["flat"] = np.ones((4, 4), np.float32)
            f["names"] = np.array([b"a", b"b"], dtype="S1")
        cls.badtf = path("bad_tf.json")
        with open(cls.badtf, "w") as f:
            f.write('{"RGBPoints": [0, 0, 0')

    def expect_error(self, *args, mention):
        out = path("never.png")
        if os.path.exists(out):
            os.remove(out)
        p = run("render", *args, "-o", out, check=False)
        self.assertNotEqual(p.returncode, 0, p.stderr)
        lines = [l for l in p.stderr.splitlines() if l.strip()]
        self.assertEqual(len(lines), 1, p.stderr)
        self.assertIn(mention, lines[0])
        self.assertFalse(os.path.exists(out))
        leftovers = [n for n in os.listdir(vxtest.SCRATCH) if n.startswith(".never")]
        self.assertEqual(leftovers, [])

    def test_missing_file(self):
        self.expect_error(path("nope.h5") + ":/vol", mention="nope.h5")

    def test_missing_dataset(self):
        self.expect_error(f"{self.h5}:/missing", mention="missing")

    def test_two_dimensional_dataset(self):
        self.expect_error(f"{self.h5}:/flat", mention="flat")

    def test_non_numeric_dataset(self):
        self.expect_error(f"{self.h5}:/names", mention="names")

    def test_malformed_tf_json(self):
        self.expect_error(f"{self.h5}:/vol", "--tf", self.badtf, mention="bad_tf.json")

    def test_zero_width(self):
        self.expect_error(f"{self.h5}:/vol", "--width", 0, mention="width")

    def test_zero_and_negative_step(self):
        self.expect_error(f"{self.h5}:/vol", "--step", 0, mention="step")
        self.expect_error(f"{self.h5}:/vol", "--step", -1, mention="step")

    def test_unknown_output_extension(self):
        p = run("render", f"{self.h5}:/vol", "-o", path("x.tiff"), check=False)
        self.assertEqual(p.returncode, 2)
        self.assertFalse(os.path.exists(path("x.tiff")))

    def test_cuda_backend_without_a_device_is_an_error_not_a_fallback(self):
        # CI has no GPU (and may be a build without CUDA): --backend cuda must say so.
        p = run("render", f"{self.h5}:/vol", "--backend", "cuda", "-o", path("z.png"), check=False)
        if p.returncode == 0:
            self.skipTest("a CUDA device is visible here")
        self.assertEqual(p.returncode, 2, p.stderr)
        lines = [l for l in p.stderr.splitlines() if l.strip()]
        self.assertEqual(len(lines), 1, p.stderr)
        self.assertIn("--backend cuda", lines[0])
        self.assertFalse(os.path.exists(path("z.png")))

    def test_backend_and_gpu_options_are_checked(self):
        self.expect_error(f"{self.h5}:/vol", "--backend", "opencl", mention="--backend")
        self.expect_error(f"{self.h5}:/vol", "--reduce-on", "disk", mention="--reduce-on")
        self.expect_error(f"{self.h5}:/vol", "--backend", "cpu", "--reduce-on", "gpu", mention="--reduce-on gpu")
        self.expect_error(f"{self.h5}:/vol", "--streams", 0, mention="--streams")
        self.expect_error(f"{self.h5}:/vol", "--gpu-memory", "lots", mention="--gpu-memory")

    def test_ert_scope_is_checked(self):
        self.expect_error(f"{self.h5}:/vol", "--ert-scope", "sideways", mention="--ert-scope")
        self.expect_error(f"{self.h5}:/vol", "--ert-scope", "ray", "--max-error", "0.01", mention="--max-error")
        self.expect_error(f"{self.h5}:/vol", "--ert-scope", "ray", "--backend", "cuda", mention="--backend cuda")

    def test_auto_backend_is_cuda_exactly_where_a_gpu_is_visible(self):
        # --backend auto (the default): CUDA when this build has it and sees a device, else CPU.
        version = run("version").stdout
        gpu = "cuda backend: built" in version and "cuda device 0:" in version
        p = run("render", f"{self.h5}:/vol", "-o", path("auto.npy"), "--stats", path("auto.json"))
        with open(path("auto.json")) as f:
            stats = json.load(f)
        self.assertEqual(stats["backend"], "cuda" if gpu else "cpu", version)

    def test_progress_bar_on_long_renders(self):
        # Over 256 MiB of float voxels: --progress draws the bar (a terminal gets it unasked).
        big = path("progress.h5")
        run("make", "sphere", "-o", f"{big}:/v", "--dims", "408,408,408", "--dtype", "u8")
        p = run("render", f"{big}:/v", "-o", path("progress.png"), "--width", 32, "--height", 32, "--step", 4,
                "--progress", "--backend", "cpu")
        self.assertIn("render [", p.stderr)
        self.assertIn("100%", p.stderr)
        q = run("render", f"{big}:/v", "-o", path("quiet.png"), "--width", 32, "--height", 32, "--step", 4, "--backend", "cpu")
        self.assertNotIn("render [", q.stderr)  # stderr is a pipe here
        os.remove(big)

    def test_output_never_overwrites_a_file_the_input_reads(self):
        # A raw volume whose data file is named like an image, opened through its sidecar.
        raw = path("looks_like.png")
        run("make", "sphere", "-o", raw, "--dims", "8,8,8", "--dtype", "u8")
        before = open(raw, "rb").read()
        p = run("render", raw + ".json", "-o", raw, check=False)
        self.assertEqual(p.returncode, 2, p.stderr)
        self.assertIn("refusing to overwrite", p.stderr)
        self.assertEqual(open(raw, "rb").read(), before)

    def test_lod_must_be_an_integer_level(self):
        for bad in ("1e10", "-1", "2.5", "99999999999"):
            self.expect_error(f"{self.h5}:/vol", "--lod", bad, mention="--lod")

    def test_bad_input_exits_with_status_2(self):
        p = run("render", path("nope.h5") + ":/vol", "-o", path("y.png"), check=False)
        self.assertEqual(p.returncode, 2)


if __name__ == "__main__":
    vxtest.main()
