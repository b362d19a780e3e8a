"""Input files as HDF5, h5py and ParaView users make them: virtual datasets that lead back to
themselves, link loops, unwritten chunks and fill values, chunks that claim more than they can
hold, f64 beyond float32's range, 4-D and boolean datasets, flipped NRRD axes, and the figures
`info` and `brick -v` print about them.

test_hostile.py runs these through run(h) (h: that module, for its helpers and its corpus):
each check returns (description, problems), problems empty when the run behaved.
usage on its own: cases_storage_input.py VOXSTREAM_BINARY SCRATCH_DIR
"""
import json
import os
import shutil
import subprocess
import sys
import time
import zlib

import h5py
import numpy as np


def _h5(h, name, fill):
    p = h.scratch(name)
    with h5py.File(p, "w") as f:
        fill(f)
    return p


def _info_json(h, spec, *args):
    p = h.vox("info", spec, "--json", *args)
    if p.returncode != 0:
        return None, [f"info exit {p.returncode}: {p.stderr.strip()[:300]!r}"]
    return json.loads(p.stdout), []


def _brick_level0(h, what, *args):
    """`brick ARGS` into a store in h.OUT: its level 0 and that level's attributes as h5py reads
    them, or None, None and the problem (`what` names the run in it)."""
    store = os.path.join(h.OUT, "level0_store.h5")
    b = h.vox("brick", *args, "-o", store)
    if b.returncode != 0:
        return None, None, [f"{what} exit {b.returncode}: {b.stderr.strip()[:300]!r}"]
    with h5py.File(store, "r") as f:
        return f["levels/0"][...], dict(f["levels/0"].attrs), []


