#!/usr/bin/python3
"""MPI integration tests: `mpirun -np N voxstream render` against the one-process render.

usage: test_mpi_render.py VOXSTREAM_BINARY MPIEXEC SCRATCH_DIR
"""
import json
import os
import shutil
import subprocess
import sys
import time
import unittest

import numpy as np

BIN = MPIRUN = SCRATCH = None
VIEW = ["--width", "136", "--height", "72", "--azimuth", "30", "--elevation", "20", "--brick", "16", "--threads", "2"]


def path(name):
    return os.path.join(SCRATCH, name)


def local_env():
    """The environment of a process no launcher started."""
    return {k: v for k, v in os.environ.items()
            if not k.startswith(("OMPI_", "PMI_", "PMIX_", "SLURM_"))}


def mpi_env(**extra):
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1")
    env.update({k: str(v) for k, v in extra.items()})
    return env


def run_local(*args, check=True):
    p = subprocess.run([BIN, *map(str, args)], capture_output=True, text=True, timeout=120, env=local_env())
    if check and p.returncode != 0:
        raise AssertionError(f"voxstream {' '.join(map(str, args))} failed ({p.returncode}):\n{p.stderr}")
    return p


def run_mpi(np_, *args, check=True, timeout=120, **env):
    cmd = [MPIRUN, "-n", str(np_), "--oversubscribe", BIN, *map(str, args)]
    t0 = time.monotonic()
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=mpi_env(**env))
    p.seconds = time.monotonic() - t0
    if check and p.returncode != 0:
        raise AssertionError(f"{' '.join(cmd)} failed ({p.returncode}):\n{p.stderr}")
    return p


