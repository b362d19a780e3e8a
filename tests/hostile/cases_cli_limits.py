"""Hostile command lines of bounded work and honest messages: options that would ask a frame
for more work or memory than its bounds allow, or a value range float32 cannot map. Each must
be refused at once with one line naming the option (test_hostile.py runs them)."""


def add(case, good_h5):
    """Adds the cases through test_hostile's case(); good_h5 is its well-formed volume."""
    for label, args, names in (
            # 2 samples per voxel per 1e6 of a step: far more than --max-samples, at once
            ("--step 1e-6", ["--step", "1e-6", "--width", 512, "--height", 512], ["--step", "--max-samples"]),
            ("--max-samples 1", ["--max-samples", 1], ["--max-samples"]),
            # no --step given: the spacing makes the rays long, and the message says so
            ("--spacing 1e-100,1,1e100", ["--spacing", "1e-100,1,1e100"], ["--spacing", "smallest spacing 1e-100"]),
            ("--tf-range 0,1e-45", ["--tf-range", "0,1e-45"], ["--tf-range 0,1e-45"]),
            ("--tf-range 1,1.00000001", ["--tf-range", "1,1.00000001"], ["--tf-range"]),
            # the largest frame the options allow, far over the default --memory: refused, not killed
            ("32768x32768 frame", ["--width", 32768, "--height", 32768], ["--width 32768 --height 32768", "--memory"]),
    ):
        case(f"render {label}", f"{good_h5}:/v", names, args=args, commands=("render",))
