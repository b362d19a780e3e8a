#!/usr/bin/python3
"""ParaView's conventions through the voxstream binary, without ParaView (tests/cli/test_paraview.py
compares with pvpython itself): the camera options against hand-derived views, the refused
contradictions, the default opacity unit, presets picked by name, Step, indexed and own-range
presets, and RGBA PNGs under --background none read back byte for byte.

usage: test_conventions.py VOXSTREAM_BINARY SCRATCH_DIR
"""
import json
import os
import struct
import unittest
import zlib

import numpy as np

import vxtest
from vxtest import path, run

HERE = os.path.dirname(os.path.abspath(__file__))
PVCC = os.path.join(HERE, "..", "stages", "cameras", "paraview_5_11.pvcc")


def stats(*args):
    return json.loads(run("render", *args, "--stats", "-").stdout)


def read_png(name):
    """(color type, bit depth, rows as a (h, w, channels) uint8 array) of an 8-bit PNG, decoded
    with zlib and struct (filters 0-4 undone as the PNG specification defines them)."""
    with open(name, "rb") as f:
        data = f.read()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    pos, idat, header = 8, b"", None
    while pos < len(data):
        length, kind = struct.unpack(">I4s", data[pos:pos + 8])
        body = data[pos + 8:pos + 8 + length]
        if kind == b"IHDR":
            header = struct.unpack(">IIBBBBB", body)
        elif kind == b"IDAT":
            idat += body
        pos += 12 + length
    width, height, depth, color, _, _, interlace = header
    assert depth == 8 and interlace == 0
    channels = {0: 1, 2: 3, 4: 2, 6: 4}[color]
    raw = zlib.decompress(idat)
    stride = width * channels
    rows, prev = [], bytearray(stride)
    for y in range(height):
        kind, line = raw[y * (stride + 1)], bytearray(raw[y * (stride + 1) + 1:(y + 1) * (stride + 1)])
        for i in range(stride):
            a = line[i - channels] if i >= channels else 0
            b = prev[i]
            c = prev[i - channels] if i >= channels else 0
            if kind == 1:
                line[i] = (line[i] + a) & 255
            elif kind == 2:
                line[i] = (line[i] + b) & 255
            elif kind == 3:
                line[i] = (line[i] + (a + b) // 2) & 255
            elif kind == 4:
                p = a + b - c
                pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                line[i] = (line[i] + (a if pa <= pb and pa <= pc else b if pb <= pc else c)) & 255
        rows.append(bytes(line))
        prev = line
    return color, depth, np.frombuffer(b"".join(rows), np.uint8).reshape(height, width, channels)


def refused(test, args, *names):
    """The render is refused: exit 2, one stderr line holding each of names, and no output."""
    out = path("refused.png")
    if os.path.exists(out):
        os.remove(out)
    p = run("render", *args, "-o", out, "--width", 8, "--height", 8, check=False)
    test.assertEqual(p.returncode, 2, p.stderr)
    lines = p.stderr.strip().splitlines()
    test.assertEqual(len(lines), 1, p.stderr)
    for n in names:
        test.assertIn(n, lines[0])
    test.assertFalse(os.path.exists(out))
    return lines[0]


class Camera(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        # An asymmetric volume: one bright block in the +x+y+z corner of a 16x12x8 grid with
        # anisotropic spacing, so that every view shows it in a known quadrant.
        cls.dims, cls.spacing = (16, 12, 8), (1.0, 1.5, 2.0)
        vol = np.zeros(cls.dims[::-1], np.uint8)
        vol[5:8, 8:12, 11:16] = 255
        cls.raw = path("corner.raw")
        vol.tofile(cls.raw)
        cls.args = [cls.raw, "--dims", "16,12,8", "--dtype", "u8", "--spacing", "1,1.5,2"]
        cls.center = np.array([7.5, 8.25, 7.0])  # the bounds' center
        cls.block = np.array([13.0, 14.25, 12.0])  # the block's center (voxels 11..15, 8..11, 5..7)

    def quadrant(self, *options):
        """Signs (right, up) of where the block lands in a MIP: +1 right of / above the center."""
        out = path("view.npy")
        run("render", *self.args, "-o", out, "--width", 64, "--height", 64, "--mode", "mip", "--tf", "grayscale", *options)
        img = np.load(out)[..., 0]
        ys, xs = np.nonzero(img > 0.5 * img.max())
        return int(np.sign(xs.mean() - 31.5)), int(-np.sign(ys.mean() - 31.5))

    def test_views_look_along_their_axis_with_paraviews_view_up(self):
        # ParaView's toolbar: +x looks down +x (from -x) with view-up +z; right = forward x up.
        radius = 0.5 * np.linalg.norm([15, 11 * 1.5, 7 * 2.0])
        distance = radius / np.sin(np.radians(15))
        for view, forward, up in (("+x", [1, 0, 0], [0, 0, 1]), ("-x", [-1, 0, 0], [0, 0, 1]), ("+y", [0, 1, 0], [0, 0, 1]),
                                  ("-y", [0, -1, 0], [0, 0, 1]), ("+z", [0, 0, 1], [0, 1, 0]), ("-z", [0, 0, -1], [0, 1, 0])):
            with self.subTest(view=view):
                forward, up = np.array(forward, float), np.array(up, float)
                cam = stats(*self.args, "-o", path("v.png"), "--width", 8, "--height", 8, "--view", view)["camera"]
                np.testing.assert_allclose(cam["focal_point"], self.center, atol=1e-12)
                np.testing.assert_allclose(cam["position"], self.center - distance * forward, atol=1e-9)
                np.testing.assert_allclose(cam["view_up"], up, atol=1e-12)
                right = np.cross(forward, up)
                offset = self.block - self.center
                want = (int(np.sign(offset @ right)), int(np.sign(offset @ up)))
                self.assertEqual(self.quadrant("--view", view), want)

    def test_turns_follow_the_set_up_camera(self):
        # From --view +x (camera on the -x side, right -y, up +z): vtkCamera::Azimuth turns the
        # position about the view-up, right-handed: azimuth 90 puts the camera on the -y side,
        # looking down +y with right +x.
        cam = stats(*self.args, "-o", path("v.png"), "--view", "+x", "--azimuth", "90")["camera"]
        d = np.array(cam["focal_point"]) - np.array(cam["position"])
        np.testing.assert_allclose(d / np.linalg.norm(d), [0, 1, 0], atol=1e-12)
        self.assertEqual(self.quadrant("--view", "+x", "--azimuth", "90"), (1, 1))
        # Roll 180 turns the image upside down and mirrors it: both signs flip.
        self.assertEqual(self.quadrant("--view", "+x", "--roll", "180"), (1, -1))
        # --position/--focal-point/--view-up replace the reset camera's: looking down -x from +x.
        options = ["--position", "60,8.25,7", "--focal-point", "7.5,8.25,7", "--view-up", "0,0,1"]
        cam = stats(*self.args, "-o", path("v.png"), *options)["camera"]
        np.testing.assert_allclose(cam["position"], [60, 8.25, 7], atol=1e-12)
        self.assertEqual(self.quadrant(*options), (1, 1))  # right = (-1,0,0) x (0,0,1) = +y

    def test_a_paraview_camera_file_is_the_camera(self):
        cam = stats(*self.args, "-o", path("v.png"), "--camera", PVCC)["camera"]
        np.testing.assert_allclose(cam["position"], [40, -30, 25], atol=1e-12)
        np.testing.assert_allclose(cam["focal_point"], [10, 5, 2.5], atol=1e-12)
        self.assertEqual(cam["view_angle"], 25)
        self.assertEqual(cam["parallel_scale"], 7.5)
        self.assertTrue(cam["parallel"])  # CameraParallelProjection 1
        zoomed = stats(*self.args, "-o", path("v.png"), "--camera", PVCC, "--zoom", "2")["camera"]
        self.assertEqual(zoomed["parallel_scale"], 3.75)
        self.assertEqual(zoomed["view_angle"], 25)

    def test_view_angle_narrows_the_fitted_camera(self):
        base = stats(*self.args, "-o", path("v.png"), "--view", "-y")["camera"]
        cam = stats(*self.args, "-o", path("v.png"), "--view", "-y", "--view-angle", "20")["camera"]
        np.testing.assert_allclose(cam["position"], base["position"], atol=1e-12)
        self.assertEqual(cam["view_angle"], 20)

    def test_contradictions_are_refused(self):
        refused(self, [*self.args, "--view-up", "0,0,1"], "--view-up 0,0,1 is parallel to the view direction 0,0,-1")
        refused(self, [*self.args, "--view", "+y", "--view-up", "0,-2,0"], "--view-up 0,-2,0 is parallel")
        refused(self, [*self.args, "--position", "1,2,3", "--focal-point", "1,2,3"],
                "--position 1,2,3 and --focal-point 1,2,3: the camera position 1,2,3 is the focal point")
        refused(self, [*self.args, "--position", "7.5,8.25,7"], "--position 7.5,8.25,7: the camera position")
        refused(self, [*self.args, "--view-up", "0,0,0"], "--view-up 0,0,0: the view-up must not be zero")
        refused(self, [*self.args, "--camera", PVCC, "--view", "+x"], "--camera and --view exclude each other")
        refused(self, [*self.args, "--view-angle", "180"], "--view-angle 180")
        refused(self, [*self.args, "--view", "x"], "--view")
        bad = path("bad.pvcc")
        with open(bad, "w") as f:
            f.write("<PVCameraConfiguration><Proxy group='views' type='RenderView'>")
        refused(self, [*self.args, "--camera", bad], bad)
        refused(self, [*self.args, "--camera", path("missing.pvcc")], path("missing.pvcc"))


class OpacityUnit(unittest.TestCase):
    def test_default_is_the_diagonal_over_the_cube_root_of_the_cells(self):
        # ParaView 5.11's vtkPVImageVolumeRepresentation: the bounds' diagonal / cbrt(cells),
        # hand-computed for the CT of issue 25 and another anisotropic grid.
        for dims, spacing in (((256, 256, 108), (0.957, 0.957, 1.5)), ((17, 40, 9), (2.0, 0.5, 3.0))):
            with self.subTest(dims=dims):
                raw = path("unit.raw")
                with open(raw, "wb") as f:
                    f.truncate(int(np.prod(dims)))
                args = [raw, "--dims", ",".join(map(str, dims)), "--dtype", "u8", "--spacing", ",".join(map(str, spacing))]
                got = stats(*args, "-o", path("u.png"), "--width", 4, "--height", 4)["opacity_unit"]
                cells = np.array(dims) - 1
                want = np.linalg.norm(cells * np.array(spacing)) / np.cbrt(np.prod(cells))
                self.assertAlmostEqual(got, want, places=12)
        self.assertAlmostEqual(np.linalg.norm([255 * 0.957, 255 * 0.957, 107 * 1.5]) / np.cbrt(255 * 255 * 107),
                               1.99, places=2)  # issue 25's figure
        given = stats(*args, "-o", path("u.png"), "--width", 4, "--height", 4, "--opacity-unit", "0.5")["opacity_unit"]
        self.assertEqual(given, 0.5)


class Presets(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.n = 6
        vol = np.full((cls.n,) * 3, 1000, np.int16)
        cls.raw = path("hu.raw")
        vol.tofile(cls.raw)
        cls.args = [cls.raw, "--dims", f"{cls.n},{cls.n},{cls.n}", "--dtype", "i16", "--mode", "mip"]
        cls.collection = path("collection.json")
        with open(cls.collection, "w") as f:
            json.dump([{"Name": "Red", "RGBPoints": [0, 1, 0, 0, 1, 1, 0, 0]},
                       {"Name": "Green to blue, HU", "ColorSpace": "RGB", "RGBPoints": [-1000, 0, 1, 0, 3000, 0, 0, 1]},
                       {"Name": "Steps", "ColorSpace": "Step", "RGBPoints": [0, 1, 0, 0, 0.5, 0, 1, 0, 1, 0, 0, 1]},
                       {"Name": "Labels", "IndexedColors": [1, 1, 0, 0, 1, 1], "Annotations": [0, "air", 1000, "bone"]}], f)

    def color(self, tf, *options):
        out = path("p.npy")
        run("render", *self.args, "-o", out, "--width", 8, "--height", 8, "--tf", tf, *options)
        return np.load(out)[4, 4, :3]

    def test_a_collection_without_a_name_is_refused_listing_the_names(self):
        refused(self, [*self.args, "--tf", self.collection],
                f"{self.collection}: holds 4 presets, pick one with {self.collection}:NAME: \"Red\", \"Green to blue, HU\", "
                "\"Steps\", \"Labels\"")
        refused(self, [*self.args, "--tf", f"{self.collection}:Blue"], "no preset named \"Blue\" among its 4 presets")

    def test_file_name_picks_a_preset(self):
        np.testing.assert_allclose(self.color(f"{self.collection}:Red", "--tf-range", "0,2000"), [1, 0, 0], atol=1e-6)
        # Over an explicit range 0..2000, 1000 HU sits half-way: the mix of green and blue.
        np.testing.assert_allclose(self.color(f"{self.collection}:Green to blue, HU", "--tf-range", "0,2000"), [0, 0.5, 0.5],
                                   atol=2e-3)

    def test_preset_range_keeps_the_presets_units(self):
        # 1000 HU on -1000..3000: half-way, whatever the data's range.
        np.testing.assert_allclose(self.color(f"{self.collection}:Green to blue, HU", "--tf-range", "preset"), [0, 0.5, 0.5],
                                   atol=2e-3)
        refused(self, [*self.args, "--tf", "viridis", "--tf-range", "preset"], "viridis is a built-in, which has no range of its own")

    def test_step_and_indexed_presets(self):
        # Step: each point's color holds from the point before it up to the point, no blend:
        # 1000 just below the middle point is green, just above it blue.
        np.testing.assert_allclose(self.color(f"{self.collection}:Steps", "--tf-range", "0,2100"), [0, 1, 0], atol=1e-6)
        np.testing.assert_allclose(self.color(f"{self.collection}:Steps", "--tf-range", "0,1900"), [0, 0, 1], atol=1e-6)
        # Indexed: 1000 is annotated "bone", the second color; its own range is 0..1000.
        np.testing.assert_allclose(self.color(f"{self.collection}:Labels", "--tf-range", "preset"), [0, 1, 1], atol=1e-6)
        np.testing.assert_allclose(self.color(f"{self.collection}:Labels", "--tf-range", "-5000,5000"), [0, 1, 1], atol=1e-6)


class Transparency(unittest.TestCase):
    def test_background_none_writes_straight_rgba(self):
        n = 24
        src = path("sphere.raw")
        run("make", "sphere", "-o", src, "--dims", f"{n},{n},{n}", "--dtype", "u8")
        common = [src, "--width", 40, "--height", 32, "--tf", "viridis"]
        run("render", *common, "-o", path("t.npy"))
        run("render", *common, "-o", path("t.png"), "--background", "none")
        run("render", *common, "-o", path("o.png"))
        premultiplied = np.load(path("t.npy"))  # (h, w, 4) premultiplied RGBA
        color, _, rgba = read_png(path("t.png"))
        self.assertEqual(color, 6)  # RGBA
        self.assertEqual(rgba.shape, (32, 40, 4))
        alpha = premultiplied[..., 3]
        self.assertTrue((alpha < 0.99).any() and (alpha > 0.2).any())  # partly transparent pixels to check
        np.testing.assert_array_less(np.abs(rgba[..., 3] / 255.0 - alpha), 0.5 / 255 + 1e-6)
        # Straight color: premultiplied / alpha, where alpha leaves the color meaningful.
        shown = alpha > 0.05
        straight = premultiplied[..., :3][shown] / alpha[shown][:, None]
        # (8-bit rounding of the straight color; of the premultiplied one: 0.5/255 over alpha)
        self.assertTrue((np.abs(rgba[..., :3][shown] / 255.0 - straight) <= 0.5 / 255 + 1e-6).all())
        self.assertTrue((rgba[alpha == 0] == 0).all())  # nothing there: transparent black
        # Any other background: RGB over it, as before.
        color, _, rgb = read_png(path("o.png"))
        self.assertEqual(color, 2)
        np.testing.assert_array_less(np.abs(rgb / 255.0 - premultiplied[..., :3]), 0.5 / 255 + 1e-6)


class Help(unittest.TestCase):
    def test_help_says_how_the_options_combine(self):
        text = " ".join(run("render", "--help").stdout.split())
        for needle in ("--view", "--position", "--focal-point", "--view-up", "--roll", "--view-angle", "--camera",
                       "then --azimuth, --elevation and --roll turn it", "diagonal over the cube root of the number of cells",
                       "FILE:NAME", "straight alpha", "LO,HI|preset"):
            self.assertIn(needle, text)


if __name__ == "__main__":
    vxtest.main()
