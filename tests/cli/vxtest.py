"""Shared helpers of the integration tests in tests/cli: run the binary, name scratch files,
and a main() that takes "BINARY SCRATCH_DIR" from the command line."""
import os
import shutil
import subprocess
import sys
import unittest

BIN = None
SCRATCH = None


def run(*args, check=True, timeout=300, **kw):
    p = subprocess.run([BIN, *map(str, args)], capture_output=True, text=True, timeout=timeout, **kw)
    if check and p.returncode != 0:
        raise AssertionError(f"voxstream {' '.join(map(str, args))} failed ({p.returncode}):\n{p.stderr}")
    return p


def path(name):
    return os.path.join(SCRATCH, name)


def main():
    global BIN, SCRATCH
    BIN, SCRATCH = sys.argv[1], sys.argv[2]
    shutil.rmtree(SCRATCH, ignore_errors=True)
    os.makedirs(SCRATCH)
    unittest.main(argv=[sys.argv[0], "-v"])
