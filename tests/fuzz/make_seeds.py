#!/usr/bin/python3
"""Writes the seed corpora of tests/fuzz/corpus/<target>/ (small valid and near-valid inputs;
libFuzzer grows its own working corpus from them). Run once after changing a target's input
layout; the seeds are committed.

Targets that read FuzzedDataProvider take their choices from the end of the input (integers,
most significant byte first) and strings/bytes from the front; Tail below encodes choices so.

usage: make_seeds.py [CORPUS_DIR]   (default: tests/fuzz/corpus beside this script)
"""
import gzip
import json
import os
import shutil
import struct
import sys
import zlib

import zstandard

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
CORPUS = sys.argv[1] if len(sys.argv) > 1 else os.path.join(HERE, "corpus")


class Tail:
    """Choices in the order a target consumes them, as FuzzedDataProvider reads them."""

    def __init__(self):
        self.consumed = []

    def integer(self, value, lo, hi):
        r = hi - lo
        n = 0
        while n < 8 and (r >> (8 * n)) > 0:
            n += 1
        v = value - lo
        self.consumed += [(v >> (8 * (n - 1 - i))) & 0xFF for i in range(n)]
        return self

    def boolean(self, b):
        self.consumed.append(1 if b else 0)
        return self

    def u64(self, v):
        return self.integer(v, 0, (1 << 64) - 1)

    def double(self, d):
        return self.u64(struct.unpack("<Q", struct.pack("<d", d))[0])

    def bytes(self):
        return bytes(reversed(self.consumed))


def write(target, name, data):
    d = os.path.join(CORPUS, target)
    os.makedirs(d, exist_ok=True)
    with open(os.path.join(d, name), "wb") as f:
        f.write(data if isinstance(data, bytes) else data.encode())


def transfer_function():
    for f in sorted(os.listdir(os.path.join(ROOT, "tests/stages/presets"))):
        shutil.copyfile(os.path.join(ROOT, "tests/stages/presets", f), os.path.join(CORPUS, "transfer_function", f))
    write("transfer_function", "lab.json", json.dumps([{"Name": "x", "ColorSpace": "Lab", "RGBPoints": [
        0, 0.2, 0.3, 0.9, 0.5, 0.9, 0.9, 0.9, 1, 0.8, 0.1, 0.1], "Points": [0, 0, 0.5, 0, 1, 1, 0.5, 0]}]))
    write("transfer_function", "hsv_log.json", json.dumps({"ColorSpace": "HSV", "HSVWrap": 1, "UseLogScale": True,
                                                           "RGBPoints": [1, 1, 0, 0, 100, 0, 0, 1]}))
    write("transfer_function", "diverging.json", json.dumps({"ColorSpace": "Diverging", "RGBPoints": [
        -5, 0.23, 0.299, 0.754, 5, 0.706, 0.016, 0.15], "Points": [-5, 0, 0.5, 0, 0, 1, 0.2, 1, 5, 0, 0.9, 0.5]}))


def camera_file():
    shutil.copyfile(os.path.join(ROOT, "tests/stages/cameras/paraview_5_11.pvcc"), os.path.join(CORPUS, "camera_file", "paraview_5_11.pvcc"))
    head = '<?xml version="1.0"?>\n<PVCameraConfiguration description="ParaView camera configuration" version="1.0">\n' \
           '<Proxy group="views" type="RenderView" id="1" servers="21">\n'

    def prop(name, *values):
        elements = "".join(f'<Element index="{i}" value="{v}"/>' for i, v in enumerate(values))
        return f'<Property name="{name}" id="1.{name}" number_of_elements="{len(values)}">{elements}</Property>\n'

    tail = "</Proxy>\n</PVCameraConfiguration>\n"
    write("camera_file", "minimal.pvcc", head + prop("CameraPosition", 0, 0, 10) + prop("CameraFocalPoint", 0, 0, 0) +
          prop("CameraViewUp", 0, 1, 0) + tail)
    write("camera_file", "perspective.pvcc", head + prop("CameraPosition", 1e-3, -2e5, 7.25) + prop("CameraFocalPoint", 5, 5, 5) +
          prop("CameraViewUp", 0, 0.1, 1) + prop("CameraViewAngle", 179.5) + prop("CameraParallelScale", 1e-300) +
          prop("CameraParallelProjection", 0) + tail)
    write("camera_file", "degenerate.pvcc", head + prop("CameraPosition", 1, 2, 3) + prop("CameraFocalPoint", 1, 2, 3) +
          prop("CameraViewUp", 0, 0, 1) + tail)


