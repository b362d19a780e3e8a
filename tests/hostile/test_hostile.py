#!/usr/bin/python3
"""Hostile inputs through the voxstream binary: a corpus generated here (h5py, numpy and byte
patching of files `voxstream make` and `brick` wrote), each file run through `info --scan`,
`render` and `brick`, plus hostile command-line values.

Every run must end within its time limit with exit status 2 (bad input) and exactly one line on
stderr that names the file (and the object inside it, where there is one); no signal, no
sanitizer report, no output file and no temporary left behind. A case whose flaw only some
commands can see says which commands succeed (e.g. statistics that are too narrow are
invisible to `info`, which does not use them).

usage: test_hostile.py VOXSTREAM_BINARY SCRATCH_DIR [--summary FILE.json]
The summary counts the inputs and runs (README "Reliability").
"""
import json
import os
import shutil
import signal
import struct
import subprocess
import sys
import time

import h5py
import numpy as np

import cases_cli_limits

BIN = None
SCRATCH = None
OUT = None  # folder the runs write into; must stay empty
RUN_TIMEOUT = 120  # seconds; generous for the ASan build on a loaded 2-core machine
# render options under which every voxel of level 0 is read: no coarser level, no skipping of
# empty or occluded bricks (flaws inside one chunk must not hide behind an optimization)
READ_ALL = ["--lod", "0", "--no-empty-skip", "--ert", "1"]


def scratch(name):
    return os.path.join(SCRATCH, name)


def vox(*args, timeout=RUN_TIMEOUT, env=None):
    return subprocess.run([BIN, *map(str, args)], capture_output=True, text=True, timeout=timeout, env=env)


def make_ok(*args):
    p = vox(*args, timeout=600)
    if p.returncode != 0:
        raise SystemExit(f"setup failed: voxstream {' '.join(map(str, args))}: {p.stderr}")


# ---- the corpus ------------------------------------------------------------------------------

class Case:
    def __init__(self, name, spec, names, ok=(), args=(), commands=("info", "render", "brick")):
        self.name = name          # what the input is, for reports
        self.spec = spec          # the input as given on the command line
        self.names = names        # substrings the one-line error must contain (file, object)
        self.ok = set(ok)         # commands for which this input is not an error
        self.args = list(args)    # extra arguments (render only, or all when commands is one)
        self.commands = commands


CASES = []


def case(*a, **k):
    CASES.append(Case(*a, **k))


def copy(src, name):
    dst = scratch(name)
    shutil.copyfile(src, dst)
    return dst


def truncate(src, name, fraction):
    dst = copy(src, name)
    size = os.path.getsize(dst)
    with open(dst, "r+b") as f:
        f.truncate(max(1, int(size * fraction)) if fraction < 1 else size - 1)
    return dst


def patch(path, offset, data):
    with open(path, "r+b") as f:
        f.seek(offset)
        f.write(data)


def chunk_info(path, dset, index=0):
    with h5py.File(path, "r") as f:
        return f[dset].id.get_chunk_info(index)


def h5_dataset(name, shape, dtype="f4", chunks=None, attrs=None, data=None, **kw):
    """file name.h5 with dataset /v; no data written unless given (HDF5 stores nothing)."""
    p = scratch(name)
    with h5py.File(p, "w") as f:
        if data is not None:
            d = f.create_dataset("v", data=data, chunks=chunks, **kw)
        else:
            d = f.create_dataset("v", shape=shape, dtype=dtype, chunks=chunks, **kw)
        for k, v in (attrs or {}).items():
            d.attrs[k] = v
    return p


def edit_store(name, fn):
    p = copy(STORE, name)
    with h5py.File(p, "r+") as f:
        fn(f)
    return p


