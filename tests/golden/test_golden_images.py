#!/usr/bin/python3
"""Fixed renders whose float images must keep their bits: each case renders a generated volume
through the voxstream binary to .npy and compares the SHA-256 of its float32 pixels with the
digest recorded in images.json beside this file.

A change meant to leave every image as it was (a refactor, a speed-up) keeps this test
green; a change meant to alter images rewrites the digests with --write and says why in its
commit.

usage: test_golden_images.py VOXSTREAM MPIEXEC|- SCRATCH_DIR [--write]
"""
import hashlib
import json
import os
import shutil
import subprocess
import sys
import unittest

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
DIGESTS = os.path.join(HERE, "images.json")
BIN = MPIRUN = SCRATCH = None
WRITE = False

# Volumes: name -> arguments of `voxstream make` (and `brick` for stores).
VOLUMES = {
    "ml.raw": ["marschner-lobb", "--dims", "48,48,48"],
    "ml_u8.raw": ["marschner-lobb", "--dims", "33,40,27", "--dtype", "u8"],
    "sn.h5": ["supernova", "--dims", "64,64,64"],
    "sphere_u16.h5": ["sphere", "--dims", "40,30,20", "--dtype", "u16", "--spacing", "1,2,0.5", "--origin", "-3,1,2"],
}
VIEW = ["--width", "96", "--height", "80", "--azimuth", "30", "--elevation", "20", "--threads", "2"]

# name -> (input, ranks, extra render arguments). Ranks > 1 run under mpirun.
CASES = {
    "ml_dvr_one_brick": ("ml.raw", 1, []),
    "ml_dvr_brick16": ("ml.raw", 1, ["--brick", "16"]),
    "ml_dvr_brick24": ("ml.raw", 1, ["--brick", "24"]),
    "ml_dvr_ert1": ("ml.raw", 1, ["--brick", "16", "--ert", "1"]),
    "ml_dvr_step2_viridis": ("ml.raw", 1, ["--brick", "16", "--step", "2", "--tf", "viridis"]),
    "ml_dvr_jitter": ("ml.raw", 1, ["--brick", "16", "--jitter", "--step", "1.5"]),
    "ml_dvr_preintegrate": ("ml.raw", 1, ["--brick", "16", "--preintegrate", "--step", "2"]),
    "ml_dvr_axis_ortho": ("ml.raw", 1, ["--brick", "16", "--ortho", "--azimuth", "90", "--elevation", "0"]),
    "ml_dvr_inside": ("ml.raw", 1, ["--brick", "16", "--dolly", "8"]),
    "ml_dvr_tf_range": ("ml.raw", 1, ["--brick", "16", "--tf-range", "0,0.3", "--tf", "black-body"]),
    "ml_dvr_no_skip": ("ml.raw", 1, ["--brick", "16", "--no-empty-skip", "--tf-range", "0.4,0.9"]),
    "ml_mip_brick16": ("ml.raw", 1, ["--brick", "16", "--mode", "mip"]),
    "ml_mip_jitter_ortho": ("ml.raw", 1, ["--brick", "24", "--mode", "mip", "--jitter", "--ortho"]),
    "ml_average_brick16": ("ml.raw", 1, ["--brick", "16", "--mode", "average"]),
    "sn_average_lod_np2": ("sn_store.h5", 2, ["--mode", "average", "--zoom", "0.3"]),
    "ml_average_reference": ("ml.raw", 1, ["--reference", "--mode", "average"]),
    "ml_dvr_reference": ("ml.raw", 1, ["--reference"]),
    "ml_mip_reference": ("ml.raw", 1, ["--reference", "--mode", "mip"]),
    "ml_u8_dvr": ("ml_u8.raw", 1, ["--brick", "8", "--zoom", "1.5"]),
    "ml_u8_mip": ("ml_u8.raw", 1, ["--brick", "8", "--mode", "mip", "--tf", "inferno"]),
    "sn_dvr": ("sn.h5:/v", 1, ["--brick", "16"]),
    "sn_dvr_brick32_opacity_unit": ("sn.h5:/v", 1, ["--brick", "32", "--opacity-unit", "3"]),
    "sn_mip": ("sn.h5:/v", 1, ["--brick", "16", "--mode", "mip"]),
    "sn_dvr_256px_brick64": ("sn.h5:/v", 1, ["--width", "256", "--height", "256"]),
    "sphere_u16_dvr": ("sphere_u16.h5:/v", 1, ["--brick", "8"]),
    "sphere_u16_dvr_override": ("sphere_u16.h5:/v", 1, ["--brick", "8", "--spacing", "1,1,1", "--origin", "0,0,0", "--step", "0.7"]),
    "store_lod_auto": ("sn_store.h5", 1, ["--zoom", "0.3"]),
    "store_lod1": ("sn_store.h5", 1, ["--lod", "1"]),
    "store_lod0_mip": ("sn_store.h5", 1, ["--lod", "0", "--mode", "mip"]),
    "ml_dvr_np2": ("ml.raw", 2, ["--brick", "16"]),
    "ml_dvr_np3_tiles_rr": ("ml.raw", 3, ["--brick", "16", "--partition", "tiles", "--assign", "round-robin"]),
    "ml_mip_np2": ("ml.raw", 2, ["--brick", "16", "--mode", "mip"]),
    "sn_dvr_np3": ("sn.h5:/v", 3, ["--brick", "16"]),
    "store_lod_auto_np2": ("sn_store.h5", 2, ["--zoom", "0.3"]),
    "ml_dvr_shade_brick16": ("ml.raw", 1, ["--brick", "16", "--shade"]),
    "ml_dvr_shade_reference": ("ml.raw", 1, ["--reference", "--shade", "--step", "0.5"]),
    "sphere_u16_dvr_shade_coefficients": ("sphere_u16.h5:/v", 1, ["--brick", "8", "--shade", "--ambient", "0.3",
                                                                  "--specular", "0.5", "--specular-power", "40"]),
    "sn_dvr_shade_lod_np2": ("sn_store.h5", 2, ["--shade", "--zoom", "0.3"]),
    "ml_iso_brick16": ("ml.raw", 1, ["--brick", "16", "--mode", "iso", "--iso", "0.3,0.6"]),
    "ml_iso_reference": ("ml.raw", 1, ["--reference", "--mode", "iso", "--iso", "0.3,0.6"]),
    "sn_iso_np2": ("sn.h5:/v", 2, ["--brick", "16", "--mode", "iso", "--iso", "0.5"]),
}