def nrrd_header():
    payload = bytes(range(8))
    head = "NRRD0004\ntype: uchar\ndimension: 3\nsizes: 2 2 2\nencoding: raw\n"
    write("nrrd_header", "raw.nrrd", (head + "\n").encode() + payload)
    write("nrrd_header", "gzip.nrrd", (head.replace("raw", "gzip") + "\n").encode() + gzip.compress(payload))
    write("nrrd_header", "zlib.nrrd", (head.replace("raw", "gzip") + "\n").encode() + zlib.compress(payload))
    f32 = struct.pack("<8f", *range(8))
    write("nrrd_header", "float_big.nrrd",
          ("NRRD0005\n# comment\ntype: float\ndimension: 3\nsizes: 2 2 2\nendian: big\nencoding: raw\n"
           "space dimension: 3\nspace directions: (0.5,0,0) (0,1,0) (0,0,2)\nspace origin: (1,2,3)\n"
           "byte skip: -1\nkey:=value\n\n").encode() + struct.pack(">8f", *range(8)))
    write("nrrd_header", "skips.nrrd", (head + "spacings: 1 2 nan\nline skip: 1\nbyte skip: 2\n\n").encode() +
          b"junk line\nxx" + payload)
    write("nrrd_header", "ushort_gzip_skip.nrrd",
          ("NRRD0004\ntype: unsigned short\ndimension: 3\nsizes: 2 2 1\nendian: little\nencoding: gz\n"
           "byte skip: 3\n\n").encode() + gzip.compress(b"abc" + struct.pack("<4H", 1, 2, 3, 4)))
    write("nrrd_header", "detached.nhdr", head + "data file: vol.raw\n")
    write("nrrd_header", "detached_outside.nhdr", head + "data file: ../../../../etc/passwd\n")
    write("nrrd_header", "detached_absolute.nhdr", head + "data file: /etc/passwd\n")
    write("nrrd_header", "f32.nrrd", ("NRRD0004\ntype: float\ndimension: 3\nsizes: 2 2 2\nendian: little\n"
                                      "encoding: raw\n\n").encode() + f32)


def raw_sidecar():
    base = {"format": "voxstream-raw", "version": 1, "file": "vol.raw", "dims": [40, 30, 20], "dtype": "u8",
            "byte_order": "little", "spacing": [0.5, 1, 2], "origin": [1, 2, 3], "value_range": [0, 255]}
    write("raw_sidecar", "full.json", json.dumps(base, indent=1))
    write("raw_sidecar", "minimal.json", json.dumps({"format": "voxstream-raw", "version": 1, "file": "/abs/v.raw"}))
    write("raw_sidecar", "null_range.json", json.dumps(dict(base, value_range=None, dtype="float32")))
    write("raw_sidecar", "outside.json", json.dumps(dict(base, file="../../../../etc/passwd")))
    write("raw_sidecar", "subfolder.json", json.dumps(dict(base, file="data/../vol.raw")))


def npy_header():
    def npy(shape, descr, payload, major=1, fortran=False):
        d = repr({"descr": descr, "fortran_order": fortran, "shape": tuple(shape)}).encode()
        pre = 10 if major == 1 else 12
        d += b" " * ((64 - (pre + len(d) + 1) % 64) % 64) + b"\n"
        length = struct.pack("<H", len(d)) if major == 1 else struct.pack("<I", len(d))
        return b"\x93NUMPY" + bytes([major, 0]) + length + d + payload
    write("npy_header", "u8.npy", npy((2, 3, 4), "|u1", bytes(range(24))))
    write("npy_header", "f4_v2.npy", npy((2, 2, 2), "<f4", struct.pack("<8f", *range(8)), major=2))
    write("npy_header", "u2_big.npy", npy((1, 2, 3), ">u2", struct.pack(">6H", *range(6)), major=3))
    write("npy_header", "f8_short.npy", npy((2, 2, 2), "<f8", struct.pack("<7d", *range(7))))
    write("npy_header", "image.npy", npy((3, 5, 4), "<f4", bytes(240)))
    write("npy_header", "flat.npy", npy((7,), "<i4", bytes(28)))
    write("npy_header", "fortran.npy", npy((2, 2, 2), "|u1", bytes(8), fortran=True))


