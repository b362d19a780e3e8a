#!/usr/bin/env python3
"""Tables and JSON summary of tools/bench/gpu-ab's runs.jsonl: base against new build per
case (median over rounds of each run's steady frame time), and the new build's techniques
against its own DVR. Usage: gpu_ab_summary.py RUNS.jsonl [SUMMARY.json]"""
import json
import statistics
import sys

rs = [json.loads(line) for line in open(sys.argv[1])]
out = {"techniques": {}, "ab": {}}
only = {}
for r in rs:
    if r["name"].startswith("only-"):
        only.setdefault(r["name"][5:].rsplit("-", 1)[0], []).append(r["steady_ms"])
if only:
    d512, d2048 = statistics.median(only.get("dvr512", [1])), statistics.median(only.get("dvr2048", [1]))
    print(f"{'new build':<20} {'steady ms':>9} {'/ dvr':>7}")
    for k, v in only.items():
        m = statistics.median(v)
        ratio = m / (d2048 if "2048" in k else d512)
        out["techniques"][k] = {"steady_ms": round(m, 3), "over_dvr": round(ratio, 3), "runs": len(v)}
        print(f"{k:<20} {m:9.3f} {ratio:7.2f}")
print(f"{'case':<10} {'base ms':>9} {'new ms':>9} {'new/base':>9}")
for case in ["dvr512", "mip512", "dvr2048"]:
    b = [r["steady_ms"] for r in rs if r["name"].startswith(case + "-base")]
    n = [r["steady_ms"] for r in rs if r["name"].startswith(case + "-new")]
    if b and n:
        mb, mn = statistics.median(b), statistics.median(n)
        out["ab"][case] = {"base_ms": round(mb, 3), "new_ms": round(mn, 3), "new_over_base": round(mn / mb, 4), "rounds": len(b)}
        print(f"{case:<10} {mb:9.3f} {mn:9.3f} {mn / mb:9.3f}")
if len(sys.argv) > 2:
    json.dump(out, open(sys.argv[2], "w"), indent=1)