def path(name):
    return os.path.join(SCRATCH, name)


def local_env():
    """A process no launcher started: the in-process transport."""
    return {k: v for k, v in os.environ.items() if not k.startswith(("OMPI_", "PMI_", "PMIX_", "SLURM_"))}


def run(args, ranks=1):
    if ranks == 1:
        cmd, env = [BIN, *args], local_env()
    else:
        cmd = [MPIRUN, "-n", str(ranks), "--oversubscribe", BIN, *args]
        env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1")
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)
    if p.returncode != 0:
        raise AssertionError(f"{' '.join(cmd)} failed ({p.returncode}):\n{p.stderr}")


def digest(npy):
    image = np.load(npy)
    return hashlib.sha256(np.ascontiguousarray(image, dtype="<f4").tobytes()).hexdigest()


def input_path(spec):
    file, _, dataset = spec.partition(":")
    return path(file) + (":" + dataset if dataset else "")


class GoldenImages(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        for name, args in VOLUMES.items():
            target = path(name) + (":/v" if name.endswith(".h5") else "")
            run(["make", args[0], "-o", target, *args[1:]])
        run(["brick", path("sn.h5") + ":/v", "-o", path("sn_store.h5"), "--chunk", "16"])
        with open(DIGESTS) as f:
            cls.expected = json.load(f) if not WRITE else {}
        cls.actual = {}

    @classmethod
    def tearDownClass(cls):
        if WRITE:
            with open(DIGESTS, "w") as f:
                json.dump(dict(sorted(cls.actual.items())), f, indent=1)
                f.write("\n")

    def test_every_case_has_a_digest(self):
        """//! The list of cases and the recorded digests name the same renders."""
        if WRITE:
            self.skipTest("writing digests")
        cases = set(CASES) if MPIRUN else {n for n, c in CASES.items() if c[1] == 1}
        self.assertEqual(cases - set(self.expected), set(), "cases without a digest")
        self.assertEqual(set(self.expected) - set(CASES), set(), "digests without a case")


def view_with(extra):
    """VIEW with the options extra sets itself left out."""
    view = []
    for k in range(0, len(VIEW), 2):
        if VIEW[k] not in extra:
            view += VIEW[k:k + 2]
    return view + extra


def make_case(name, spec, ranks, extra):
    def test(self):
        if ranks > 1 and not MPIRUN:
            self.skipTest("built without MPI")
        out = path(name + ".npy")
        run(["render", input_path(spec), "-o", out, *view_with(extra)], ranks)
        got = digest(out)
        GoldenImages.actual[name] = got
        if not WRITE:
            self.assertEqual(got, self.expected.get(name), f"{name}: the image's bits changed")
    test.__doc__ = f"//! {name}: the same bits as recorded"
    return test


for _name, (_spec, _ranks, _extra) in CASES.items():
    setattr(GoldenImages, "test_" + _name, make_case(_name, _spec, _ranks, _extra))


if __name__ == "__main__":
    BIN, MPIRUN, SCRATCH = sys.argv[1], sys.argv[2], sys.argv[3]
    if MPIRUN == "-":
        MPIRUN = None
    WRITE = "--write" in sys.argv[4:]
    shutil.rmtree(SCRATCH, ignore_errors=True)
    os.makedirs(SCRATCH)
    unittest.main(argv=[sys.argv[0], "-v"])