def store_metadata():
    # plausible root, two levels halving, full chunk shapes, exact stats shapes, ordered stats
    t = Tail().boolean(True).integer(16, 1, 80).integer(2, 1, 8)
    for k, dims in enumerate(([40, 30, 20], [20, 15, 10])):
        if k > 0:
            t.boolean(True)  # halve the parent
        else:
            t.boolean(False)
            for d in dims:
                t.integer(2, 0, 3).integer(d, -2, 300)
        t.boolean(True)
        for _ in range(3):
            t.boolean(False)  # min(chunk, dims)
        t.u64(0)  # probability 0: no odd chunk axis
        t.u64(0)  # probability 0: exact stats shape
        for i in range(12 if k == 0 else 1):
            t.double(0.0).double(float(i)).boolean(True).boolean(True)
    write("store_metadata", "two_levels.bin", t.bytes())
    write("store_metadata", "any_root.bin", Tail().boolean(False).double(1.0).double(64.0).double(3.0).bytes())
    write("store_metadata", "nan_root.bin", Tail().boolean(False).double(1.0).double(float("nan")).double(1.0).bytes())


def chunk_decode():
    data = bytes(range(256)) * 4 + b"voxstream" * 20

    def seed(name, raw, steps, expected, element=4, mask=None):
        t = Tail().integer(len(steps), 0, 4)
        for sid, params in steps:
            t.integer({1: 0, 2: 1, 32015: 2}[sid], 0, 2).integer(len(params), 0, 2)
            for p in params:
                t.boolean(True).integer(p, 0, 9)
        t.boolean(mask is None)
        if mask is not None:
            t.integer(mask, 0, (1 << 32) - 1)
        t.integer(element, 0, 9).integer(expected, 0, 1 << 22)
        write("chunk_decode", name, raw + t.bytes())

    z = zstandard.ZstdCompressor(level=3).compress(data)
    seed("zstd.bin", z, [(32015, [3])], len(data))
    shuffled = bytes(data[j * 4 + b] for b in range(4) for j in range(len(data) // 4))
    seed("shuffle_zstd.bin", zstandard.ZstdCompressor().compress(shuffled), [(2, [4]), (32015, [])], len(data))
    seed("deflate.bin", zlib.compress(data, 6), [(1, [6])], len(data))
    seed("shuffle_deflate.bin", zlib.compress(shuffled), [(2, []), (1, [1])], len(data))
    seed("deflate_then_zstd.bin", zlib.compress(z), [(32015, [1]), (1, [1])], len(data))
    seed("masked.bin", data, [(32015, [1])], len(data), mask=1)
    nosize = zstandard.ZstdCompressor(write_content_size=False).compress(data)
    seed("zstd_no_size_then_deflate.bin", zlib.compress(nosize), [(32015, []), (1, [])], len(data))


def cli_args():
    def seed(name, fields, camera=b""):
        write("cli_args", name, "".join(f + "\\x" for f in fields).encode() + camera)
    t = (Tail().integer(512, 1, 32768).integer(384, 1, 32768).boolean(True).double(0).boolean(True).double(0)
         .boolean(True).double(0).boolean(False).integer(16, 1, 64))
    seed("defaults.txt", ["64,64,64", "1,1,1", "0,0,0", "1G", "0,1", "f32"], t.bytes())
    seed("odd.txt", ["100x37x25", "0.5, 1, 2", "-1e10,2,3", "512MiB", "-5,5", "uint16"])
    seed("ortho.txt", ["3,3,3", "1e-100,1,1e100", "1e100,0,-1e100", "1.5T", "-1e308,1e308", "i8"],
         Tail().integer(1, 1, 32768).integer(32768, 1, 32768).boolean(False).double(90.0).boolean(False)
         .double(-90.0).boolean(False).double(1e-300).boolean(True).integer(1, 1, 64).bytes())


def main():
    for t in ("transfer_function", "camera_file", "nrrd_header", "raw_sidecar", "npy_header", "store_metadata", "chunk_decode", "cli_args"):
        shutil.rmtree(os.path.join(CORPUS, t), ignore_errors=True)
        os.makedirs(os.path.join(CORPUS, t))
    transfer_function()
    camera_file()
    nrrd_header()
    raw_sidecar()
    npy_header()
    store_metadata()
    chunk_decode()
    cli_args()


if __name__ == "__main__":
    main()