def _cases(h):
    """Inputs every command must refuse (exit 2, one line naming them), and ones they must read."""
    C = []

    def case(*a, **k):
        C.append(h.Case(*a, **k))

    # -- virtual datasets that lead back to themselves --
    def self_vds(f):
        layout = h5py.VirtualLayout(shape=(20, 30, 40), dtype="f4")
        layout[...] = h5py.VirtualSource(".", "v", shape=(20, 30, 40))
        f.create_virtual_dataset("v", layout)
    p = _h5(h, "vds_self.h5", self_vds)
    case("virtual dataset whose source is itself ('.')", f"{p}:/v", [p, "/v", "virtual"])

    p = h.scratch("vds_self_named.h5")
    with h5py.File(p, "w") as f:
        layout = h5py.VirtualLayout(shape=(20, 30, 40), dtype="f4")
        layout[...] = h5py.VirtualSource(p, "v", shape=(20, 30, 40))
        f.create_virtual_dataset("v", layout)
    case("virtual dataset whose source is itself (by file name)", f"{p}:/v", [p, "/v", "virtual"])

    a, b = h.scratch("vds_a.h5"), h.scratch("vds_b.h5")
    for me, other in ((a, b), (b, a)):
        with h5py.File(me, "w") as f:
            layout = h5py.VirtualLayout(shape=(20, 30, 40), dtype="f4")
            layout[...] = h5py.VirtualSource(os.path.basename(other), "v", shape=(20, 30, 40))
            f.create_virtual_dataset("v", layout)
    case("two virtual datasets that are each other's source", f"{a}:/v", [a, "virtual"])

    def stats_vds(f):
        shape = f["stats/0"].shape
        del f["stats/0"]
        layout = h5py.VirtualLayout(shape=shape, dtype="f8")
        layout[...] = h5py.VirtualSource(".", "stats/0", shape=shape)
        f.create_virtual_dataset("stats/0", layout)
    p = h.edit_store("store_stats_vds_self.h5", stats_vds)
    case("store statistics: a virtual dataset whose source is itself", p, [p, "/stats/0", "virtual"])

    # -- store metadata that contradicts itself --
    def stats_all_empty(f):
        v = f["stats/0"][...]
        v[..., 0], v[..., 1] = np.inf, -np.inf  # "no finite voxel in any chunk"
        f["stats/0"][...] = v
    p = h.edit_store("store_stats_all_empty.h5", stats_all_empty)
    case("store statistics claiming every chunk empty", p, [p, "/stats/0", "value_range"])

    def level1_spacing(f):
        f["levels/1"].attrs["spacing"] = [1.0, 1.0, 1.0]
    p = h.edit_store("store_level1_spacing.h5", level1_spacing)
    case("store level 1 whose spacing is level 0's", p, [p, "/levels/1", "spacing"])

    # -- links and groups where a dataset should be --
    def soft_loop(f):
        f["a"] = h5py.SoftLink("/b")
        f["b"] = h5py.SoftLink("/a")
    p = _h5(h, "soft_loop.h5", soft_loop)
    case("soft-link loop", f"{p}:/a", [p, "/a"])
    p = _h5(h, "soft_loop_path.h5", soft_loop)
    case("dataset path through a soft-link loop", f"{p}:/a/v", [p, "/a"])

    def levels_dataset(f):
        del f["levels"]
        f["levels"] = np.zeros((4, 4, 4), np.float32)
    p = h.edit_store("store_levels_dataset.h5", levels_dataset)
    case("store whose /levels is a dataset", p, [p, "/levels"])

    # -- a deflate bomb through HDF5's own filter path: a 64^3 f32 chunk (1 MiB) whose 1 MB of
    # deflate decodes to 1 GiB, fletcher32 masked off so that no checksum stops it first --
    p = h.scratch("h5_bomb.h5")
    with h5py.File(p, "w") as f:
        d = f.create_dataset("v", shape=(64, 64, 64), dtype="f4", chunks=(64, 64, 64), compression="gzip", fletcher32=True)
        co = zlib.compressobj(9, zlib.DEFLATED, -15)  # full flushes: every 64 MiB of zeros is the same block
        block = co.compress(bytes(64 << 20)) + co.flush(zlib.Z_FULL_FLUSH)
        n = 16 * (64 << 20)
        bomb = b"\x78\xda" + block * 16 + co.flush() + (((n % 65521) << 16) | 1).to_bytes(4, "big")  # adler32 of zeros
        d.id.write_direct_chunk((0, 0, 0), bomb, filter_mask=0b10)  # the pipeline: deflate, fletcher32
    case("deflate bomb through HDF5's filters (fletcher32 masked off)", f"{p}:/v", [p, "/v"],
         args=h.READ_ALL)

    # the same bomb in big-endian data (decoded by voxstream too, then swapped) and as a time
    # step of a 4-D dataset
    for label, shape, dtype, extra in (("big-endian f32", (64, 64, 64), ">f4", []),
                                       ("4-D, --time 0", (1, 64, 64, 64), "<f4", ["--time", "0"])):
        p = h.scratch(f"h5_bomb_{len(C)}.h5")
        with h5py.File(p, "w") as f:
            d = f.create_dataset("v", shape=shape, dtype=dtype, chunks=shape, compression="gzip")
            d.id.write_direct_chunk((0,) * len(shape), bomb, filter_mask=0)
        case(f"deflate bomb ({label})", f"{p}:/v", [p, "/v"], args=[*extra, *h.READ_ALL])

    # -- 4-D datasets --
    p = h.scratch("t4.h5")
    with h5py.File(p, "w") as f:
        f["v"] = np.arange(3 * 6 * 7 * 8, dtype=np.float32).reshape(3, 6, 7, 8)
    case("4-D dataset without --time", f"{p}:/v", [p, "/v", "4-D", "3 time steps", "--time"])
    case("4-D dataset, --time past its steps", f"{p}:/v", [p, "/v", "--time 3", "3 time steps"], args=["--time", "3"],
         commands=("render",))
    case("4-D dataset with --time 2", f"{p}:/v", [], ok=("render",), args=["--time", "2"], commands=("render",))
    case("--time on a 3-D dataset", f"{h.GOOD_H5}:/v", [h.GOOD_H5, "--time", "3-D"], args=["--time", "0"],
         commands=("render",))
    case("--time on a raw file", h.GOOD_RAW, [h.GOOD_RAW, "--time"], args=["--time", "0"], commands=("render",))
    return C


