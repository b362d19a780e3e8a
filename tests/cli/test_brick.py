#!/usr/bin/python3
"""`voxstream brick` end to end: the store read back independently (raw chunks through h5py,
python zstandard, numpy unshuffle), its pyramid, statistics and XDMF sidecar, and the runs that
must leave nothing behind (SIGINT, SIGTERM, SIGHUP, SIGQUIT, a file-size limit, bad options),
plus peak memory.

usage: test_brick.py VOXSTREAM_BINARY SCRATCH_DIR
"""
import os
import random
import resource
import signal
import subprocess
import sys
import time
import unittest
import xml.etree.ElementTree as ET

import h5py
import numpy as np
import zstandard

import vxtest
from vxtest import path, run

MIB = 1 << 20






def leftovers(target):
    """Files at the target, its sidecar, or temporaries of either."""
    folder, name = os.path.split(target)
    stem = os.path.splitext(name)[0]
    if not os.path.isdir(folder or "."):
        return []
    return sorted(f for f in os.listdir(folder or ".")
                  if f in (name, stem + ".xdmf") or f.startswith(f".{name}.tmp-") or f.startswith(f".{stem}.xdmf.tmp-"))


def read_level(store, k):
    """Level k decoded here from its raw chunks, independent of HDF5 filters and voxstream."""
    with h5py.File(store, "r") as f:
        d = f[f"levels/{k}"]
        plist = d.id.get_create_plist()
        filters = [plist.get_filter(i)[0] for i in range(plist.get_nfilters())]
        assert filters[-1] == 32015, filters
        shuffled = filters[:-1] == [h5py.h5z.FILTER_SHUFFLE]
        assert shuffled or filters[:-1] == [], filters
        out = np.zeros(d.shape, d.dtype)
        cz, cy, cx = d.chunks
        dec = zstandard.ZstdDecompressor()
        n = cz * cy * cx
        for z in range(0, d.shape[0], cz):
            for y in range(0, d.shape[1], cy):
                for x in range(0, d.shape[2], cx):
                    mask, raw = d.id.read_direct_chunk((z, y, x))
                    assert mask == 0
                    b = dec.decompress(raw)
                    assert len(b) == n * d.dtype.itemsize  # edge chunks are stored whole
                    a = np.frombuffer(b, np.uint8)
                    if shuffled:
                        a = a.reshape(d.dtype.itemsize, n).T.reshape(-1)
                    chunk = a.view(d.dtype).reshape(cz, cy, cx)
                    part = out[z:z + cz, y:y + cy, x:x + cx]
                    part[...] = chunk[:part.shape[0], :part.shape[1], :part.shape[2]]
                    pad = np.ones(chunk.shape, bool)
                    pad[:part.shape[0], :part.shape[1], :part.shape[2]] = False
                    assert not chunk[pad].any(), "edge padding must be the fill value 0"
        return out, shuffled


