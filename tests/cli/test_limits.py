#!/usr/bin/python3
"""Integration tests of bounded work and honest messages: what a frame may cost (samples,
memory), what errors and notes say, the tables' layout, progress on a terminal.

usage: test_limits.py VOXSTREAM_BINARY SCRATCH_DIR
"""
import json
import os
import re
import unittest

import vxtest
from vxtest import path, run


def one_error_line(test, p, *mentions, command="render"):
    """p failed on input: exit 2 and one line on stderr naming what it should."""
    test.assertEqual(p.returncode, 2, p.stderr)
    lines = p.stderr.splitlines()
    test.assertEqual(len(lines), 1, p.stderr)
    test.assertTrue(lines[0].startswith(f"voxstream {command}: error: "), lines[0])
    for m in mentions:
        test.assertIn(m, lines[0])
    test.assertNotIn("internal check failed", lines[0])
    return lines[0]


def stage_rows(text):
    """The rows of a stage table: the header line ("stage  count ...") and the lines after it."""
    lines = text.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("stage "))
    rows = [lines[start]]
    for line in lines[start + 1:]:
        if not re.match(r"^[a-z0-9-]+ +\d", line):
            break
        rows.append(line)
    return rows


class Tables(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.h5 = path("tables.h5")
        run("make", "sphere", "-o", f"{cls.h5}:/v", "--dims", "40,30,20")

    def assert_columns_line_up(self, rows):
        # The stage column is left-aligned, the others right-aligned: every column after the
        # first ends where the header's does, so every row is as long as the header.
        self.assertGreater(len(rows), 3)
        self.assertEqual({len(r) for r in rows}, {len(rows[0])}, "\n".join(rows))
        count_end = rows[0].index("count") + len("count")
        for r in rows[1:]:
            self.assertNotEqual(r[count_end - 1], " ", "\n".join(rows))  # the count's last digit
            self.assertEqual(r[count_end], " ", "\n".join(rows))

    def test_render_verbose_table_lines_up_with_long_stage_names(self):
        p = run("render", f"{self.h5}:/v", "-o", path("v.png"), "--width", 32, "--height", 32, "-v")
        rows = stage_rows(p.stderr)
        self.assertIn("h5-lock-wait", "\n".join(rows))  # the longest stage name, read through HDF5
        self.assert_columns_line_up(rows)

    def test_profile_table_lines_up_and_reports_the_threads_used(self):
        p = run("profile", f"{self.h5}:/v", "--width", 32, "--height", 32, "--frames", 2, "--json", path("p.json"))
        rows = stage_rows(p.stdout)
        self.assertIn("h5-lock-wait", "\n".join(rows))
        self.assert_columns_line_up(rows)
        with open(path("p.json")) as f:
            self.assertEqual(json.load(f)["threads"], len(os.sched_getaffinity(0)))
        p = run("profile", f"{self.h5}:/v", "--width", 32, "--height", 32, "--frames", 1, "--threads", 1, "--json", "-")
        self.assertEqual(json.loads(p.stdout)["threads"], 1)
        p = run("render", f"{self.h5}:/v", "-o", path("t.png"), "--width", 16, "--height", 16, "--threads", 4096, "--stats", "-")
        self.assertEqual(json.loads(p.stdout)["threads"], len(os.sched_getaffinity(0)))  # more than the cores add none


class Messages(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.h5 = path("msg.h5")
        run("make", "sphere", "-o", f"{cls.h5}:/v", "--dims", "40,30,20")

    def test_statistics_that_differ_from_the_data_print_differently(self):
        # A store whose statistics say the largest value is the float just below the real one:
        # six decimals would print both as the same number.
        import h5py
        import numpy as np
        store = path("stats_ulp.h5")
        run("brick", f"{self.h5}:/v", "-o", store, "--chunk", 16)
        with h5py.File(self.h5, "r") as f:
            top = f["v"][...].max()
        with h5py.File(store, "r+") as f:
            d = f["stats/0"]
            v = d[...]
            below = np.nextafter(np.float32(top), np.float32(0))
            v[..., 1] = np.minimum(v[..., 1], below)
            d[...] = v
        p = run("render", store, "-o", path("never.png"), "--lod", 0, "--no-empty-skip", "--ert", 1, check=False)
        # The store's own check when it opens: its statistics against level 0's value_range.
        line = one_error_line(self, p, store, "statistics span")
        said = [float(x) for pair in re.findall(r"\[([^,\]]+), ([^\]]+)\]", line) for x in pair]
        self.assertEqual(np.float32(said[1]), below, line)             # what the statistics say, exactly
        self.assertEqual(np.float32(said[3]), np.float32(top), line)  # the level's value_range (the data's), exactly
        self.assertFalse(os.path.exists(path("never.png")))

    def test_a_raw_file_of_the_wrong_size_names_where_the_size_came_from(self):
        raw = path("sized.raw")
        run("make", "sphere", "-o", raw, "--dims", "8,8,8", "--dtype", "u8")
        sidecar = raw + ".json"
        for args, says in ((["--dims", "9,9,9"], f"9x9x9 u8 (dims from --dims, dtype from {sidecar})"),
                           (["--dtype", "u16"], f"8x8x8 u16 (dims from {sidecar}, dtype from --dtype)"),
                           (["--dims", "4,4,4", "--dtype", "u8"], "4x4x4 u8 (from --dims and --dtype)")):
            p = run("render", raw, "-o", path("never.png"), *args, check=False)
            one_error_line(self, p, f"{raw}: size 512 bytes, expected", says)
        with open(sidecar) as f:
            meta = json.load(f)
        meta["dims"] = [8, 8, 9]
        with open(sidecar, "w") as f:
            json.dump(meta, f)
        p = run("render", raw, "-o", path("never.png"), check=False)
        one_error_line(self, p, f"{raw}: size 512 bytes, expected 576 for 8x8x9 u8 (as {sidecar} says)")
        os.remove(sidecar)
        p = run("render", raw, "-o", path("never.png"), "--dims", "9,9,9", "--dtype", "u8", check=False)
        one_error_line(self, p, "expected 729 for 9x9x9 u8 (from --dims and --dtype)")

    def test_a_baseline_that_is_not_a_profile_json_is_refused_naming_the_file(self):
        for name, text, says in (("list.json", "[1, 2]", "a JSON array, not an object"),
                                 ("nomedian.json", '{"frames": 3}', "no median_frame_ms"),
                                 ("string.json", '{"median_frame_ms": "fast"}', 'median_frame_ms is "fast", not a positive number'),
                                 ("ranks.json", '{"median_frame_ms": 2.5, "ranks": 0.5}', "ranks is 0.5, not a rank count"),
                                 ("text.json", "median 2.5 ms", "not JSON")):
            base = path(name)
            with open(base, "w") as f:
                f.write(text)
            p = run("profile", f"{self.h5}:/v", "--width", 16, "--height", 16, "--frames", 1, "--baseline", base, check=False)
            one_error_line(self, p, f"--baseline {base}: {says}", command="profile")
            self.assertNotIn("json.exception", p.stderr.split(": not JSON")[0])


class Work(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.h5 = path("work.h5")
        run("make", "sphere", "-o", f"{cls.h5}:/v", "--dims", "40,30,20")

    def test_a_frame_over_its_sample_bound_is_refused_at_once_with_the_step_that_fits(self):
        out = path("never.png")
        p = run("render", f"{self.h5}:/v", "-o", out, "--width", 512, "--height", 512, "--step", "1e-6", check=False, timeout=30)
        one_error_line(self, p, "--width 512 --height 512: the frame takes up to", "over --max-samples 1e+11",
                       "at --step 1e-06 x the smallest spacing 1 (the input's)", "or raise --max-samples")
        self.assertFalse(os.path.exists(out))
        for extra in ([], ["--reference"]):
            p = run("render", f"{self.h5}:/v", "-o", out, "--width", 64, "--height", 48, "--step", "0.001", "--max-samples", "1e6",
                    *extra, check=False, timeout=30)
            line = one_error_line(self, p, "over --max-samples 1e+06")
            step = re.search(r"--step ([0-9.e+-]+) or more fits", line).group(1)
            stats = path("work.json")
            run("render", f"{self.h5}:/v", "-o", path("fits.png"), "--width", 64, "--height", 48, "--step", step,
                "--max-samples", "1e6", "--stats", stats, *extra)
            with open(stats) as f:
                self.assertLessEqual(json.load(f)["samples"], 1e6)

    def test_a_spacing_that_makes_rays_long_is_named_as_the_cause(self):
        p = run("render", f"{self.h5}:/v", "-o", path("never.png"), "--spacing", "1e-100,1,1e100", check=False)
        line = one_error_line(self, p, "the smallest spacing 1e-100 (from --spacing)", "over the 1e9 a ray may take")
        self.assertIn("that spacing (from --spacing) is what makes rays long", line)
        self.assertNotIn("too small", line)

    def test_a_value_range_float32_cannot_map_is_refused(self):
        for r in ("0,1e-45", "1,1.00000001", "1e-39,2e-39"):
            p = run("render", f"{self.h5}:/v", "-o", path("never.png"), "--tf-range", r, check=False)
            one_error_line(self, p, f"--tf-range {r}: LO and HI must be distinct float32 values")
        run("render", f"{self.h5}:/v", "-o", path("tiny.png"), "--tf-range", "0,1e-30")
        # A volume whose values differ by less than float32 maps renders as a constant one.
        import h5py
        import numpy as np
        tiny = path("tiny.h5")
        with h5py.File(tiny, "w") as f:
            f["v"] = np.where(np.arange(4 * 4 * 4).reshape(4, 4, 4) % 2 == 0, 0, 1e-45).astype(np.float32)
        run("render", f"{tiny}:/v", "-o", path("tiny.png"), "--width", 16, "--height", 16)


class Memory(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        import h5py
        import numpy as np
        cls.h5 = path("mem.h5")
        run("make", "sphere", "-o", f"{cls.h5}:/v", "--dims", "40,30,20")
        # 8 chunks of 1 MiB
        cls.chunked = path("chunked.h5")
        with h5py.File(cls.chunked, "w") as f:
            f.create_dataset("v", data=np.random.default_rng(1).random((128, 128, 128), dtype=np.float32), chunks=(64, 64, 64))

    def test_a_frame_over_the_memory_budget_is_refused_saying_what_fits(self):
        out = path("big.png")
        p = run("render", f"{self.h5}:/v", "-o", out, "--width", 4096, "--height", 2048, "--memory", "16M", check=False)
        line = one_error_line(self, p, "--width 4096 --height 2048", "over --memory 16 MiB", "bytes a pixel")
        self.assertFalse(os.path.exists(out))
        w, h = map(int, re.search(r": (\d+)x(\d+) fits", line).groups())
        self.assertEqual(round(w / h), 2)  # the same shape
        need = re.search(r"give --memory (\d+[MG]) or more", line).group(1)
        run("render", f"{self.h5}:/v", "-o", path("fits.png"), "--width", w, "--height", h, "--memory", "16M")
        run("render", f"{self.h5}:/v", "-o", out, "--width", 4096, "--height", 2048, "--memory", need)
        # The largest frame the options allow is refused at once, not started and killed.
        p = run("render", f"{self.h5}:/v", "-o", out, "--width", 32768, "--height", 32768, "--memory", "64G", check=False, timeout=30)
        one_error_line(self, p, "--width 32768 --height 32768", "GiB")

    def test_help_says_what_the_memory_budget_covers(self):
        text = " ".join(run("render", "--help").stdout.split())
        self.assertIn("the frame's image and per-pixel buffers", text)
        self.assertIn("Not counted", text)

    def test_the_chunk_cache_note_asks_for_what_the_chunks_take_at_most(self):
        # Decoding each of the 8 chunks once a frame needs them all cached, 8 MiB, however the
        # bricks walk them (not a multiple of the chunk size by the bricks in flight).
        h5 = self.chunked
        p = run("render", f"{h5}:/v", "-o", path("chunked.png"), "--width", 16, "--height", 16, "--memory", "8M")
        self.assertEqual(p.stderr.splitlines(), [f"voxstream render: note: {h5}:/v: a 6.0 MiB chunk cache (from --memory) is under "
                                                 "the 8.0 MiB that decodes each chunk once a frame; chunks at brick faces decode "
                                                 "again (raise --memory)"])
        self.assertNotIn("note", run("render", f"{h5}:/v", "-o", path("chunked.png"), "--width", 16, "--height", 16,
                                     "--memory", "32M").stderr)

    def test_notes_are_not_printed_when_the_run_then_fails(self):
        h5 = self.chunked
        p = run("render", f"{h5}:/v", "-o", path("never.png"), "--width", 16, "--height", 16, "--memory", "8M", "--lod", 3,
                check=False)
        one_error_line(self, p, "--lod 3")
        self.assertFalse(os.path.exists(path("never.png")))


def run_on_a_terminal(*args):
    """Runs voxstream with stderr on a pseudo-terminal; returns (exit status, what it drew there)."""
    import pty
    import subprocess
    master, slave = pty.openpty()
    p = subprocess.Popen([vxtest.BIN, *map(str, args)], stdout=subprocess.DEVNULL, stderr=slave)
    os.close(slave)
    out = b""
    while True:
        try:
            chunk = os.read(master, 4096)
        except OSError:  # the child closed its end
            break
        if not chunk:
            break
        out += chunk
    os.close(master)
    return p.wait(timeout=300), out.decode(errors="replace")


class Progress(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.h5 = path("prog.h5")
        run("make", "sphere", "-o", f"{cls.h5}:/v", "--dims", "40,30,20")

    def test_make_shows_progress_on_a_terminal_only(self):
        rc, drawn = run_on_a_terminal("make", "sphere", "-o", path("made.h5") + ":/v", "--dims", "64,64,64")
        self.assertEqual(rc, 0, drawn)
        self.assertRegex(drawn, r"make \[#+\] 100%")
        self.assertEqual(run("make", "sphere", "-o", path("made2.h5") + ":/v", "--dims", "64,64,64").stderr, "")

    def test_a_long_reference_shows_progress_in_rays_on_a_terminal_only(self):
        view = ["--width", 128, "--height", 128, "--reference"]  # every ray across the volume: over 1e7 samples
        rc, drawn = run_on_a_terminal("render", f"{self.h5}:/v", "-o", path("ref.png"), *view)
        self.assertEqual(rc, 0, drawn)
        self.assertRegex(drawn, r"reference \[#+\] 100%  16384/16384 rays")
        self.assertEqual(run("render", f"{self.h5}:/v", "-o", path("ref2.png"), *view).stderr, "")
        # A short one says nothing, even on a terminal.
        rc, drawn = run_on_a_terminal("render", f"{self.h5}:/v", "-o", path("ref3.png"), "--width", 16, "--height", 16, "--reference")
        self.assertEqual((rc, drawn), (0, ""))

    def test_max_error_shows_its_reference_on_a_terminal(self):
        rc, drawn = run_on_a_terminal("render", f"{self.h5}:/v", "-o", path("auto.png"), "--width", 1024, "--height", 1024,
                                      "--max-error", 4 / 255)
        self.assertEqual(rc, 0, drawn)
        self.assertIn("reference [", drawn)
        self.assertIn("--max-error", drawn.splitlines()[-1])  # the choice, after the bar's line


if __name__ == "__main__":
    vxtest.main()