def _checks(h):
    """What the readers read, against h5py and the files' sizes."""
    results = []

    def check(label, problems):
        results.append((label, problems))

    # -- fill values (h5py reads them; so must every command) --
    def fill_file(name, fill, write=None, dtype="f4", chunks=(8, 8, 8)):
        p = h.scratch(name)
        with h5py.File(p, "w") as f:
            d = f.create_dataset("v", shape=(16, 16, 24), dtype=dtype, chunks=chunks, fillvalue=fill)
            if write:
                write(d)
        return p

    def same_as_h5py(label, p):
        problems = []
        with h5py.File(p, "r") as f:
            want = f["v"][...].astype(np.float64)
        lo, hi = float(want.min()), float(want.max())
        j, pr = _info_json(h, f"{p}:/v", "--scan")
        problems += pr
        if j is not None:
            if j["value_range"] != [lo, hi] or j["scan"]["range"] != [lo, hi]:
                problems.append(f"info: range {j['value_range']}, scan {j['scan']['range']}; h5py reads {lo} .. {hi}")
        got, _, pr = _brick_level0(h, "brick", f"{p}:/v", "--chunk", "8")
        problems += pr
        if got is not None:
            got = got.astype(np.float64)
            if not np.array_equal(got, want):
                problems.append(f"brick: level 0 differs from h5py's read ({int((got != want).sum())} voxels)")
        for f in os.listdir(h.OUT):
            os.remove(os.path.join(h.OUT, f))
        check(label, problems)

    same_as_h5py("fill value 7, no chunk written: info and brick read 7", fill_file("fill7.h5", 7))

    def part(d):
        d[0:8, 0:8, 0:8] = np.linspace(0, 1, 512, dtype=np.float32).reshape(8, 8, 8)
    same_as_h5py("fill value -3, one chunk written: range -3 .. 1 as h5py", fill_file("fill_part.h5", -3, part))
    same_as_h5py("i16 fill value -5 behind gzip, one chunk written",
                 fill_file("fill_gzip.h5", -5, lambda d: d.__setitem__((slice(8, 16), slice(0, 8), slice(0, 8)), 9),
                           dtype="i2"))
    p = h.scratch("fill_contig.h5")
    with h5py.File(p, "w") as f:
        f.create_dataset("v", shape=(16, 16, 24), dtype="f4", fillvalue=2.5)
    same_as_h5py("contiguous dataset never written, fill value 2.5", p)

    # -- 2^36 voxels declared, no chunk written: known from the chunk index, not read. Rendered
    # where the fill value is transparent (--tf-range above it), every brick is known empty.
    p = h.scratch("huge_unwritten.h5")
    with h5py.File(p, "w") as f:
        f.create_dataset("v", shape=(1 << 12, 1 << 12, 1 << 12), dtype="u1", chunks=(64, 64, 64), fillvalue=3)
    problems = []
    t0 = time.time()
    j, pr = _info_json(h, f"{p}:/v")
    problems += pr
    if j is not None and j["value_range"] != [3, 3]:
        problems.append(f"range {j['value_range']}, expected the fill value 3 .. 3")
    if time.time() - t0 > 20:
        problems.append(f"info took {time.time() - t0:.0f} s (it must not read unwritten chunks)")
    t0 = time.time()
    r = h.vox("render", f"{p}:/v", "-o", os.path.join(h.OUT, "huge.png"), "--width", 32, "--height", 32, "--lod", 0,
              "--memory", "256M", "--tf-range", "10,20", "-v")
    if r.returncode != 0 or "262144 known empty" not in (r.stdout + r.stderr).replace("of them ", ""):
        problems.append(f"render exit {r.returncode}, not every brick known empty: {r.stderr.strip()[-300:]!r}")
    if time.time() - t0 > 30:
        problems.append(f"render took {time.time() - t0:.0f} s")
    for f in os.listdir(h.OUT):
        os.remove(os.path.join(h.OUT, f))
    check(f"{os.path.getsize(p)}-byte file declaring 2^36 voxels, no chunk written: info and render read no chunk", problems)

    # -- f64 beyond float32's range: read as +-Inf by every command, and said so --
    p = h.scratch("f64_beyond.h5")
    data = np.linspace(-1, 1, 16 * 16 * 24).reshape(16, 16, 24)
    data[0, 0, 0], data[1, 2, 3], data[4, 5, 6] = 1e300, -1e300, np.nan
    with h5py.File(p, "w") as f:
        f["v"] = data
    problems = []
    j, pr = _info_json(h, f"{p}:/v", "--scan")
    problems += pr
    finite = data[np.abs(data) < 3.4e38]
    if j is not None:
        want = [float(np.float32(finite.min())), float(np.float32(finite.max()))]
        if j["scan"]["range"] != want:
            problems.append(f"scan range {j['scan']['range']}, expected {want}")
        if j["scan"]["non_finite_voxels"] != 3:
            problems.append(f"info counts {j['scan']['non_finite_voxels']} NaN/Inf voxels, the file holds 3 (+-1e300 and NaN)")
    i = h.vox("info", f"{p}:/v")
    if "+-Inf" not in i.stdout:
        problems.append("info does not say how f64 beyond float32's range reads")
    r = h.vox("render", f"{p}:/v", "-o", os.path.join(h.OUT, "f64.png"), "--width", 32, "--height", 32, *h.READ_ALL)
    if r.returncode != 0 or "3 NaN/Inf voxels" not in r.stderr:
        problems.append(f"render: exit {r.returncode}, {r.stderr.strip()[:300]!r} (expected a note of 3 NaN/Inf voxels)")
    got, _, pr = _brick_level0(h, "brick", f"{p}:/v")
    problems += pr
    if got is not None and not (got[0, 0, 0] == np.inf and got[1, 2, 3] == -np.inf and np.isnan(got[4, 5, 6])):
        problems.append(f"brick stored {got[0, 0, 0]}, {got[1, 2, 3]}, {got[4, 5, 6]} for 1e300, -1e300, NaN")
    for f in os.listdir(h.OUT):
        os.remove(os.path.join(h.OUT, f))
    check("f64 +-1e300: info, render and brick read +-Inf alike", problems)
    for label, value in (("NaN", np.nan), ("+Inf", np.inf)):
        p = h.scratch(f"all_{label[-3:]}.h5")
        with h5py.File(p, "w") as f:
            f["v"] = np.full((8, 8, 8), value)
        j, problems = _info_json(h, f"{p}:/v", "--scan")
        if j is not None and (j["value_range"] is not None or j["scan"]["range"] is not None):
            problems.append(f"info reports range {j['value_range']} / {j['scan']['range']} for a volume with no finite voxel")
        check(f"all-{label} volume: no range reported", problems)

    # -- what users' files hold --
    p = h.scratch("bool.h5")
    mask = np.random.default_rng(3).random((10, 12, 14)) > 0.5
    with h5py.File(p, "w") as f:
        f["v"] = mask
        f.create_dataset("c", data=mask, chunks=(5, 6, 7), compression="gzip")
    problems = []
    for dset in ("v", "c"):
        j, pr = _info_json(h, f"{p}:/{dset}", "--scan")
        problems += pr
        if j is not None and (j["dtype"] != "u8" or j["scan"]["range"] != [0, 1]):
            problems.append(f"/{dset}: dtype {j['dtype']}, range {j['scan']['range']}; expected u8 0 .. 1")
        got, _, pr = _brick_level0(h, f"brick /{dset}:", f"{p}:/{dset}", "--chunk", "8")
        problems += pr
        if got is not None and not np.array_equal(got, mask.astype(np.uint8)):
            problems.append(f"brick /{dset}: level 0 is not the mask as 0 and 1")
        for f in os.listdir(h.OUT):
            os.remove(os.path.join(h.OUT, f))
    check("h5py boolean datasets (contiguous, gzip-chunked) read as u8 0 and 1", problems)

    p = h.scratch("t4_read.h5")
    t4 = np.random.default_rng(4).random((3, 6, 7, 8)).astype(np.float32)
    with h5py.File(p, "w") as f:
        f["v"] = t4
        f.create_dataset("c", data=t4, chunks=(2, 3, 7, 4), compression="gzip")
    problems = []
    for dset in ("v", "c"):
        for t in (0, 2):
            j, pr = _info_json(h, f"{p}:/{dset}", "--scan", "--time", t)
            problems += pr
            want = [float(t4[t].min()), float(t4[t].max())]
            if j is not None and (j["dims"] != [8, 7, 6] or j["scan"]["range"] != want):
                problems.append(f"/{dset} --time {t}: dims {j['dims']}, range {j['scan']['range']}; expected [8, 7, 6], {want}")
        got, _, pr = _brick_level0(h, f"brick /{dset} --time 1:", f"{p}:/{dset}", "--time", 1, "--chunk", "8")
        problems += pr
        if got is not None and not np.array_equal(got, t4[1]):
            problems.append(f"brick /{dset} --time 1: level 0 is not time step 1")
        for f in os.listdir(h.OUT):
            os.remove(os.path.join(h.OUT, f))
    check("4-D datasets (contiguous, chunked across steps): --time T reads step T", problems)

    problems = []
    j, pr = _info_json(h, f"{h.GOOD_H5}:v")
    problems += pr
    ref, pr = _info_json(h, f"{h.GOOD_H5}:/v")
    problems += pr
    if j is not None and ref is not None and (j["dims"], j["value_range"]) != (ref["dims"], ref["value_range"]):
        problems.append(f"file.h5:v reads {j['dims']} {j['value_range']}, file.h5:/v {ref['dims']} {ref['value_range']}")
    r = h.vox("render", f"{h.GOOD_H5}:v", "-o", os.path.join(h.OUT, "noslash.png"), "--width", 16, "--height", 16)
    if r.returncode != 0:
        problems.append(f"render file.h5:v: exit {r.returncode}: {r.stderr.strip()[:300]!r}")
    for f in os.listdir(h.OUT):
        os.remove(os.path.join(h.OUT, f))
    check("file.h5:v (no leading slash) is file.h5:/v", problems)

    # NRRD with flipped axes: read mirrored, so that voxel (0,0,0) is at the origin and the
    # world-space picture is the file's
    vol = np.random.default_rng(6).integers(0, 255, (5, 6, 7), dtype=np.uint8)  # z, y, x
    problems = []
    for directions, flip in (("(-1,0,0) (0,1,0) (0,0,1)", (2,)), ("(1,0,0) (0,-2,0) (0,0,-1)", (1, 0))):
        p = h.scratch(f"flip{len(flip)}.nrrd")
        with open(p, "wb") as f:
            f.write(f"NRRD0004\ntype: uchar\ndimension: 3\nsizes: 7 6 5\nencoding: raw\nspace dimension: 3\n"
                    f"space directions: {directions}\nspace origin: (10,20,30)\n\n".encode())
            f.write(vol.tobytes())
        got, attrs, pr = _brick_level0(h, f"{directions}: brick", p, "--chunk", "8")
        problems += pr
        if got is None:
            continue
        spacing, origin = list(attrs["spacing"]), list(attrs["origin"])
        if not np.array_equal(got, np.flip(vol, flip)):
            problems.append(f"{directions}: voxels not mirrored along axes {flip} (z, y, x)")
        steps = [1, 2 if 1 in flip else 1, 1]
        want_origin = [10 - 6 if 2 in flip else 10, 20 - 2 * 5 if 1 in flip else 20, 30 - 4 if 0 in flip else 30]
        if spacing != steps or origin != want_origin:
            problems.append(f"{directions}: spacing {spacing}, origin {origin}; expected {steps}, {want_origin}")
        for f in os.listdir(h.OUT):
            os.remove(os.path.join(h.OUT, f))
    check("NRRD with negative space directions: read mirrored, same world box", problems)

    # -- brick --spacing / --origin: recorded in the store, used by render and info --
    store = os.path.join(h.OUT, "geo_store.h5")
    problems = []
    b = h.vox("brick", f"{h.GOOD_H5}:/v", "-o", store, "--chunk", "16", "--spacing", "0.5,2,3", "--origin", "-1,-2,-3")
    if b.returncode != 0:
        problems.append(f"brick exit {b.returncode}: {b.stderr.strip()[:300]!r}")
    else:
        j, pr = _info_json(h, store)
        problems += pr
        if j is not None and (j["spacing"] != [0.5, 2, 3] or j["origin"] != [-1, -2, -3]):
            problems.append(f"store spacing {j['spacing']}, origin {j['origin']}")
        with h5py.File(store, "r") as f:
            if list(f["levels/1"].attrs["spacing"]) != [1, 4, 6]:
                problems.append(f"level 1 spacing {list(f['levels/1'].attrs['spacing'])}, expected [1, 4, 6]")
    b = h.vox("brick", f"{h.GOOD_H5}:/v", "-o", store, "--spacing", "0,1,1")
    problems += one_line_error_named(h, b, ["--spacing"])
    for f in os.listdir(h.OUT):
        os.remove(os.path.join(h.OUT, f))
    check("brick --spacing/--origin: the store records them (coarser levels too)", problems)

    # -- a nearly full disk under `make` to HDF5 (the data fits, the metadata may not), and a
    # disk without a free inode: one line, exit 1, nothing left behind --
    disk = h.scratch("nearly_full")
    if h.mount_tmpfs(disk, "size=2M"):
        try:
            for slack in (0, 4096, 16384, 65536, 200000, 300000):
                problems = []
                for f in os.listdir(disk):
                    os.remove(os.path.join(disk, f))
                with open(os.path.join(disk, "filler"), "wb") as f:  # leaves 1 MiB + slack free
                    f.write(b"\0" * (1048576 - slack))
                p = h.vox("make", "sphere", "-o", f"{disk}/m.h5:/v", "--dims", "64,64,64")
                left = sorted(set(os.listdir(disk)) - {"filler"})
                if p.returncode == 0:
                    if left != ["m.h5"]:
                        problems.append(f"succeeded, leaving {left}")
                else:
                    problems += h.one_line_error(p, [f"{disk}/m.h5"], (1,))
                    if left:
                        problems.append(f"left {left}")
                check(f"make of 1 MiB into HDF5 with 1 MiB + {slack} bytes free", problems)
        finally:
            h.unmount(disk)
        if h.mount_tmpfs(disk, "size=2M,nr_inodes=2"):
            try:
                open(os.path.join(disk, "only"), "w").close()
                for args in (["make", "sphere", "-o", f"{disk}/m.h5:/v", "--dims", "16,16,16"],
                             ["brick", f"{h.GOOD_H5}:/v", "-o", f"{disk}/s.h5"]):
                    p = h.vox(*args)
                    problems = h.one_line_error(p, [f"{disk}/"], (1,))
                    if sorted(os.listdir(disk)) != ["only"]:
                        problems.append(f"left {sorted(os.listdir(disk))}")
                    check(f"{args[0]} onto a disk without a free inode", problems)
            finally:
                h.unmount(disk)
    else:
        check("nearly full disk: skipped, cannot mount a small tmpfs here (needs root)", None)

    # -- honest numbers: bytes read and decoded against the files' sizes --
    def scan_bytes(spec):
        j, pr = _info_json(h, spec, "--scan")
        return (j["scan"]["bytes_read"], j["scan"]["bytes_decoded"], j) if j else (None, None, pr)

    problems = []
    raw_size = os.path.getsize(h.GOOD_RAW)
    got = scan_bytes(h.GOOD_RAW)
    if got[0] != raw_size:
        problems.append(f"raw: {got[0]} bytes read, the file holds {raw_size}")
    npy = h.scratch("numbers.npy")
    np.save(npy, np.random.default_rng(7).random((20, 30, 40)).astype(np.float32))
    got = scan_bytes(npy)
    if got[0] != 20 * 30 * 40 * 4:
        problems.append(f"npy: {got[0]} bytes read, its data is {20 * 30 * 40 * 4}")
    gz = h.scratch("numbers_gzip.h5")
    with h5py.File(gz, "w") as f:
        f.create_dataset("v", data=np.load(npy), chunks=(10, 15, 20), compression="gzip")
        stored = f["v"].id.get_storage_size()
    got = scan_bytes(f"{gz}:/v")
    if got[0] != stored or got[1] != 20 * 30 * 40 * 4:
        problems.append(f"gzip HDF5: {got[0]} read, {got[1]} decoded; the chunks hold {stored}, decode to {20 * 30 * 40 * 4}")
    j, pr = _info_json(h, h.STORE)
    problems += pr
    if j is not None and (j["format"] != "brick store" or len(j.get("levels", [])) < 2):
        problems.append(f"store: format {j['format']!r}, levels {j.get('levels')}")
    for spec, fmt in ((h.GOOD_RAW, "raw"), (npy, "npy"), (f"{gz}:/v", "hdf5")):
        j, pr = _info_json(h, spec)
        if j is not None and j["format"] != fmt:
            problems.append(f"{os.path.basename(spec)}: format {j['format']!r}, expected {fmt!r}")
    check("info --scan: bytes read and decoded are the files' (raw, npy, gzip HDF5); formats and levels named", problems)

    problems = []
    r = h.vox("render", h.GOOD_RAW, "-o", os.path.join(h.OUT, "numbers.png"), "--width", 32, "--height", 32, "-v", *h.READ_ALL)
    want = f"{raw_size / 1e3:.1f} kB read from the file" if raw_size < 1e5 else f"{raw_size / 1e6:.1f} MB read from the file"
    if r.returncode != 0 or want not in r.stdout + r.stderr:
        problems.append(f"render -v of a {raw_size}-byte raw file does not say {want!r}: {(r.stdout + r.stderr)[-400:]!r}")
    for f in os.listdir(h.OUT):
        os.remove(os.path.join(h.OUT, f))
    check("render -v: bytes read from a raw file are its size", problems)

    problems = []
    store = os.path.join(h.OUT, "v_store.h5")
    args = [h.BIN, "brick", npy, "-o", store, "-v", "--chunk", "16"]
    strace = shutil.which("strace")
    # strace counts the bytes the kernel handed over from the input: what brick must report.
    # LeakSanitizer cannot run under ptrace (the asan preset): leaks are checked by every other run.
    env = dict(os.environ, ASAN_OPTIONS=(os.environ.get("ASAN_OPTIONS", "") + ":detect_leaks=0").lstrip(":")) if strace else None
    b = subprocess.run(([strace, "-f", "-qq", "-y", "-e", "trace=pread64,read", "-o", h.scratch("brick.strace")] if strace else [])
                       + args, capture_output=True, text=True, timeout=h.RUN_TIMEOUT, env=env)
    if b.returncode != 0:
        problems.append(f"brick exit {b.returncode}: {b.stderr.strip()[:300]!r}")
    else:
        mb = lambda n: f"{n / 1e6:.1f} MB"
        if strace:
            read, pending = 0, {}  # pending: thread -> its unfinished call reads the input
            for line in open(h.scratch("brick.strace")):
                tid = line.split(" ", 1)[0]
                if "<unfinished ...>" in line:
                    pending[tid] = f"<{os.path.realpath(npy)}>" in line
                    continue
                ours = pending.pop(tid) if "resumed>" in line and tid in pending else f"<{os.path.realpath(npy)}>" in line
                if ours and "= " in line:
                    read += max(0, int(line.rsplit("= ", 1)[1].split()[0]))
        else:
            read = None
        text = b.stdout
        if read is not None and f"read {mb(read)} from the input" not in text:
            problems.append(f"brick -v does not say it read {mb(read)} (strace's count): {text!r}")
        if read is None and "read 0.0 MB" in text:
            problems.append(f"brick -v says it read nothing: {text!r}")
        if f"wrote {mb(os.path.getsize(store))}" not in text:
            problems.append(f"brick -v does not say it wrote {mb(os.path.getsize(store))} (the store's size): {text!r}")
    for f in os.listdir(h.OUT):
        os.remove(os.path.join(h.OUT, f))
    check("brick -v: MB read is the input's, MB written the store's size", problems)
    return results


def one_line_error_named(h, p, names):
    return h.one_line_error(p, names)


def run(h):
    """Every case and check of this module: [(description, problems)]."""
    # h5py reads the stores' zstd chunks through the plugin the build makes
    os.environ.setdefault("HDF5_PLUGIN_PATH", os.path.join(os.path.dirname(os.path.abspath(h.BIN)), "..", "lib", "plugin"))
    results = []
    for c in _cases(h):
        for command in c.commands:
            problems = h.run_case(c, command)
            results.append((f"{command} {c.name}", problems))
    return results + _checks(h)


if __name__ == "__main__":
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    import test_hostile

    test_hostile.run_standalone(run, corpus=True)