class MpiRender(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.vol = path("ml.raw")
        run_local("make", "marschner-lobb", "-o", cls.vol, "--dims", "48,48,48")
        cls.ref = {}
        for mode in ["dvr", "mip"]:
            for ert in ["1", "0.998"]:
                out = path(f"ref_{mode}_{ert}.npy")
                run_local("render", cls.vol, "-o", out, "--mode", mode, "--ert", ert, *VIEW)
                cls.ref[mode, ert] = np.load(out)

    def check_image(self, out, mode, ert, what):
        img = np.load(out)
        ref = self.ref[mode, ert]
        self.assertEqual(img.shape, ref.shape, what)
        err = float(np.abs(img.astype(np.float64) - ref).max())
        self.assertLessEqual(err, 1e-6, f"{what}: max abs {err}")
        self.assertGreater(float(ref[..., 3].max()), 0.1, "the reference image is not empty")

    def test_images_match_one_process_at_1_to_4_ranks(self):
        """DVR and MIP, both partitions, both brick assignments, oblique view, ert disabled."""
        for n in [1, 2, 3, 4]:
            for mode in ["dvr", "mip"]:
                for part in ["round-robin", "tiles"]:
                    for assign in ["kd", "round-robin"]:
                        if n == 1 and (part, assign) != ("round-robin", "kd"):
                            continue
                        out = path(f"img_{n}_{mode}_{part}_{assign}.npy")
                        run_mpi(n, "render", self.vol, "-o", out, "--mode", mode, "--ert", "1",
                                "--partition", part, "--assign", assign, *VIEW)
                        self.check_image(out, mode, "1", f"np {n} {mode} {part} {assign}")

    def test_images_match_with_early_termination(self):
        """The default ert: each rank terminates rays per brick, the reducer drops the rest alike."""
        for n in [2, 3, 4]:
            for assign in ["kd", "round-robin"]:
                out = path(f"ert_{n}_{assign}.npy")
                run_mpi(n, "render", self.vol, "-o", out, "--assign", assign, *VIEW)
                self.check_image(out, "dvr", "0.998", f"np {n} ert 0.998 {assign}")

    def test_tiny_batches_and_stats_of_every_rank(self):
        """256-byte batches: many messages, send queues fill; the stats account for each fragment."""
        out, stats = path("tiny.npy"), path("tiny.json")
        run_mpi(3, "render", self.vol, "-o", out, "--batch", "256", "--stats", stats, "--ert", "1", *VIEW)
        self.check_image(out, "dvr", "1", "np 3 --batch 256")
        with open(stats) as f:
            s = json.load(f)
        self.assertTrue(s["transport"].startswith("mpi (rank 0 of 3"), s["transport"])
        ranks = s["ranks"]
        self.assertEqual([r["rank"] for r in ranks], [0, 1, 2])
        mr = [r["mapreduce"] for r in ranks]
        self.assertEqual(sum(r["fragments"] for r in ranks), s["fragments"])
        self.assertEqual(sum(m["values_sent"] for m in mr), sum(m["values_received"] for m in mr))
        self.assertEqual(sum(m["bytes_sent"] for m in mr), sum(m["bytes_received"] for m in mr))
        # Every brick of the plan is some rank's, once.
        b = s["bricks"]
        self.assertEqual(sum(r["bricks"]["read"] + r["bricks"]["occluded"] for r in ranks),
                         b["total"] - b["outside_view"] - b["skipped_by_stats"])
        for r, m in zip(ranks, mr):
            self.assertEqual(m["values_emitted"], m["values_kept"] + m["values_sent"])
            self.assertGreater(r["bricks"]["read"] + r["bricks"]["occluded"], 0)
            self.assertGreater(m["batches_sent"], 10)  # 256-byte batches
            self.assertIn("map", [st["stage"] for st in r["stages"]])

    def test_without_a_launcher_mpi_is_not_initialized(self):
        """A plain process uses the local transport and never calls MPI_Init."""
        out, stats = path("plain.npy"), path("plain.json")
        run_local("render", self.vol, "-o", out, "--stats", stats, *VIEW)
        with open(stats) as f:
            s = json.load(f)
        self.assertEqual(s["transport"], "local (no launcher)")
        self.assertEqual(s["ranks"], [])
        self.assertIn("transport: local (no launcher)", run_local("version").stdout)

    def test_a_rank_that_throws_ends_the_job_quickly(self):
        out = path("fail.npy")
        p = run_mpi(3, "render", self.vol, "-o", out, *VIEW, "--test-fault", "1:throw", check=False, timeout=60)
        self.assertNotEqual(p.returncode, 0)
        self.assertLess(p.seconds, 10)
        self.assertEqual(p.stderr.count("voxstream render: error (rank 1): test fault"), 1, p.stderr)
        self.assertFalse(os.path.exists(out))

    def test_a_killed_rank_ends_the_job(self):
        out = path("kill.npy")
        p = run_mpi(3, "render", self.vol, "-o", out, *VIEW, "--test-fault", "2:kill", check=False, timeout=60)
        self.assertNotEqual(p.returncode, 0)
        self.assertLess(p.seconds, 20)
        self.assertFalse(os.path.exists(out))

    def test_the_watchdog_ends_a_job_with_a_silent_rank(self):
        """A rank that hangs (alive, sends nothing): --mpi-timeout makes the others abort."""
        out = path("hang.npy")
        p = run_mpi(3, "render", self.vol, "-o", out, *VIEW, "--test-fault", "2:hang", "--mpi-timeout", "3", check=False,
                    timeout=60)
        self.assertNotEqual(p.returncode, 0)
        self.assertLess(p.seconds, 20)
        self.assertIn("no progress for 3 s waiting for the end of stream of rank(s) 2", p.stderr)

    def test_bad_input_is_reported_once(self):
        for args in [["missing.raw", "-o", path("x.png")],
                     [self.vol, "-o", path("x.png"), "--mode", "bogus"],
                     [self.vol, "-o", path("x.png"), "--assign", "spiral"]]:
            p = run_mpi(3, "render", *args, check=False, timeout=60)
            self.assertEqual(p.returncode, 2, p.stderr)
            self.assertEqual(p.stderr.count("voxstream render: error"), 1, p.stderr)
            self.assertIn("(rank 0)", p.stderr)
            self.assertLess(p.seconds, 10)
            self.assertFalse(os.path.exists(path("x.png")))


if __name__ == "__main__":
    BIN, MPIRUN, SCRATCH = sys.argv[1], sys.argv[2], sys.argv[3]
    shutil.rmtree(SCRATCH, ignore_errors=True)
    os.makedirs(SCRATCH)
    unittest.main(argv=sys.argv[:1], verbosity=2)