def build_corpus():
    global GOOD_H5, GOOD_RAW, STORE
    GOOD_H5 = scratch("good.h5")
    make_ok("make", "sphere", "-o", f"{GOOD_H5}:/v", "--dims", "40,30,20")
    GOOD_RAW = scratch("good.raw")
    make_ok("make", "sphere", "-o", GOOD_RAW, "--dims", "40,30,20", "--dtype", "u8")
    STORE = scratch("store.h5")
    make_ok("brick", f"{GOOD_H5}:/v", "-o", STORE, "--chunk", "16")
    data = np.fromfile(GOOD_RAW, np.uint8).reshape(20, 30, 40)

    # -- HDF5 files that are not whole --
    for frac in (0.1, 0.5, 0.9, 1.0):
        p = truncate(GOOD_H5, f"trunc{int(frac * 100)}.h5", frac)
        case(f"HDF5 file truncated to {int(frac * 100)}%" if frac < 1 else "HDF5 file missing its last byte",
             f"{p}:/v", [p])
    for frac in (0.3, 0.7, 1.0):
        p = truncate(STORE, f"store_trunc{int(frac * 100)}.h5", frac)
        case(f"brick store truncated to {int(frac * 100)}%" if frac < 1 else "brick store missing its last byte",
             p, [p])
    p = scratch("empty.h5")
    open(p, "wb").close()
    case("empty file named .h5", f"{p}:/v", [p])
    p = scratch("random.h5")
    with open(p, "wb") as f:
        f.write(np.random.default_rng(1).integers(0, 256, 4096, np.uint8).tobytes())
    case("random bytes named .h5", f"{p}:/v", [p])
    p = copy(GOOD_H5, "badsuperblock.h5")
    patch(p, 8, b"\xff" * 16)  # superblock version and sizes
    case("HDF5 superblock overwritten", f"{p}:/v", [p])

    # -- chunks: flipped bytes, offsets past the end of the file --
    gz = h5_dataset("deflate.h5", None, data=data, chunks=(10, 15, 20), compression="gzip")
    info = chunk_info(gz, "v", 1)
    p = copy(gz, "deflate_flipped.h5")
    with open(p, "r+b") as f:
        f.seek(info.byte_offset + info.size // 2)
        b = bytearray(f.read(16))
        f.seek(info.byte_offset + info.size // 2)
        f.write(bytes(x ^ 0x5A for x in b))
    case("deflate chunk with flipped bytes", f"{p}:/v", [p, "/v"], args=READ_ALL)
    info = chunk_info(STORE, "levels/0", 2)
    p = copy(STORE, "store_flipped.h5")
    patch(p, info.byte_offset + 4, b"\xff\xff\xff\xff")  # zstd frame header: its content size
    case("store chunk with a flipped zstd frame header", p, [p, "/levels/0"], args=READ_ALL)
    p = copy(STORE, "store_garbage_chunk.h5")
    patch(p, info.byte_offset, bytes(range(256))[:info.size] if info.size <= 256 else bytes(range(256)) * (info.size // 256))
    case("store chunk overwritten with other bytes", p, [p, "/levels/0"], args=READ_ALL)
    # A damaged object header: HDF5 gives up on its checksum (and, in 1.10, leaks a cache entry
    # doing so: tests/hostile/lsan.supp).
    with h5py.File(STORE, "r") as f:
        header = h5py.h5o.get_info(f["levels/1"].id).addr
    p = copy(STORE, "store_level_header.h5")
    with open(p, "r+b") as f:
        f.seek(header + 20)
        b = f.read(1)
        f.seek(header + 20)
        f.write(bytes([b[0] ^ 0xFF]))
    case("store level 1 with a damaged object header", p, [p, "/levels/1"], args=["--lod", "1"])
    for label, src, dset, spec_of in (("store", STORE, "levels/0", lambda q: q),
                                      ("deflate", gz, "v", lambda q: f"{q}:/v")):
        info = chunk_info(src, dset, 1)
        with open(src, "rb") as f:
            blob = f.read()
        needle = struct.pack("<Q", info.byte_offset)
        at = blob.find(needle)
        if at < 0 or blob.find(needle, at + 1) >= 0:
            print(f"note: {label}: the chunk's address is not in the file exactly once; case skipped")
            continue
        p = copy(src, f"{label}_chunk_past_eof.h5")
        patch(p, at, struct.pack("<Q", len(blob) + (1 << 40)))
        case(f"{label} chunk address past the end of the file", spec_of(p), [p], args=READ_ALL)
        p = copy(src, f"{label}_chunk_beyond_eof_end.h5")
        patch(p, at, struct.pack("<Q", len(blob) - info.size // 2))  # starts inside, ends past EOF
        case(f"{label} chunk running past the end of the file", spec_of(p), [p], args=READ_ALL)

    # -- shapes --
    p = h5_dataset("dims2p40.h5", (1, 1, 1 << 40), chunks=(1, 1, 4096))
    case("dims 2^40 x 1 x 1", f"{p}:/v", [p, "/v", "too large"])
    p = h5_dataset("dims2p40z.h5", (1 << 40, 1, 1), chunks=(4096, 1, 1))
    case("dims 1 x 1 x 2^40", f"{p}:/v", [p, "/v", "too large"])
    p = h5_dataset("dims2p50.h5", (1 << 17, 1 << 17, 1 << 16), chunks=(64, 64, 64))
    case("2^50 voxels (2^16 x 2^17 x 2^17)", f"{p}:/v", [p, "/v", "too large"])
    p = h5_dataset("dims2p31.h5", ((1 << 31) + 1, 2, 2), chunks=(64, 2, 2))
    case("2^31 + 1 voxels on one axis", f"{p}:/v", [p, "/v", "too large"])
    p = h5_dataset("zero.h5", (0, 10, 10), chunks=None)
    case("a zero-size axis", f"{p}:/v", [p, "/v", "empty"])
    for nd in (1, 2, 4, 5):
        p = h5_dataset(f"dims{nd}d.h5", (4,) * nd)
        case(f"{nd}-D dataset", f"{p}:/v", [p, "/v", f"{nd}-D"])
    p = scratch("scalar.h5")
    with h5py.File(p, "w") as f:
        f["v"] = 3.0
    case("scalar dataset", f"{p}:/v", [p, "/v"])
    p = h5_dataset("bigchunk.h5", (64, 2048, 2048), dtype="f8", chunks=(64, 2048, 2048))
    case("one chunk of 2 GiB", f"{p}:/v", [p, "/v", "256 MiB"])

    # -- types --
    p = scratch("string.h5")
    with h5py.File(p, "w") as f:
        f.create_dataset("v", data=np.array([[["ab"] * 3] * 3] * 3, dtype=h5py.string_dtype()))
    case("string dataset", f"{p}:/v", [p, "/v", "string"])
    p = scratch("fixedstring.h5")
    with h5py.File(p, "w") as f:
        f.create_dataset("v", data=np.full((3, 3, 3), b"abcd", dtype="S4"))
    case("fixed-length string dataset", f"{p}:/v", [p, "/v", "string"])
    p = scratch("compound.h5")
    with h5py.File(p, "w") as f:
        f.create_dataset("v", shape=(3, 3, 3), dtype=np.dtype([("a", "f4"), ("b", "i4")]))
    case("compound dataset", f"{p}:/v", [p, "/v", "compound"])
    for dt in ("i8", "u8", "f2", "c8"):
        p = h5_dataset(f"type_{dt}.h5", (3, 3, 3), dtype=dt)
        case(f"{dt} dataset", f"{p}:/v", [p, "/v"])
    p = scratch("enum.h5")
    with h5py.File(p, "w") as f:
        f.create_dataset("v", shape=(3, 3, 3), dtype=h5py.enum_dtype({"a": 0, "b": 1}, basetype="u1"))
    case("enum dataset", f"{p}:/v", [p, "/v"])
    p = scratch("vlen.h5")
    with h5py.File(p, "w") as f:
        f.create_dataset("v", shape=(3, 3, 3), dtype=h5py.vlen_dtype(np.float32))
    case("variable-length dataset", f"{p}:/v", [p, "/v"])
    p = scratch("group.h5")
    with h5py.File(p, "w") as f:
        f.create_group("v")
    case("a group where the dataset should be", f"{p}:/v", [p, "/v", "group"])
    case("a missing dataset", f"{GOOD_H5}:/nothing/here", [GOOD_H5, "/nothing"])

    # -- geometry attributes --
    for label, value in (("zero", [0.0, 1, 1]), ("negative", [-1.0, 1, 1]), ("NaN", [np.nan, 1, 1]),
                         ("infinite", [np.inf, 1, 1]), ("1e300", [1e300, 1, 1]), ("1e-300", [1e-300, 1, 1]),
                         ("two-value", [1.0, 1.0]), ("string", "1,1,1")):
        p = copy(GOOD_H5, f"spacing_{label}.h5")
        with h5py.File(p, "r+") as f:
            del f["v"].attrs["spacing"]
            f["v"].attrs["spacing"] = value
        case(f"{label} spacing attribute", f"{p}:/v", [p, "/v", "spacing"])
    for label, value in (("NaN", [np.nan, 0, 0]), ("1e200", [1e200, 0, 0])):
        p = copy(GOOD_H5, f"origin_{label}.h5")
        with h5py.File(p, "r+") as f:
            f["v"].attrs["origin"] = value
        case(f"{label} origin attribute", f"{p}:/v", [p, "/v", "origin"])
    p = copy(GOOD_H5, "range_reversed.h5")
    with h5py.File(p, "r+") as f:
        f["v"].attrs["value_range"] = [1.0, 0.0]
    case("value_range with lo > hi", f"{p}:/v", [p, "/v", "value_range"])

    # -- brick stores: metadata --
    def attr(key, value):
        def fn(f):
            if value is None:
                del f.attrs[key]
            else:
                f.attrs[key] = value
        return fn
    for label, key, value in (("format version 2", "format_version", 2), ("chunk 0", "chunk", 0),
                              ("chunk NaN", "chunk", np.nan), ("chunk 1e10", "chunk", 1e10),
                              ("chunk as text", "chunk", "16"), ("levels 0", "levels", 0),
                              ("levels 1000", "levels", 1000), ("levels beyond the datasets", "levels", 9),
                              ("no levels attribute", "levels", None), ("levels as an array", "levels", [2, 2])):
        p = edit_store(f"store_attr_{key}_{len(CASES)}.h5", attr(key, value))
        case(f"store with {label}", p, [p])

    def replace(path, shape, dtype="u1", chunks=(16, 16, 16), fill=None):
        def fn(f):
            del f[path]
            c = tuple(min(a, b) for a, b in zip(chunks, shape)) if chunks else None
            d = f.create_dataset(path, shape=shape, dtype=dtype, chunks=c)
            if fill is not None:
                d[...] = fill
        return fn
    with h5py.File(STORE, "r") as f:
        l1 = f["levels/1"].shape
        s0 = f["stats/0"].shape
        levels = int(f.attrs["levels"])
        dtype0 = f["levels/0"].dtype
    assert levels >= 2
    p = edit_store("store_level_shape.h5", replace("levels/1", (l1[0] + 1, l1[1], l1[2]), dtype0))
    case("store level 1 of the wrong shape", p, [p, "/levels/1", "shape"])
    p = edit_store("store_level_4d.h5", replace("levels/1", l1 + (1,), dtype0, chunks=None))
    case("store level 1 that is 4-D", p, [p, "/levels/1"])
    p = edit_store("store_level_chunks.h5", replace("levels/1", l1, dtype0, chunks=(4, 4, 4)))
    case("store level 1 chunked unlike the store", p, [p, "/levels/1", "chunk"])
    p = edit_store("store_level_missing.h5", lambda f: f.__delitem__("levels/1"))
    case("store without level 1", p, [p, "/levels/1"])
    p = edit_store("store_level0_string.h5",
                   replace("levels/0", (2, 2, 2), h5py.string_dtype(), chunks=None))
    case("store whose level 0 is a string dataset", p, [p, "/levels/0"])
    p = edit_store("store_stats_shape.h5", replace("stats/0", (s0[0] + 1,) + s0[1:], "f8", chunks=None))
    case("store statistics of the wrong shape", p, [p, "/stats/0", "shape"])
    p = edit_store("store_stats_missing.h5", lambda f: f.__delitem__("stats/0"))
    case("store without statistics", p, [p, "/stats/0"])

    def stats(fn_values):
        def fn(f):
            d = f["stats/0"]
            v = d[...]
            fn_values(v)
            d[...] = v
        return fn
    p = edit_store("store_stats_nan.h5", stats(lambda v: v.__setitem__((0, 0, 0, 0), np.nan)))
    case("store statistics holding NaN", p, [p, "/stats/0", "NaN"])
    p = edit_store("store_stats_reversed.h5", stats(lambda v: v.__setitem__((0, 0, 0), [1.0, 0.0])))
    case("store statistics with min > max", p, [p, "/stats/0", "min"])

    def narrow(v):
        v[..., 0] = 0.0
        v[..., 1] = 1e-3  # the sphere reaches 1: every chunk holds values above its "max"
    p = edit_store("store_stats_narrow.h5", stats(narrow))
    case("store statistics narrower than the data", p, [p, "/stats/0"], args=READ_ALL)
    p = edit_store("store_stats_text.h5", replace("stats/0", s0, h5py.string_dtype(), chunks=None))
    case("store statistics stored as strings", p, [p, "/stats/0"])
    p = edit_store("store_level_spacing.h5", lambda f: f["levels/0"].attrs.__setitem__("spacing", [np.nan, 1, 1]))
    case("store level 0 with a NaN spacing", p, [p, "/levels/0", "spacing"])

    # -- raw files and sidecars --
    sidecar = json.load(open(GOOD_RAW + ".json"))

    def raw_case(label, text, raw=None, names=(), ok=()):
        d = scratch(f"raw_{len(CASES)}")
        os.makedirs(d)
        if raw is not False:
            shutil.copyfile(GOOD_RAW, os.path.join(d, "good.raw"))
        if raw is not None and raw is not False:
            raw(os.path.join(d, "good.raw"))
        js = os.path.join(d, "good.json")
        with open(js, "w") as f:
            f.write(text if isinstance(text, str) else json.dumps(text))
        case(label, js, [js, *names], ok=ok)

    def with_(**kw):
        s = dict(sidecar)
        for k, v in kw.items():
            if v is None:
                s.pop(k, None)
            else:
                s[k] = v
        return s
    full = json.dumps(sidecar)
    raw_case("sidecar cut short", full[: len(full) // 2])
    raw_case("sidecar that is a list", "[1, 2, 3]")
    raw_case("sidecar with NaN (not JSON)", full.replace('"spacing": [', '"spacing": [NaN, '))
    raw_case("sidecar dims of 2^40", with_(dims=[1 << 40, 1, 1]), names=["too large"])
    raw_case("sidecar dims 2^62 each", with_(dims=[1 << 62] * 3), names=["too large"])
    raw_case("sidecar dims negative", with_(dims=[-40, 30, 20]))
    raw_case("sidecar dims 2^64 - 1", full.replace('"dims": [40', '"dims": [18446744073709551615'))
    raw_case("sidecar dims as floats", with_(dims=[40.5, 30, 20]))
    raw_case("sidecar dims of two values", with_(dims=[40, 30]))
    raw_case("sidecar unknown dtype", with_(dtype="u128"))
    raw_case("sidecar dtype as a number", with_(dtype=8))
    raw_case("sidecar version 1e300", full.replace('"version": 1', '"version": 1e300'))
    raw_case("sidecar without a version", with_(version=None))
    raw_case("sidecar format as a number", with_(format=3))
    raw_case("sidecar big-endian", with_(byte_order="big"))
    raw_case("sidecar zero spacing", with_(spacing=[0, 1, 1]), names=["spacing"])
    raw_case("sidecar negative spacing", with_(spacing=[1, -1, 1]), names=["spacing"])
    raw_case("sidecar spacing 1e308", with_(spacing=[1e308, 1, 1]), names=["spacing"])
    raw_case("sidecar spacing as text", with_(spacing="1,1,1"), names=["spacing"])
    raw_case("sidecar value_range reversed", with_(value_range=[255, 0]), names=["value_range"])
    raw_case("sidecar value_range beyond float", with_(value_range=[-1e308, 1e308]), names=["value_range"])
    raw_case("sidecar file missing", with_(file="nothere.raw"), raw=False, names=["nothere.raw"])
    raw_case("sidecar file is a folder", with_(file="."), names=["not a regular file"])
    raw_case("sidecar file is not a string", with_(file=["good.raw"]))
    raw_case("raw file one byte short", sidecar, raw=lambda r: os.truncate(r, os.path.getsize(r) - 1), names=["good.raw"])
    raw_case("raw file one byte long", sidecar, raw=lambda r: open(r, "ab").write(b"\0"), names=["good.raw"])
    raw_case("sidecar of 2 MiB", '{"format": "voxstream-raw", "pad": "' + "x" * (2 << 20) + '"}')
    raw_case("sidecar nested 100000 deep", "[" * 100000 + "]" * 100000)

    # -- NRRD --
    def nrrd(label, header, payload=b"", names=(), ext=".nrrd"):
        p = scratch(f"n{len(CASES)}{ext}")
        with open(p, "wb") as f:
            f.write(header.encode() if isinstance(header, str) else header)
            f.write(payload)
        case(label, p, [p, *names])
    u8 = data.tobytes()
    head = "NRRD0004\ntype: uchar\ndimension: 3\nsizes: 40 30 20\nencoding: raw\n"
    nrrd("NRRD header cut short", head[:30])
    nrrd("NRRD data one byte short", head + "\n", u8[:-1])
    nrrd("NRRD sizes 2^40", head.replace("40 30 20", f"{1 << 40} 1 1") + "\n", u8, names=["too large"])
    nrrd("NRRD sizes of 9 digits each", head.replace("40 30 20", "999999999 999999999 999999999") + "\n", u8,
         names=["too large"])
    nrrd("NRRD negative size", head.replace("40 30 20", "40 -30 20") + "\n", u8)
    nrrd("NRRD dimension 4", head.replace("dimension: 3", "dimension: 4") + "\n", u8)
    nrrd("NRRD byte skip 2^63 - 1", head + f"byte skip: {(1 << 63) - 1}\n\n", u8)
    nrrd("NRRD line skip 2^62", head + f"line skip: {1 << 62}\n\n", u8)
    nrrd("NRRD zero spacing", head + "spacings: 0 1 1\n\n", u8, names=["spacing"])
    nrrd("NRRD oblique space directions", head + "space dimension: 3\nspace directions: (1,1,0) (0,1,0) (0,0,1)\n\n", u8)
    nrrd("NRRD without the blank line", head, b"")
    nrrd("NRRD gzip that is not gzip", head.replace("raw", "gzip") + "\n", u8)
    import gzip
    z = gzip.compress(u8)
    bad = bytearray(z)
    for i in range(len(bad) // 3, len(bad) // 3 + 32):
        bad[i] ^= 0x5A
    nrrd("NRRD gzip with flipped bytes", head.replace("raw", "gzip") + "\n", bytes(bad))
    nrrd("NRRD gzip cut short", head.replace("raw", "gzip") + "\n", z[: len(z) // 2])
    nrrd("NRRD gzip of the wrong size", head.replace("40 30 20", "40 30 21").replace("raw", "gzip") + "\n", z)
    nrrd("NRRD gzip byte skip 2^63 - 1",
         head.replace("raw", "gzip") + f"byte skip: {(1 << 63) - 1}\n\n", z)
    nrrd("detached NRRD naming a missing file", head + "data file: missing.raw\n", b"", names=["missing.raw"],
         ext=".nhdr")
    nrrd("NRRD with a 2 MiB header line", "NRRD0004\n" + "x" * (2 << 20) + "\n")

    # -- NumPy --
    def npy(label, blob, names=()):
        p = scratch(f"p{len(CASES)}.npy")
        with open(p, "wb") as f:
            f.write(blob)
        case(label, p, [p, *names])

    def npy_header(d):
        h = repr(d).encode()
        h += b" " * ((64 - (10 + len(h) + 1) % 64) % 64) + b"\n"
        return b"\x93NUMPY\x01\x00" + struct.pack("<H", len(h)) + h
    good = npy_header({"descr": "|u1", "fortran_order": False, "shape": (20, 30, 40)})
    npy("npy data cut short", good + u8[:-100])
    npy("npy 4-D", npy_header({"descr": "|u1", "fortran_order": False, "shape": (2, 10, 30, 40)}) + u8, ["4-D"])
    npy("npy shape 2^40", npy_header({"descr": "|u1", "fortran_order": False, "shape": (1, 1, 1 << 40)}) + u8,
        ["too large"])
    npy("npy complex", npy_header({"descr": "<c8", "fortran_order": False, "shape": (2, 2, 2)}) + b"\0" * 64)
    npy("npy object array", npy_header({"descr": "|O", "fortran_order": False, "shape": (2, 2, 2)}) + b"\0" * 64)
    npy("npy structured", npy_header({"descr": [("a", "<f4")], "fortran_order": False, "shape": (2, 2, 2)}) + b"\0" * 32)
    npy("npy header garbage", b"\x93NUMPY\x01\x00\x40\x00" + b"{'descr': '|u1', 'shape': (((((" + b" " * 33 + b"\n")
    npy("npy header nested 10000 deep", b"\x93NUMPY\x01\x00" + struct.pack("<H", 20000) + b"(" * 20000)
    npy("npy header length past the file", b"\x93NUMPY\x01\x00\xff\xff{'descr'")

    # -- files an input refers to: outside its folder (unless --allow-external-files), FIFOs --
    outside = scratch("outside.raw")  # beside the case folders, not in them
    shutil.copyfile(GOOD_RAW, outside)
    passwd_size = os.path.getsize("/etc/passwd")
    up = "../" * 24 + "etc/passwd"  # /etc/passwd from any folder: ".." stops at the root

    def allowed(label, spec):  # the same input with --allow-external-files: accepted by each command
        for command in ("info", "render", "brick"):
            case(f"{label}, --allow-external-files", spec, [], ok=(command,), args=["--allow-external-files"],
                 commands=(command,))

    raw_case("sidecar file outside its folder", with_(file="../outside.raw"), names=["../outside.raw", "outside its folder"])
    allowed("sidecar file outside its folder", CASES[-1].spec)
    raw_case("sidecar file ../../(...)/etc/passwd", with_(file=up, dims=[1, 1, passwd_size]), names=[up, "outside its folder"])
    allowed("sidecar file ../../(...)/etc/passwd", CASES[-1].spec)
    raw_case("sidecar file /etc/passwd", with_(file="/etc/passwd", dims=[1, 1, passwd_size]),
             names=["/etc/passwd", "outside its folder"])
    allowed("sidecar file /etc/passwd", CASES[-1].spec)

    def to_outside(r):
        os.remove(r)
        os.symlink(outside, r)
    raw_case("sidecar file a symlink to a file outside its folder", sidecar, raw=to_outside,
             names=["good.raw", "outside its folder"])

    def to_fifo(r):
        os.remove(r)
        os.mkfifo(r)
    raw_case("sidecar file is a FIFO", sidecar, raw=to_fifo, names=["good.raw", "FIFO"])
    passwd_head = head.replace("40 30 20", f"1 1 {passwd_size}")
    nrrd("detached NRRD data file ../../(...)/etc/passwd", passwd_head + f"data file: {up}\n",
         names=[up, "outside its folder"], ext=".nhdr")
    allowed("detached NRRD data file ../../(...)/etc/passwd", CASES[-1].spec)
    nrrd("detached NRRD data file /etc/passwd", passwd_head + "data file: /etc/passwd\n",
         names=["/etc/passwd", "outside its folder"], ext=".nhdr")
    os.mkfifo(scratch("nrrd_data.fifo"))
    nrrd("detached NRRD data file is a FIFO", head + "data file: nrrd_data.fifo\n", names=["nrrd_data.fifo", "FIFO"],
         ext=".nhdr")
    p = scratch("fifo.h5")
    os.mkfifo(p)
    case("HDF5 file that is a FIFO", f"{p}:/v", [p, "FIFO"])
    ext_dir = scratch("external")
    os.makedirs(ext_dir)
    shutil.copyfile(GOOD_RAW, os.path.join(ext_dir, "data.bin"))
    os.mkfifo(os.path.join(ext_dir, "data.fifo"))

    def external(name, target, shape=(20, 30, 40)):
        q = os.path.join(ext_dir, name)
        with h5py.File(q, "w") as f:
            f.create_dataset("v", shape=shape, dtype="u1", external=[(target, 0, int(np.prod(shape)))])
        return f"{q}:/v"
    spec = external("inside.h5", "data.bin")
    case("HDF5 external storage beside the file", spec, [], ok=("info", "render", "brick"))
    spec = external("outside.h5", "../outside.raw")
    case("HDF5 external storage outside the file's folder", spec, [spec.split(":")[0], "../outside.raw", "outside its folder"])
    allowed("HDF5 external storage outside the file's folder", spec)
    spec = external("passwd.h5", "/etc/passwd", (1, 1, passwd_size))
    case("HDF5 external storage /etc/passwd", spec, [spec.split(":")[0], "/etc/passwd", "outside its folder"])
    spec = external("fifo.h5", "data.fifo")
    case("HDF5 external storage that is a FIFO", spec, [spec.split(":")[0], "data.fifo", "FIFO"])
    p = os.path.join(ext_dir, "virtual.h5")
    layout = h5py.VirtualLayout(shape=(20, 30, 40), dtype="f4")
    layout[...] = h5py.VirtualSource(GOOD_H5, "v", shape=(20, 30, 40))
    with h5py.File(p, "w") as f:
        f.create_virtual_dataset("v", layout)
    case("HDF5 virtual dataset (reads another file)", f"{p}:/v", [p, "virtual dataset"])

    # -- transfer functions (render --tf FILE) --
    def tf(label, text, names=()):
        p = scratch(f"tf{len(CASES)}.json")
        with open(p, "w") as f:
            f.write(text)
        case(label, f"{GOOD_H5}:/v", [p, *names], args=["--tf", p], commands=("render",))
    tf("TF JSON cut short", '[{"Name": "x", "RGBPoints": [0, 1, 0')
    tf("TF RGBPoints of 5 numbers", '{"RGBPoints": [0, 1, 0, 0, 1]}', ["RGBPoints"])
    tf("TF unsorted points", '{"RGBPoints": [1, 1, 0, 0, 0, 0, 1, 0]}', ["sorted"])
    tf("TF color above 1", '{"RGBPoints": [0, 2, 0, 0, 1, 0, 1, 0]}', ["RGBPoints"])
    tf("TF number 1e999", '{"RGBPoints": [0, 1, 0, 0, 1e999, 0, 1, 0]}')
    tf("TF x spanning -1e308..1e308", '{"RGBPoints": [-1e308, 1, 0, 0, 0, 0, 1, 0, 1e308, 0, 0, 1]}')
    tf("TF points as strings", '{"RGBPoints": ["0", 1, 0, 0]}', ["RGBPoints"])
    tf("TF empty list", "[]")
    tf("TF nested 100000 deep", "[" * 100000 + "]" * 100000)
    tf("TF ColorSpace as a number", '{"RGBPoints": [0, 1, 0, 0], "ColorSpace": 3}', ["ColorSpace"])
    tf("TF of 20 MiB", '{"RGBPoints": [0, 1, 0, 0], "pad": "' + "x" * (20 << 20) + '"}')

    # -- hostile command-line values (render) --
    for label, args, names in (
            ("--width 0", ["--width", 0], ["--width"]),
            ("--width 100000", ["--width", 100000], ["--width"]),
            ("--height -5", ["--height", -5], ["--height"]),
            ("--zoom 0", ["--zoom", 0], ["--zoom"]),
            ("--zoom nan", ["--zoom", "nan"], ["--zoom"]),
            ("--spacing 1e300 override", ["--spacing", "1e300,1e300,1e300"], ["--spacing"]),
            ("--origin inf override", ["--origin", "inf,0,0"], ["--origin"]),
            ("--step 1e-300", ["--step", "1e-300"], ["--step"]),
            ("--brick 0", ["--brick", 0], ["--brick"]),
            ("--brick 100000", ["--brick", 100000], ["--brick"]),
            ("--batch 1", ["--batch", 1], ["--batch"]),
            ("--batch 1e30", ["--batch", "1e30"], ["--batch"]),
            ("--memory -1", ["--memory", "-1"], ["--memory"]),
            ("--tf-range 1,0", ["--tf-range", "1,0"], ["--tf-range"]),
            ("--tf-range nan,1", ["--tf-range", "nan,1"], ["--tf-range"]),
            ("--tf-range -1e308,1e308", ["--tf-range", "-1e308,1e308"], ["--tf-range"]),
            ("--frames 0", ["--frames", 0], ["--frames"]),
            ("--lod 99", ["--lod", 99], ["--lod"]),
    ):
        case(f"render {label}", f"{GOOD_H5}:/v" if "--lod" not in args else STORE, names, args=args, commands=("render",))
    for label, args, names in (
            ("--chunk 2^31", ["--chunk", 1 << 31], ["--chunk"]),

            ("--memory 1", ["--memory", 1], ["--memory"]),
            ("--dims 2^40 for a raw file", ["--dims", f"{1 << 40},1,1", "--dtype", "u8"], ["--dims"])):
        case(f"brick {label}", GOOD_RAW if "--dims" in args else f"{GOOD_H5}:/v", names, args=args,
             commands=("brick",))
    cases_cli_limits.add(case, GOOD_H5)


# ---- running them ----------------------------------------------------------------------------

def leftovers():
    return sorted(os.listdir(OUT))


def command_line(c, command):
    def defaults(*pairs):  # the options among these that the case does not set itself
        out = []
        for key, value in zip(pairs[::2], pairs[1::2]):
            if key not in c.args:
                out += [key, value]
        return out
    if command == "info":
        return ["info", c.spec, "--scan", *(c.args if c.commands == ("info",) else [])]
    if command == "render":
        return ["render", c.spec, "-o", os.path.join(OUT, "image.png"), *defaults("--width", 48, "--height", 40),
                *c.args]
    return ["brick", c.spec, "-o", os.path.join(OUT, "store.h5"), *defaults("--memory", "64M"),
            *(c.args if c.commands == ("brick",) else [])]


def run_case(c, command):
    """Returns a list of problems (empty: the run behaved)."""
    args = command_line(c, command)
    t0 = time.time()
    try:
        p = vox(*args)
    except subprocess.TimeoutExpired:
        for f in leftovers():
            os.remove(os.path.join(OUT, f))
        return [f"no answer within {RUN_TIMEOUT} s (hang?)"]
    dt = time.time() - t0
    problems = []
    lines = p.stderr.strip().splitlines()
    if command in c.ok:
        if p.returncode != 0:
            problems.append(f"expected success, got exit {p.returncode}: {p.stderr.strip()[:300]}")
    else:
        if p.returncode != 2:
            problems.append(f"exit status {p.returncode}, expected 2")
        if len(lines) != 1:
            problems.append(f"{len(lines)} lines on stderr, expected 1")
        elif not lines[0].startswith((f"voxstream {command}: error: ", "voxstream: error: ")):
            problems.append("not a 'voxstream CMD: error:' line")
        for n in c.names:
            if lines and n not in lines[0]:
                problems.append(f"error does not name {n!r}")
    if "Sanitizer" in p.stderr or "runtime error" in p.stderr:
        problems.append("sanitizer report")
    left = leftovers()
    if left and command not in c.ok:
        problems.append(f"left {left} behind")
    for f in left:
        os.remove(os.path.join(OUT, f))
    if problems:
        problems.append(f"stderr: {p.stderr.strip()[:600]!r} ({dt:.1f} s)")
    return problems


def digest(path):
    with open(path, "rb") as f:
        return hash(f.read())


def output_safety():
    """The renderer writes only its named output, never over its input, and atomically: checks
    that return (description, problems)."""
    results = []
    # An input given as the output, through another name for the same file included.
    vol = scratch("vol.npy")
    np.save(vol, np.random.default_rng(2).random((6, 7, 8), np.float32))
    os.link(vol, scratch("vol_link.npy"))
    before = digest(vol)
    for out in (vol, scratch("vol_link.npy"), os.path.join(SCRATCH, ".", "vol.npy")):
        p = vox("render", vol, "-o", out, "--width", 8, "--height", 8)
        problems = []
        if p.returncode != 2 or "overwrite" not in p.stderr or len(p.stderr.strip().splitlines()) != 1:
            problems.append(f"exit {p.returncode}: {p.stderr.strip()!r}")
        if digest(vol) != before:
            problems.append("the input changed")
        results.append((f"render -o {os.path.relpath(out, SCRATCH)} (the input itself)", problems))
    # A failing render leaves an earlier image alone (written under a temporary name, renamed).
    image = scratch("kept.png")
    p = vox("render", f"{GOOD_H5}:/v", "-o", image, "--width", 16, "--height", 16)
    assert p.returncode == 0, p.stderr
    before = digest(image)
    problems = []
    for bad in (["--tf", scratch("nothere.json")], ["--width", 0], ["--lod", 5]):
        p = vox("render", f"{GOOD_H5}:/v", "-o", image, *bad)
        if p.returncode != 2:
            problems.append(f"{bad}: exit {p.returncode}")
    broken = scratch("deflate_flipped.h5")
    p = vox("render", f"{broken}:/v", "-o", image, *READ_ALL)
    if p.returncode != 2:
        problems.append(f"corrupt chunk: exit {p.returncode}")
    if digest(image) != before:
        problems.append("the earlier image changed")
    if [f for f in os.listdir(SCRATCH) if f.startswith(".kept.png.tmp")]:
        problems.append("a temporary image was left behind")
    results.append(("failing renders leave an earlier image untouched", problems))
    # SIGKILL during a render: no image at the target name.
    problems = []
    target = scratch("killed.png")
    for delay in (0.05, 0.2, 0.5):
        proc = subprocess.Popen([BIN, "render", f"{GOOD_H5}:/v", "-o", target, "--width", "2048", "--height", "2048",
                                 "--frames", "50"], stderr=subprocess.DEVNULL)
        time.sleep(delay)
        proc.kill()
        proc.wait()
        if os.path.exists(target):
            problems.append(f"an image appeared though killed after {delay} s")
            os.remove(target)
    results.append(("render killed with SIGKILL leaves no image", problems))
    # Many ranks: a corrupt chunk that only one rank reads still ends the whole job quickly.
    mpirun = shutil.which("mpirun")
    if mpirun and "mpi transport: built" in vox("version").stdout:
        env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
                   OMPI_MCA_rmaps_base_oversubscribe="1")
        for broken in (scratch("store_flipped.h5"), scratch("store_chunk_past_eof.h5")):
            problems = []
            target = os.path.join(OUT, "mpi.png")
            t0 = time.time()
            try:
                p = subprocess.run([mpirun, "-np", "2", BIN, "render", broken, "-o", target, "--width", "48",
                                    "--height", "40", *READ_ALL], capture_output=True, text=True, timeout=120, env=env)
                if p.returncode == 0:
                    problems.append("the job succeeded")
                errors = [line for line in p.stderr.splitlines() if line.startswith("voxstream render: error")]
                if not errors or not all(broken in line for line in errors):
                    problems.append(f"no error line naming the file: {p.stderr.strip()[:400]!r}")
                if time.time() - t0 > 60:
                    problems.append(f"took {time.time() - t0:.0f} s")
            except subprocess.TimeoutExpired:
                problems.append("the job hung")
            if os.path.exists(target):
                problems.append("an image was written")
                os.remove(target)
            results.append((f"2 ranks, {os.path.basename(broken)} read by one of them: the job ends", problems))
    return results


def one_line_error(p, names=(), codes=(2,)):
    """Problems with a run that had to fail: exit status, one stderr line, the names in it."""
    problems = []
    lines = p.stderr.strip().splitlines()
    if p.returncode not in codes:
        problems.append(f"exit status {p.returncode}, expected {' or '.join(map(str, codes))}")
    if len(lines) != 1:
        problems.append(f"{len(lines)} lines on stderr, expected 1")
    for n in names:
        if lines and n not in lines[0]:
            problems.append(f"error does not name {n!r}")
    if problems:
        problems.append(f"stderr: {p.stderr.strip()[:600]!r}")
    return problems


def temporaries(folder):
    return [f for f in os.listdir(folder) if ".tmp" in f]


def mount_tmpfs(folder, options):
    """A small file system of our own (root only); False where this machine does not allow it."""
    os.makedirs(folder, exist_ok=True)
    if os.geteuid() != 0 or not shutil.which("mount"):
        return False
    return subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", folder], capture_output=True).returncode == 0


def unmount(folder):
    subprocess.run(["umount", folder], capture_output=True)


def file_handling():
    """Outputs against inputs, folders that cannot take them, full disks, stale temporaries and
    inputs that shrink while read: checks that return (description, problems), or a note when
    this machine cannot run one (None as problems)."""
    results = []
    vol = scratch("fh_vol.h5")
    make_ok("make", "sphere", "-o", f"{vol}:/v", "--dims", "24,20,16")
    tf = scratch("fh_tf.json")
    with open(tf, "w") as f:
        f.write('{"RGBPoints": [0, 0, 0, 0, 1, 1, 1, 1]}')
    small = ["--width", 16, "--height", 16]

    def refused(label, args, names, keep):
        before = {k: digest(k) for k in keep}
        p = vox(*args)
        problems = one_line_error(p, names)
        problems += [f"{k} changed" for k in keep if not os.path.exists(k) or digest(k) != before[k]]
        results.append((label, problems))

    out = lambda name: os.path.join(OUT, name)
    # -- every output against every input (and the other outputs), before any work --
    refused("render --stats INPUT", ["render", f"{vol}:/v", "-o", out("i.png"), "--stats", vol, *small], [vol, "overwrite"], [vol])
    refused("render --stats TF-PRESET", ["render", f"{vol}:/v", "-o", out("i.png"), "--tf", tf, "--stats", tf, *small],
            [tf, "overwrite"], [vol, tf])
    refused("render -o X.png --stats X.png", ["render", f"{vol}:/v", "-o", out("x.png"), "--stats", out("x.png"), *small],
            [out("x.png")], [vol])
    refused("profile --json INPUT", ["profile", f"{vol}:/v", "--frames", 1, "--json", vol, *small], [vol, "overwrite"], [vol])
    refused("profile --trace INPUT", ["profile", f"{vol}:/v", "--frames", 1, "--trace", vol, *small], [vol, "overwrite"], [vol])
    refused("profile --trace T --json T", ["profile", f"{vol}:/v", "--frames", 1, "--trace", out("t.json"), "--json",
                                            out("t.json"), *small], [out("t.json")], [vol])
    base = scratch("fh_base.json")
    with open(base, "w") as f:
        f.write('{"median_frame_ms": 1}')
    refused("profile --json BASELINE", ["profile", f"{vol}:/v", "--frames", 1, "--baseline", base, "--json", base, *small],
            [base, "overwrite"], [base])
    fifo = scratch("fh_base.fifo")
    os.mkfifo(fifo)
    refused("profile --baseline FIFO (refused, not waited on)", ["profile", f"{vol}:/v", "--frames", 1, "--baseline", fifo, *small],
            [fifo, "FIFO"], [vol])
    img = scratch("fh_a.npy")
    np.save(img, np.zeros((4, 4, 4), np.float32))
    refused("compare --diff INPUT", ["compare", img, img, "--diff", img], [img, "overwrite"], [img])
    # brick: the files an input refers to, and the XDMF written beside the store
    d = scratch("fh_brick")
    os.makedirs(d)
    raw = os.path.join(d, "s.xdmf")  # raw data that happens to sit where the store's sidecar goes
    shutil.copyfile(GOOD_RAW, raw)
    side = json.load(open(GOOD_RAW + ".json"))
    side["file"] = "s.xdmf"
    js = os.path.join(d, "raw.json")
    with open(js, "w") as f:
        json.dump(side, f)
    refused("brick -o S.h5 where S.xdmf is the input's raw file", ["brick", js, "-o", os.path.join(d, "s.h5")],
            [raw, "overwrite", js], [raw, js])
    data = os.path.join(d, "data.h5")  # a detached NRRD's data file, named like a store
    shutil.copyfile(GOOD_RAW, data)
    nhdr = os.path.join(d, "n.nhdr")
    with open(nhdr, "w") as f:
        f.write("NRRD0004\ntype: uchar\ndimension: 3\nsizes: 40 30 20\nencoding: raw\ndata file: data.h5\n")
    refused("brick -o DATA where DATA is a detached NRRD's data file", ["brick", nhdr, "-o", data], [data, "overwrite"], [data, nhdr])
    # make into an HDF5 file that holds other datasets: refused; --overwrite replaces the file
    held = scratch("fh_held.h5")
    shutil.copyfile(GOOD_H5, held)
    refused("make -o EXISTING.h5:/new", ["make", "box", "-o", f"{held}:/new", "--dims", "4,4,4"], [held, "other objects", "--overwrite"],
            [held])
    p = vox("make", "box", "-o", f"{held}:/new", "--dims", "4,4,4", "--overwrite")
    problems = [] if p.returncode == 0 else [f"exit {p.returncode}: {p.stderr.strip()!r}"]
    with h5py.File(held, "r") as f:
        if sorted(f.keys()) != ["new"]:
            problems.append(f"the file holds {sorted(f.keys())}, expected only /new")
    results.append(("make -o EXISTING.h5:/new --overwrite replaces the whole file", problems))
    results.append(("no temporaries left by the refused runs", [f"left {temporaries(x)}" for x in (OUT, SCRATCH, d)
                                                                if temporaries(x)]))
    for f in os.listdir(OUT):
        os.remove(os.path.join(OUT, f))

    # -- a stale temporary of a dead run beside the target: removed by the next run --
    child = subprocess.Popen(["true"])
    child.wait()
    stale = out(f".i.png.tmp-{child.pid}-0")
    with open(stale, "w") as f:
        f.write("partial")
    p = vox("render", f"{vol}:/v", "-o", out("i.png"), *small)
    results.append(("a dead run's .i.png.tmp-PID-0 is removed by the next render",
                    ([f"exit {p.returncode}"] if p.returncode else []) + (["still there"] if os.path.exists(stale) else [])))
    for f in os.listdir(OUT):
        os.remove(os.path.join(OUT, f))

    # -- an output folder that cannot be written: refused before any output is written --
    ro = scratch("fh_readonly")
    read_only = mount_tmpfs(ro, "size=1M,ro")  # root writes into any folder its permissions deny
    if not read_only and os.geteuid() != 0:
        os.chmod(ro, 0o555)
        read_only = True
    if read_only:
        try:
            p = vox("render", f"{vol}:/v", "-o", out("i.png"), "--stats", os.path.join(ro, "s.json"), *small)
            problems = one_line_error(p, [ro, "not writable"])
            if os.listdir(OUT):
                problems.append(f"wrote {os.listdir(OUT)} though --stats could not be written")
            results.append(("render --stats into a read-only folder writes nothing", problems))
        finally:
            unmount(ro)
            os.chmod(ro, 0o755)
            for f in os.listdir(OUT):
                os.remove(os.path.join(OUT, f))
    else:
        results.append(("render --stats into a read-only folder: skipped, no read-only folder here (root without mount)", None))

    # -- a full disk: exit 1, one line, and neither outputs nor temporaries --
    full = scratch("fh_full")
    if mount_tmpfs(full, "size=2M"):
        try:
            p = vox("make", "sphere", "-o", f"{full}/big.h5:/v", "--dims", "100,100,100")
            results.append(("make of 4 MB into 2 MB", one_line_error(p, [f"{full}/big.h5", "No space left"], (1,)) +
                            [f"left {os.listdir(full)}" for _ in [0] if os.listdir(full)]))
            with open(os.path.join(full, "filler"), "wb") as f:  # the rest of the disk
                try:
                    f.write(b"\0" * (2 << 20))
                except OSError:
                    pass
            for label, args, target in (
                    ("render --stats onto a full disk", ["render", f"{vol}:/v", "-o", out("i.png"), "--stats",
                                                         f"{full}/s.json", *small], f"{full}/s.json"),
                    ("profile --json onto a full disk", ["profile", f"{vol}:/v", "--frames", 1, "--json", f"{full}/p.json",
                                                         "--trace", out("t.json"), *small], f"{full}/p.json"),
                    ("brick onto a full disk", ["brick", f"{vol}:/v", "-o", f"{full}/b.h5"], f"{full}/b.h5"),
                    ("make onto a full disk", ["make", "box", "-o", f"{full}/m.raw", "--dims", "64,64,64"], f"{full}/m.raw")):
                p = vox(*args)
                problems = one_line_error(p, [target], (1,))
                left = [f for f in os.listdir(full) if f != "filler"] + os.listdir(OUT)
                if left:
                    problems.append(f"left {left} (all outputs or none)")
                results.append((label, problems))
                for f in os.listdir(OUT):
                    os.remove(os.path.join(OUT, f))
        finally:
            unmount(full)
    else:
        results.append(("full disk: skipped, cannot mount a small tmpfs here (needs root)", None))

    # -- an input that shrinks while it is read: one line, no signal --
    npy_big = scratch("fh_big.npy")
    np.save(npy_big, np.random.default_rng(5).random((128, 128, 160), np.float32))
    target = out("shrunk.h5")
    proc = subprocess.Popen([BIN, "brick", npy_big, "-o", target, "--zstd", "19", "--memory", "32M", "--chunk", "32"],
                            stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 60
    while proc.poll() is None and not temporaries(OUT) and time.time() < deadline:
        time.sleep(0.01)
    time.sleep(0.2)
    os.truncate(npy_big, 4096)
    _, err = proc.communicate(timeout=RUN_TIMEOUT)
    results.append(("brick of a .npy truncated while it is read",
                    one_line_error(subprocess.CompletedProcess([], proc.returncode, "", err), [npy_big], (1, 2)) +
                    [f"left {os.listdir(OUT)}" for _ in [0] if os.listdir(OUT)]))
    for f in os.listdir(OUT):
        os.remove(os.path.join(OUT, f))
    store_big = scratch("fh_store.h5")
    make_ok("make", "shells", "-o", store_big, "--store", "--dims", "192,192,192", "--chunk", "32")
    proc = subprocess.Popen([BIN, "render", store_big, "-o", out("shrunk.png"), "--width", "256", "--height", "256", *READ_ALL],
                            stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 60
    mapped = False
    while proc.poll() is None and time.time() < deadline and not mapped:  # stopped once the store is mapped
        try:
            mapped = os.path.realpath(store_big) in open(f"/proc/{proc.pid}/maps").read()
        except OSError:
            break
        time.sleep(0.001)
    if mapped:
        os.kill(proc.pid, signal.SIGSTOP)
        os.truncate(store_big, os.path.getsize(store_big) // 3)
        os.kill(proc.pid, signal.SIGCONT)
    _, err = proc.communicate(timeout=RUN_TIMEOUT)
    if not mapped:
        results.append(("render of a store truncated while mapped: skipped, the render ended before it was mapped", None))
    else:
        results.append(("render of a store truncated while it is read",
                        one_line_error(subprocess.CompletedProcess([], proc.returncode, "", err), [store_big], (1, 2)) +
                        [f"left {os.listdir(OUT)}" for _ in [0] if os.listdir(OUT)]))
    for f in os.listdir(OUT):
        os.remove(os.path.join(OUT, f))
    return results


def run_standalone(run, corpus=False):
    """A cases_*.py module's checks alone: `cases_X.py BIN SCRATCH` (corpus: build the shared
    corpus first, for modules that take files from it). Exit status 1 if any check failed."""
    global BIN, SCRATCH, OUT
    BIN, SCRATCH = sys.argv[1], sys.argv[2]
    shutil.rmtree(SCRATCH, ignore_errors=True)
    os.makedirs(SCRATCH)
    OUT = scratch("out")
    os.makedirs(OUT)
    if corpus:
        build_corpus()
    bad = 0
    for name, problems in run(sys.modules[__name__]):
        print(f"{'note' if problems is None else 'ok  ' if not problems else 'FAIL'} {name}", flush=True)
        for pr in problems or []:
            print(f"       {pr}", flush=True)
        bad += bool(problems)
    sys.exit(1 if bad else 0)


def main():
    global BIN, SCRATCH, OUT
    BIN, SCRATCH = sys.argv[1], sys.argv[2]
    summary = sys.argv[sys.argv.index("--summary") + 1] if "--summary" in sys.argv else None
    shutil.rmtree(SCRATCH, ignore_errors=True)
    os.makedirs(SCRATCH)
    OUT = scratch("out")
    os.makedirs(OUT)
    t0 = time.time()
    build_corpus()
    runs = rejected = accepted = 0
    failures = []
    for c in CASES:
        for command in ("info", "render", "brick"):
            if command not in c.commands:
                continue
            runs += 1
            problems = run_case(c, command)
            if command in c.ok:
                accepted += 1
            else:
                rejected += 1
            status = "ok  " if not problems else "FAIL"
            print(f"{status} {command:6} {c.name}", flush=True)
            for pr in problems:
                print(f"       {pr}", flush=True)
            if problems:
                failures.append((c.name, command, problems))
    here = sys.modules[__name__]
    for name, problems in (output_safety() + file_handling() + __import__("cases_camera_conventions").run(here) +
                           __import__("cases_storage_input").run(here)):
        if problems is None:
            print(f"note   {name}", flush=True)
            continue
        runs += 1
        rejected += 1
        print(f"{'ok  ' if not problems else 'FAIL'} output {name}", flush=True)
        for pr in problems:
            print(f"       {pr}", flush=True)
        if problems:
            failures.append((name, "output", problems))
    elapsed = time.time() - t0
    print(f"\n{len(CASES)} hostile inputs, {runs} runs ({rejected} must be rejected, {accepted} may succeed), "
          f"{len(failures)} misbehaved, {elapsed:.0f} s")
    if summary:
        with open(summary, "w") as f:
            json.dump({"inputs": len(CASES), "runs": runs, "must_reject": rejected, "may_succeed": accepted,
                       "misbehaved": len(failures), "seconds": round(elapsed, 1), "binary": BIN}, f, indent=1)
    sys.exit(1 if failures else 0)


if __name__ == "__main__":
    main()
