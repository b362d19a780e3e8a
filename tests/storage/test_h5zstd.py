#!/usr/bin/python3
"""The zstd filter plugin (storage/h5zstd) as other tools load it.

Usage: test_h5zstd.py PLUGIN_DIR   (CTest passes the folder holding libh5zstd.so and sets
HDF5_PLUGIN_PATH to it). HDF5 reads HDF5_PLUGIN_PATH once, when the library starts, so each
case that needs a different setting runs in a fresh interpreter.

Checks: h5py writes and reads filter 32015 through the plugin; chunks written directly with the
python zstandard module (frames with and without a content size) read through it; h5dump
prints such a dataset; and with no HDF5_PLUGIN_PATH, or a bogus one, those reads fail, so the
plugin is what decodes.
"""
import os
import shutil
import subprocess
import sys
import tempfile

import h5py
import numpy as np
import zstandard

ZSTD = 32015
CHUNK = (8, 16, 16)
SHAPE = (20, 30, 40)  # edge chunks on every axis


def volume():
    z, y, x = np.indices(SHAPE)
    return (x * 100 + y * 10000 + z * 1000000 + 7).astype(np.int32)


def fail(msg):
    print("FAIL:", msg)
    sys.exit(1)


def write_files(folder):
    """Writes via.h5 (the plugin compresses) and direct.h5 (python zstandard compresses)."""
    data = volume()
    via = os.path.join(folder, "via.h5")
    with h5py.File(via, "w") as f:
        d = f.create_dataset("v", data=data, chunks=CHUNK, compression=ZSTD, compression_opts=(3,))
        code, _flags, values, name = d.id.get_create_plist().get_filter(0)
        if code != ZSTD or tuple(values) != (3,):
            fail(f"filter 0 is {code} {values}, expected {ZSTD} (3,)")
        # The name comes from the registered class: ours says "zstd".
        if name != b"zstd":
            fail(f"filter 32015 registered by someone else: name {name!r}")
        shuffled = f.create_dataset("s", data=data, chunks=CHUNK, shuffle=True, compression=ZSTD,
                                    compression_opts=(19,))
        if shuffled.id.get_create_plist().get_nfilters() != 2:
            fail("shuffle + zstd pipeline has not 2 filters")
        # Negative (fast) levels arrive as unsigned two's complement; no level at all means 3.
        f.create_dataset("fast", data=data, chunks=CHUNK, compression=ZSTD, compression_opts=(2**32 - 5,))
        f.create_dataset("default", data=data, chunks=CHUNK, compression=ZSTD)
        bad = f.create_dataset("corrupt", shape=(16,), dtype="<i4", chunks=(16,), compression=ZSTD)
        frame = bytearray(zstandard.ZstdCompressor().compress(np.arange(16, dtype="<i4").tobytes()))
        frame[len(frame) // 2:] = b"\xff" * (len(frame) - len(frame) // 2)
        bad.id.write_direct_chunk((0,), bytes(frame))

    direct = os.path.join(folder, "direct.h5")
    sized = zstandard.ZstdCompressor(level=3)
    unsized = zstandard.ZstdCompressor(level=3, write_content_size=False)
    with h5py.File(direct, "w") as f:
        dcpl = h5py.h5p.create(h5py.h5p.DATASET_CREATE)
        dcpl.set_chunk(CHUNK)
        dcpl.set_filter(ZSTD, h5py.h5z.FLAG_OPTIONAL, (3,))
        space = h5py.h5s.create_simple(SHAPE)
        dsid = h5py.h5d.create(f.id, b"direct", h5py.h5t.STD_I32LE, space, dcpl=dcpl)
        dset = h5py.Dataset(dsid)
        count = 0
        for z0 in range(0, SHAPE[0], CHUNK[0]):
            for y0 in range(0, SHAPE[1], CHUNK[1]):
                for x0 in range(0, SHAPE[2], CHUNK[2]):
                    block = np.zeros(CHUNK, dtype="<i4")
                    part = data[z0:z0 + CHUNK[0], y0:y0 + CHUNK[1], x0:x0 + CHUNK[2]]
                    block[:part.shape[0], :part.shape[1], :part.shape[2]] = part
                    compressor = sized if count % 2 == 0 else unsized
                    dset.id.write_direct_chunk((z0, y0, x0), compressor.compress(block.tobytes()), filter_mask=0)
                    count += 1
        # A stream of several frames in one chunk: the plugin's streaming path takes it too.
        block = np.ascontiguousarray(data[0:CHUNK[0], 0:CHUNK[1], 0:CHUNK[2]], dtype="<i4").tobytes()
        half = len(block) // 2
        dset.id.write_direct_chunk((0, 0, 0), sized.compress(block[:half]) + unsized.compress(block[half:]))
    return via, direct


def check_reads(via, direct):
    data = volume()
    with h5py.File(via, "r") as f:
        if not np.array_equal(f["v"][...], data):
            fail("via.h5:/v reads back different")
        if not np.array_equal(f["s"][...], data):
            fail("via.h5:/s (shuffle + zstd) reads back different")
        for name in ("fast", "default"):
            if not np.array_equal(f[name][...], data):
                fail(f"via.h5:/{name} reads back different")
        try:
            f["corrupt"][...]
            fail("a corrupt chunk read without error")
        except OSError as e:
            if "filter" not in str(e):
                fail(f"corrupt chunk: unexpected error {e}")
        # The plugin writes plain zstd frames that record their size: python zstandard agrees.
        mask, raw = f["v"].id.read_direct_chunk((8, 16, 0))
        if mask != 0:
            fail(f"chunk mask {mask}")
        plain = zstandard.ZstdDecompressor().decompress(raw)
        expected = np.zeros(CHUNK, dtype="<i4")
        part = data[8:16, 16:30, 0:16]
        expected[:, :14, :] = part
        if np.frombuffer(plain, dtype="<i4").reshape(CHUNK)[:, :14, :].tolist() != part.tolist():
            fail("plugin's zstd frame does not decode with python zstandard")
    with h5py.File(direct, "r") as f:
        if not np.array_equal(f["direct"][...], data):
            fail("direct.h5:/direct reads back different")
        if not np.array_equal(f["direct"][3:17, 5:25, 1:39], data[3:17, 5:25, 1:39]):
            fail("direct.h5:/direct hyperslab differs")


def check_h5dump(direct, plugin_dir):
    h5dump = shutil.which("h5dump")
    if h5dump is None:
        fail("h5dump not found (Debian package hdf5-tools)")
    env = dict(os.environ, HDF5_PLUGIN_PATH=plugin_dir)
    run = subprocess.run([h5dump, "-d", "/direct", direct], env=env, capture_output=True, text=True)
    if run.returncode != 0:
        fail(f"h5dump exit {run.returncode}: {run.stderr[-2000:]}")
    # Voxel (z, y, x) = (19, 29, 39): 39*100 + 29*10000 + 19*1000000 + 7, in the last chunk.
    last = str(int(volume()[19, 29, 39]))
    if "DATA {" not in run.stdout or last not in run.stdout or "7, 107, 207" not in run.stdout:
        fail("h5dump output lacks the expected values")
    # Where libhdf5 is linked into the host (h5dump), the plugin's reason reaches the error stack.
    via = os.path.join(os.path.dirname(direct), "via.h5")
    run = subprocess.run([h5dump, "--enable-error-stack", "-d", "/corrupt", via], env=env, capture_output=True,
                         text=True)
    if run.returncode == 0 or "h5zstd: decompression failed" not in run.stderr:
        fail(f"h5dump of a corrupt chunk: exit {run.returncode}, {run.stderr[-2000:]}")
    bad = dict(os.environ, HDF5_PLUGIN_PATH=empty_dir(direct))
    run = subprocess.run([h5dump, "-d", "/direct", direct], env=bad, capture_output=True, text=True)
    if run.returncode == 0 and last in run.stdout:
        fail("h5dump printed the data without the plugin")


def empty_dir(beside):
    """An empty folder next to the test files (removed with them)."""
    path = os.path.join(os.path.dirname(beside), "no_plugins")
    os.makedirs(path, exist_ok=True)
    return path


def read_elsewhere(path, name, env):
    """Reads path:name in a fresh interpreter; returns (ok, stderr)."""
    code = f"import h5py; h5py.File({path!r}, 'r')[{name!r}][...]"
    run = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    return run.returncode == 0, run.stderr


def check_fails_without_plugin(via, direct, plugin_dir):
    default_dirs = ["/usr/lib/x86_64-linux-gnu/hdf5/serial/plugins", "/usr/local/hdf5/lib/plugin"]
    system_zstd = [d for d in default_dirs if os.path.isdir(d) and any("zstd" in n for n in os.listdir(d))]
    cases = [("bogus HDF5_PLUGIN_PATH", dict(os.environ, HDF5_PLUGIN_PATH=empty_dir(direct))),
             ("nonexistent HDF5_PLUGIN_PATH", dict(os.environ, HDF5_PLUGIN_PATH="/nonexistent/h5zstd"))]
    unset = {k: v for k, v in os.environ.items() if k != "HDF5_PLUGIN_PATH"}
    if system_zstd:
        print("note: a system zstd plugin is installed in", system_zstd, "- skipping the unset case")
    else:
        cases.append(("HDF5_PLUGIN_PATH unset", unset))
    for what, env in cases:
        for path, name in ((via, "v"), (direct, "direct")):
            ok, err = read_elsewhere(path, name, env)
            if ok:
                fail(f"{what}: {os.path.basename(path)}:/{name} read without the plugin")
            if not any(w in err.lower() for w in ("filter", "plugin", "directory")):
                fail(f"{what}: unexpected failure: {err[-1000:]}")
    ok, err = read_elsewhere(direct, "direct", dict(os.environ, HDF5_PLUGIN_PATH=plugin_dir))
    if not ok:
        fail(f"with the plugin a fresh interpreter cannot read: {err[-1000:]}")


def main():
    if len(sys.argv) != 2:
        fail("usage: test_h5zstd.py PLUGIN_DIR")
    plugin_dir = os.path.abspath(sys.argv[1])
    if not os.path.isfile(os.path.join(plugin_dir, "libh5zstd.so")):
        fail(f"no libh5zstd.so in {plugin_dir}")
    if os.environ.get("HDF5_PLUGIN_PATH") != plugin_dir:
        # HDF5 reads the variable at start-up: rerun this script with it set.
        env = dict(os.environ, HDF5_PLUGIN_PATH=plugin_dir)
        sys.exit(subprocess.run([sys.executable, __file__, plugin_dir], env=env).returncode)
    if not h5py.h5z.filter_avail(ZSTD):
        fail(f"HDF5 does not find filter {ZSTD} in {plugin_dir}")
    with tempfile.TemporaryDirectory(prefix="h5zstd_") as folder:
        via, direct = write_files(folder)
        check_reads(via, direct)
        check_h5dump(direct, plugin_dir)
        check_fails_without_plugin(via, direct, plugin_dir)
    print("ok")


if __name__ == "__main__":
    main()
