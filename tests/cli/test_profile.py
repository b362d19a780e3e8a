#!/usr/bin/python3
"""Integration tests of `voxstream profile`: the Chrome trace, the table, the figures.

usage: test_profile.py VOXSTREAM_BINARY SCRATCH_DIR
"""
import json
import unittest

import vxtest
from vxtest import path, run


# Every frame of a DVR render runs these (read/assemble only while bricks are not cached).
CORE_STAGES = {"plan", "rays", "map", "partition", "sort", "reduce", "stitch"}






def load(name):
    with open(path(name)) as f:
        return json.load(f)


COMMON = ["--width", 96, "--height", 96, "--brick", 16, "--threads", 2]


class Profile(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.vol = path("ml.h5") + ":/vol"
        run("make", "marschner-lobb", "-o", cls.vol, "--dims", "64,64,64")
        # Frames 0 and 1 read every brick (the cache is cold, then filled); orbit moves the camera.
        cls.out = run("profile", cls.vol, *COMMON, "--frames", 4, "--orbit", 30, "--memory", "8M",
                      "--trace", path("t.json"), "--json", path("p.json")).stdout
        cls.trace = load("t.json")
        cls.prof = load("p.json")
        cls.events = [e for e in cls.trace["traceEvents"] if e["ph"] == "X"]
        cls.frames = sorted((e for e in cls.events if e["name"] == "frame"), key=lambda e: e["args"]["item"])

    def spans_of_frame(self, frame):
        lo, hi = frame["ts"], frame["ts"] + frame["dur"]
        return [e for e in self.events if e["name"] != "frame" and e["pid"] == frame["pid"]
                and e["ts"] >= lo - 0.002 and e["ts"] + e["dur"] <= hi + 0.002]

    def test_trace_is_chrome_json_with_every_stage(self):
        self.assertIn("traceEvents", self.trace)
        names = {e["name"] for e in self.events}
        self.assertTrue(CORE_STAGES <= names, CORE_STAGES - names)
        self.assertTrue({"read", "assemble"} & names)
        for e in self.events:
            self.assertGreaterEqual(e["dur"], 0)
            self.assertIn("item", e["args"])
            self.assertIn("bytes", e["args"])
        meta = [e for e in self.trace["traceEvents"] if e["ph"] == "M" and e["name"] == "thread_name"]
        tracks = {(e["pid"], e["tid"]) for e in self.events}
        self.assertEqual(tracks, {(e["pid"], e["tid"]) for e in meta})
        self.assertTrue(any(e["args"]["name"].startswith("main") for e in meta))

    def test_every_span_nests_inside_its_frame(self):
        self.assertEqual([f["args"]["item"] for f in self.frames], [0, 1, 2, 3])
        inside = sum(len(self.spans_of_frame(f)) for f in self.frames)
        self.assertEqual(inside, len(self.events) - len(self.frames))
        for f in self.frames:
            self.assertTrue(CORE_STAGES <= {e["name"] for e in self.spans_of_frame(f)})

    def test_map_spans_match_bricks_cast_and_empty(self):
        for f, frame in zip(self.frames, self.prof["per_frame"]):
            maps = sum(1 for e in self.spans_of_frame(f) if e["name"] == "map")
            bricks = frame["stats"]["bricks"]
            # The mapper sees every brick of the plan: cast, empty once read, or occluded (not
            # read: the mapper only skips it); bricks empty by the store's statistics or found
            # empty in an earlier frame never get there.
            self.assertEqual(maps, bricks["cast"] + bricks["empty"] - bricks["known_empty"] + bricks["occluded"], bricks)
            self.assertEqual(maps, bricks["read"] + bricks["occluded"], bricks)
            self.assertEqual(maps, bricks["total"] - bricks["outside_view"] - bricks["skipped_by_stats"] - bricks["known_empty"], bricks)
            self.assertEqual(maps, frame["span_counts"]["map"])
            self.assertGreater(bricks["cast"], 0)
        table = {s["stage"]: s for s in self.prof["stages"]}
        self.assertEqual(table["map"]["count"], sum(1 for e in self.events if e["name"] == "map"))
        self.assertEqual(table["stitch"]["count"], 4)

    def test_totals_agree_with_wall_time(self):
        p = self.prof
        self.assertAlmostEqual(p["frames_total_ms"], sum(p["frame_ms"]), delta=1e-6 * p["frames_total_ms"] + 1e-9)
        self.assertLess(abs(p["frames_total_ms"] - p["loop_wall_ms"]), 0.10 * p["loop_wall_ms"])
        render_ms = sum(f["render_wall_ms"] for f in p["per_frame"])
        self.assertLess(abs(render_ms - p["loop_wall_ms"]), 0.10 * p["loop_wall_ms"])
        # The table's stage totals are the trace's span durations.
        for s in p["stages"]:
            us = sum(e["dur"] for e in self.events if e["name"] == s["stage"])
            self.assertAlmostEqual(s["total_ms"], us * 1e-3, delta=0.01 * s["total_ms"] + 0.01)
        self.assertGreater(p["overlap_ratio"], 0)
        self.assertGreater(p["voxels_per_s"], 0)
        self.assertGreater(p["samples_per_s"], 0)
        self.assertAlmostEqual(p["voxels_per_s"], 64 ** 3 / (p["median_frame_ms"] * 1e-3), delta=1)
        self.assertIn("stage", self.out)
        self.assertIn("overlap", self.out)

    def test_orbit_moves_the_camera(self):
        az = [f["azimuth"] for f in self.prof["per_frame"]]
        self.assertEqual(az, [0, 30, 60, 90])
        # Early termination across bricks depends on which brick finished first, so fragment
        # and sample counts repeat exactly only without it (--ert 1).
        moving = run("profile", self.vol, *COMMON, "--ert", 1, "--frames", 3, "--orbit", 20,
                     "--json", path("orbit.json"), "-q")
        self.assertEqual(moving.stdout, "")
        frag = [(f["stats"]["fragments"], f["stats"]["samples"]) for f in load("orbit.json")["per_frame"]]
        self.assertEqual(len(set(frag)), 3, frag)
        run("profile", self.vol, *COMMON, "--ert", 1, "--frames", 3, "--json", path("still.json"), "-q")
        frag = [(f["stats"]["fragments"], f["stats"]["samples"]) for f in load("still.json")["per_frame"]]
        self.assertEqual(len(set(frag)), 1, frag)

    def test_frames_gives_n_frames(self):
        run("profile", self.vol, *COMMON, "--frames", 2, "--json", path("two.json"), "--trace", path("two.trace.json"), "-q")
        p = load("two.json")
        self.assertEqual(p["frames"], 2)
        self.assertEqual(len(p["frame_ms"]), 2)
        self.assertEqual(len(p["per_frame"]), 2)
        t = json.load(open(path("two.trace.json")))
        self.assertEqual(sum(1 for e in t["traceEvents"] if e["name"] == "frame"), 2)

    def test_overhead_and_baseline(self):
        run("profile", self.vol, *COMMON, "--frames", 4, "--overhead", "--baseline", path("p.json"),
            "--json", path("oh.json"), "-q")
        p = load("oh.json")
        o = p["tracing_overhead"]
        self.assertEqual(len(o["frame_ms_on"]), 4)
        self.assertEqual(len(o["frame_ms_off"]), 4)
        self.assertGreater(o["ratio"], 0)
        self.assertGreater(p["parallel_efficiency"], 0)

    def test_bad_arguments(self):
        self.assertEqual(run("profile", self.vol, "--frames", 0, check=False).returncode, 2)
        self.assertEqual(run("profile", self.vol, "--trace", path("nope/t.json"), check=False).returncode, 2)
        self.assertEqual(run("profile", self.vol, "--baseline", path("missing.json"), check=False).returncode, 2)


if __name__ == "__main__":
    vxtest.main()