def box_filter(a):
    """The format's 2x box filter: each parent averages the children that exist."""
    pad = [(0, s % 2) for s in a.shape]
    p = np.pad(a.astype(np.float64), pad, constant_values=np.nan)
    p = p.reshape(p.shape[0] // 2, 2, p.shape[1] // 2, 2, p.shape[2] // 2, 2)
    m = np.nanmean(p, axis=(1, 3, 5))
    if np.issubdtype(a.dtype, np.integer):
        return np.floor(m + 0.5).astype(a.dtype)  # round half up (values are >= 0 here)
    return m.astype(a.dtype)


def wait_rusage(p, timeout):
    """Waits for p like communicate() and returns (returncode, stderr, ru_maxrss in bytes)."""
    deadline = time.time() + timeout
    while True:
        pid, status, ru = os.wait4(p.pid, os.WNOHANG)
        if pid:
            p.returncode = os.waitstatus_to_exitcode(status)
            err = p.stderr.read()
            p.stderr.close()
            return p.returncode, err, ru.ru_maxrss * 1024
        if time.time() > deadline:
            p.kill()
            raise AssertionError("voxstream brick did not finish")
        time.sleep(0.02)


class Store(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.u16 = path("u16.h5")
        run("make", "shells", "-o", f"{cls.u16}:/density", "--dims", "67,45,93", "--dtype", "u16",
            "--spacing", "0.5,1,2", "--origin", "1,2,3")
        cls.f32 = path("f32.h5")
        run("make", "marschner-lobb", "-o", f"{cls.f32}:/v", "--dims", "50,61,33")
        cls.u8 = path("u8.raw")
        run("make", "sphere", "-o", cls.u8, "--dims", "100,37,70", "--dtype", "u8")
        cls.stores = {
            "u16": (f"{cls.u16}:/density", path("s_u16.h5"), ["--chunk", 32, "--shuffle"]),
            "f32": (f"{cls.f32}:/v", path("s_f32.h5"), ["--chunk", 16, "--zstd", 1]),
            "u8": (cls.u8, path("s_u8.h5"), ["--chunk", 64, "--shuffle", "--zstd", 9]),
        }
        for src, store, opts in cls.stores.values():
            run("brick", src, "-o", store, *opts)

    def source(self, key):
        src = self.stores[key][0]
        if key == "u8":
            return np.fromfile(self.u8, np.uint8).reshape(70, 37, 100)
        fn, ds = src.split(":")
        with h5py.File(fn, "r") as f:
            return f[ds][...]

    def levels(self, key):
        store = self.stores[key][1]
        with h5py.File(store, "r") as f:
            n = int(f.attrs["levels"])
        return [read_level(store, k) for k in range(n)]

    def test_level0_is_the_source_exactly(self):
        for key in self.stores:
            with self.subTest(key):
                (l0, shuffled), *_ = self.levels(key)
                src = self.source(key)
                self.assertEqual(l0.dtype, src.dtype)
                np.testing.assert_array_equal(l0, src)
                # Shuffle is in the pipeline when asked for (for 1-byte types it changes nothing).
                self.assertEqual(shuffled, "--shuffle" in self.stores[key][2])

    def test_each_level_is_a_box_filter_of_the_one_before(self):
        for key in self.stores:
            with self.subTest(key):
                levels = [a for a, _ in self.levels(key)]
                self.assertGreaterEqual(len(levels), 2)
                for k in range(1, len(levels)):
                    expected = box_filter(levels[k - 1])
                    self.assertEqual(levels[k].shape, expected.shape)
                    if levels[k].dtype.kind == "f":
                        np.testing.assert_allclose(levels[k], expected, rtol=1e-6, atol=1e-7)
                    else:
                        np.testing.assert_array_equal(levels[k], expected)
                # The last level fits in one chunk.
                with h5py.File(self.stores[key][1], "r") as f:
                    c = int(f.attrs["chunk"])
                self.assertTrue(all(s <= c for s in levels[-1].shape))
                self.assertFalse(all(s <= c for s in levels[-2].shape))

    def test_stats_bracket_every_chunk_and_its_apron(self):
        for key in self.stores:
            with self.subTest(key):
                store = self.stores[key][1]
                with h5py.File(store, "r") as f:
                    c = int(f.attrs["chunk"])
                    stats = [f[f"stats/{k}"][...] for k in range(int(f.attrs["levels"]))]
                for (level, _), st in zip(self.levels(key), stats):
                    grid = tuple(-(-s // c) for s in level.shape)
                    self.assertEqual(st.shape, grid + (2,))
                    self.assertEqual(st.dtype, np.float64)
                    for z, y, x in np.ndindex(*grid):
                        box = level[z * c:(z + 1) * c + 1, y * c:(y + 1) * c + 1, x * c:(x + 1) * c + 1]
                        self.assertLessEqual(st[z, y, x, 0], box.min())
                        self.assertGreaterEqual(st[z, y, x, 1], box.max())

    def test_attributes(self):
        store = self.stores["u16"][1]
        with h5py.File(store, "r") as f:
            a = f.attrs
            self.assertEqual(a["format"], "voxstream-brick-store")
            self.assertEqual(int(a["format_version"]), 1)
            self.assertEqual(int(a["chunk"]), 32)
            self.assertEqual(int(a["levels"]), len(f["levels"]))
            self.assertEqual(len(f["stats"]), len(f["levels"]))
            self.assertEqual(a["source"], f"{self.u16}:/density")
            np.testing.assert_array_equal(a["spacing"], [0.5, 1, 2])
            np.testing.assert_array_equal(a["origin"], [1, 2, 3])
            src = self.source("u16")
            np.testing.assert_array_equal(a["value_range"], [src.min(), src.max()])
            l1 = f["levels/1"].attrs
            np.testing.assert_array_equal(l1["spacing"], [1, 2, 4])
            np.testing.assert_allclose(l1["origin"], [1.25, 2.5, 4])
            self.assertEqual(f["levels/0"].chunks, (32, 32, 32))

    def test_each_level_has_an_xdmf_file_of_its_own(self):
        # STORE.xdmf is level 0 alone; level K is STORE.lodK.xdmf: one Domain, one Grid each
        # (a Domain of several grids is loaded by ParaView as pieces of one dataset, overlaid)
        for key in self.stores:
            with self.subTest(key):
                store = self.stores[key][1]
                stem = os.path.splitext(store)[0]
                with h5py.File(store, "r") as f:
                    n = len(f["levels"])
                    self.assertFalse(os.path.exists(f"{stem}.lod{n}.xdmf"))
                    for k in range(n):
                        root = ET.parse(f"{stem}.xdmf" if k == 0 else f"{stem}.lod{k}.xdmf").getroot()
                        self.assertEqual(root.tag, "Xdmf")
                        grids = root.findall("./Domain/Grid")
                        self.assertEqual(len(grids), 1)
                        g = grids[0]
                        topo = g.find("Topology")
                        self.assertEqual(topo.get("TopologyType"), "3DCoRectMesh")
                        shape = tuple(map(int, topo.get("Dimensions").split()))
                        self.assertEqual(shape, f[f"levels/{k}"].shape)
                        self.assertEqual(g.find("Geometry").get("GeometryType"), "ORIGIN_DXDYDZ")
                        item = g.find("Attribute/DataItem")
                        self.assertEqual(item.get("Format"), "HDF")
                        self.assertEqual(item.text.strip(), f"{os.path.basename(store)}:/levels/{k}")
                        origin = list(map(float, g.find("Geometry/DataItem[@Name='Origin']").text.split()))
                        np.testing.assert_allclose(origin[::-1], f[f"levels/{k}"].attrs["origin"])

    def test_no_temporaries_after_success(self):
        for _, store, _ in self.stores.values():
            self.assertEqual(leftovers(store), sorted([os.path.basename(store),
                                                       os.path.basename(os.path.splitext(store)[0]) + ".xdmf"]))


PVPYTHON_READ = """
import sys
from paraview.simple import Xdmf3ReaderS, servermanager
for name in sys.argv[1:]:
    r = Xdmf3ReaderS(FileName=[name])
    r.UpdatePipeline()
    d = servermanager.Fetch(r)
    a = d.GetPointData().GetArray(0) if d.IsA("vtkImageData") else None
    if a is None:
        print(name, d.GetClassName(), "-", "-", "-", "-", "-")
    else:
        lo, hi = a.GetRange()
        x, y, z = d.GetDimensions()
        print(name, d.GetClassName(), a.GetDataTypeAsString().replace(" ", "_"), a.GetDataTypeSize(), f"{x},{y},{z}", lo, hi)
"""


class ParaView(unittest.TestCase):
    def test_paraview_reads_each_dtype_at_its_width_from_another_folder(self):
        # ParaView 5.11's Xdmf3ReaderS, run from a folder other than the stores': STORE.xdmf is
        # one image (not a multiblock of levels), each dtype is the VTK array of its own width
        # (u16 was read as 32-bit), and the relative HDF5 path resolves against the .xdmf
        import shutil
        pvpython, xvfb = shutil.which("pvpython"), shutil.which("xvfb-run")
        if not pvpython or not xvfb:
            self.skipTest("pvpython or xvfb-run is not installed: ParaView's reading of the XDMF files not checked")
        folder = path("pv_stores")
        os.makedirs(folder, exist_ok=True)
        sizes = {"u8": 1, "i8": 1, "u16": 2, "i16": 2, "u32": 4, "i32": 4, "f32": 4, "f64": 8}
        names = []
        numpy_type = {"u8": "u1", "i8": "i1", "u16": "u2", "i16": "i2", "u32": "u4", "i32": "i4", "f32": "f4", "f64": "f8"}
        ramp = np.arange(16 * 18 * 20).reshape(16, 18, 20) % 101 - 50
        for dtype in sizes:
            store = os.path.join(folder, f"{dtype}.h5")
            source = os.path.join(folder, f"{dtype}.npy")
            np.save(source, (ramp if dtype[0] != "u" else ramp + 50).astype(numpy_type[dtype]))
            run("brick", source, "-o", store, "--chunk", "8")
            names += [f"pv_stores/{dtype}.xdmf", f"pv_stores/{dtype}.lod1.xdmf"]
        script = path("pv_read.py")
        with open(script, "w") as f:
            f.write(PVPYTHON_READ)
        elsewhere = path("pv_cwd")
        os.makedirs(elsewhere, exist_ok=True)
        env = dict(os.environ, HDF5_PLUGIN_PATH=os.path.join(os.path.dirname(os.path.abspath(vxtest.BIN)), "..", "lib", "plugin"))
        p = subprocess.run([xvfb, "-a", pvpython, script, *[os.path.join("..", n) for n in names]], cwd=elsewhere,
                           capture_output=True, text=True, timeout=600, env=env)
        self.assertEqual(p.returncode, 0, p.stderr[-2000:])
        got = {}
        for line in p.stdout.splitlines():
            fields = line.split()
            if len(fields) == 7 and fields[0].startswith("../pv_stores/"):
                got[fields[0][len("../"):]] = fields[1:]
        for dtype, size in sizes.items():
            with self.subTest(dtype):
                store = os.path.join(folder, f"{dtype}.h5")
                with h5py.File(store, "r") as f:
                    for k, name in enumerate((f"pv_stores/{dtype}.xdmf", f"pv_stores/{dtype}.lod1.xdmf")):
                        self.assertIn(name, got, p.stdout[-2000:] + p.stderr[-2000:])
                        cls, vtk_type, vtk_size, dims, lo, hi = got[name]
                        self.assertIn(cls, ("vtkImageData", "vtkUniformGrid"), f"{name}: one image, not {cls}")
                        self.assertEqual(int(vtk_size), size, f"{name}: ParaView reads {vtk_type}")
                        level = f[f"levels/{k}"]
                        self.assertEqual(tuple(map(int, dims.split(","))), level.shape[::-1])
                        self.assertEqual((float(lo), float(hi)), tuple(level.attrs["value_range"]))
                        print(f"ParaView: {name}: {vtk_type.replace('_', ' ')}", file=sys.stderr)


class Failures(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        # 384^3 f32 = 216 MiB: several times the --memory the tests give.
        cls.big = path("big.raw")
        run("make", "shells", "-o", cls.big, "--dims", "384,384,384")
        cls.small = path("small.h5")
        run("make", "sphere", "-o", f"{cls.small}:/v", "--dims", "40,30,20")

    def expect_input_error(self, *args, target, existing=()):
        p = run("brick", *args, "-o", target, check=False)
        self.assertEqual(p.returncode, 2, p.stderr)
        self.assertEqual(len(p.stderr.strip().splitlines()), 1, p.stderr)
        self.assertIn("error", p.stderr)
        self.assertEqual(leftovers(target), sorted(existing))
        return p.stderr

    def test_bad_options_and_targets(self):
        t = path("bad.h5")
        src = f"{self.small}:/v"
        self.assertIn("--chunk", self.expect_input_error(src, "--chunk", 0, target=t))
        self.assertIn("--chunk", self.expect_input_error(src, "--chunk", 4096, target=t))
        self.assertIn("even", self.expect_input_error(src, "--chunk", 33, target=t))
        self.assertIn("--levels", self.expect_input_error(src, "--levels", 0, target=t))
        self.assertIn("--levels", self.expect_input_error(src, "--levels", "many", target=t))
        self.assertIn("--zstd", self.expect_input_error(src, "--zstd", 23, target=t))
        self.assertIn("--zstd", self.expect_input_error(src, "--zstd", 0, target=t))
        self.assertIn("--memory", self.expect_input_error(src, "--memory", "10K", target=t))
        self.assertIn("folder", self.expect_input_error(src, target=path("nowhere/x.h5")))
        self.expect_input_error(src, target=path("x.txt"))
        before = os.stat(self.small)
        self.assertIn("input", self.expect_input_error(src, target=self.small, existing=["small.h5"]))
        self.assertEqual(os.stat(self.small).st_mtime_ns, before.st_mtime_ns)

    def test_stop_signals_leave_nothing(self):
        # The temporaries' handlers remove them, then the signal ends the process as it would
        # have (a shell sees 128 + the signal); SIGHUP and SIGQUIT too (a closed terminal, ^\).
        def no_core():
            resource.setrlimit(resource.RLIMIT_CORE, (0, 0))
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP, signal.SIGQUIT):
            with self.subTest(sig=sig):
                target = path("interrupted.h5")
                # zstd 19 on 216 MiB takes tens of seconds: the signal lands mid-way.
                p = subprocess.Popen([vxtest.BIN, "brick", self.big, "-o", target, "--zstd", "19", "--memory", "32M"],
                                     stderr=subprocess.PIPE, text=True, preexec_fn=no_core)
                deadline = time.time() + 20
                while not any(f.startswith(".interrupted.h5.tmp-") for f in os.listdir(vxtest.SCRATCH)):
                    self.assertLess(time.time(), deadline, "no temporary appeared")
                    self.assertIsNone(p.poll(), "finished before the signal")
                    time.sleep(0.02)
                time.sleep(0.3)
                p.send_signal(sig)
                _, err = p.communicate(timeout=30)
                self.assertEqual(p.returncode, -sig, err)
                self.assertIn("interrupted", err)
                self.assertEqual(len(err.strip().splitlines()), 1, err)
                self.assertEqual(leftovers(target), [])

    def test_file_size_limit_fails_cleanly(self):
        target = path("limited.h5")

        def limit():
            signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
            resource.setrlimit(resource.RLIMIT_FSIZE, (4 * MIB, 4 * MIB))

        p = run("brick", self.big, "-o", target, check=False, preexec_fn=limit)
        self.assertEqual(p.returncode, 1, p.stderr)
        lines = p.stderr.strip().splitlines()
        self.assertEqual(len(lines), 1, p.stderr)
        self.assertIn("File too large", lines[0])
        self.assertIn("limited.h5", lines[0])
        self.assertEqual(leftovers(target), [])

    def test_stale_temporary_of_a_dead_run_is_removed(self):
        target = path("stale.h5")
        child = subprocess.Popen(["true"])
        child.wait()  # its pid is no longer alive
        stale = path(f".stale.h5.tmp-{child.pid}")
        with open(stale, "w") as f:
            f.write("partial")
        run("brick", f"{self.small}:/v", "-o", target)
        self.assertEqual(leftovers(target), ["stale.h5", "stale.xdmf"])

    def test_sigkill_at_random_points_loses_nothing(self):
        # SIGKILL cannot be caught: whatever the writer was doing stops there. A store already
        # at the target must survive intact, no partial store may appear at the target name,
        # and the next run must remove the dead run's temporary.
        target = path("killed.h5")
        run("brick", self.big, "-o", target, "--memory", "32M")

        def levels():  # every level decoded from its raw chunks (no HDF5 zstd plugin needed)
            with h5py.File(target, "r") as f:
                n = int(f.attrs["levels"])
            return [read_level(target, k)[0] for k in range(n)]
        reference = levels()
        rng = random.Random(int(os.environ.get("VX_KILL_SEED", "8")))
        kills, lost = 0, 0
        for attempt in range(6):
            with self.subTest(attempt=attempt):
                p = subprocess.Popen([vxtest.BIN, "brick", self.big, "-o", target, "--memory", "32M", "--zstd", "9"],
                                     stderr=subprocess.DEVNULL)
                # Anywhere from start-up (before the temporary exists) to well into the writing.
                time.sleep(rng.uniform(0.0, 2.5))
                if p.poll() is None:
                    p.kill()
                    kills += 1
                p.wait(timeout=30)
                names = leftovers(target)
                self.assertIn("killed.h5", names)
                try:
                    now = levels()
                    same = len(now) == len(reference) and all(np.array_equal(a, b) for a, b in zip(now, reference))
                except (OSError, KeyError, AssertionError):
                    same = False
                lost += 0 if same else 1
                self.assertTrue(same, "the store at the target changed")
                temporaries = [n for n in names if n.startswith(".killed.h5.tmp-")]
                self.assertLessEqual(len(temporaries), 1, names)
                if temporaries:
                    self.assertTrue(temporaries[0].startswith(f".killed.h5.tmp-{p.pid}-"), temporaries)
        # The next run recognizes the dead runs' temporaries (their pids are gone) and removes them.
        run("brick", f"{self.small}:/v", "-o", target)
        self.assertEqual(leftovers(target), ["killed.h5", "killed.xdmf"])
        print(f"\nbrick: {kills} runs killed with SIGKILL at random points, outputs lost: {lost}", file=sys.stderr)
        self.assertGreaterEqual(kills, 3, "too few runs were still running when killed")

    def test_sigkill_with_no_earlier_store_leaves_no_file_at_the_target(self):
        target = path("fresh.h5")
        rng = random.Random(int(os.environ.get("VX_KILL_SEED", "8")) + 1)
        kills = 0
        for attempt in range(4):
            with self.subTest(attempt=attempt):
                p = subprocess.Popen([vxtest.BIN, "brick", self.big, "-o", target, "--memory", "32M", "--zstd", "9"],
                                     stderr=subprocess.DEVNULL)
                time.sleep(rng.uniform(0.0, 2.5))
                killed = p.poll() is None
                p.kill()
                p.wait(timeout=30)
                if killed:
                    kills += 1
                    self.assertNotIn("fresh.h5", leftovers(target))
                    self.assertNotIn("fresh.xdmf", leftovers(target))
                elif os.path.exists(target):
                    os.remove(target)
                    os.remove(path("fresh.xdmf"))
        run("brick", f"{self.small}:/v", "-o", target)
        self.assertEqual(leftovers(target), ["fresh.h5", "fresh.xdmf"])
        print(f"\nbrick: {kills} runs to a new target killed with SIGKILL, none left a file at it", file=sys.stderr)

    def test_peak_memory_stays_within_budget(self):
        # --memory 32M on a 216 MiB volume: peak RSS <= --memory + 128 MiB, raw and HDF5 input.
        big_h5 = path("big.h5")
        run("make", "shells", "-o", f"{big_h5}:/density", "--dims", "384,384,384")
        for src in (self.big, f"{big_h5}:/density"):
            with self.subTest(src=src):
                target = path("budget.h5")
                p = subprocess.Popen([vxtest.BIN, "brick", src, "-o", target, "--memory", "32M", "-v"],
                                     stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
                rc, err, rss = wait_rusage(p, 120)
                self.assertEqual(rc, 0, err)
                self.assertLessEqual(rss, (32 + 128) * MIB, f"peak RSS {rss / MIB:.1f} MiB")
                with h5py.File(target, "r") as f:
                    self.assertEqual(f["levels/0"].shape, (384, 384, 384))
        os.remove(big_h5)

    def test_progress_only_on_a_terminal_or_when_asked(self):
        target = path("progress.h5")
        p = run("brick", f"{self.small}:/v", "-o", target)
        self.assertEqual(p.stderr, "")  # a pipe gets nothing
        p = run("brick", f"{self.small}:/v", "-o", target, "--progress")
        self.assertIn("MB/s", p.stderr)
        self.assertIn("ETA", p.stderr)
        self.assertIn("100%", p.stderr)
        p = run("brick", f"{self.small}:/v", "-o", target, "-v")
        self.assertIn("MB/s", p.stdout)
        self.assertIn("ratio", p.stdout)


if __name__ == "__main__":
    vxtest.main()
