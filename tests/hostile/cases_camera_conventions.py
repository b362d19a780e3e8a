"""Hostile camera files (--camera, ParaView's .pvcc XML) and presets (--tf FILE[:NAME], ParaView's
JSON collections with Step and indexed presets), and camera options that make no camera.

test_hostile.py runs these through run(h) (h: that module, for its helpers): each check returns
(description, problems), problems empty when the render was refused with exit status 2 and one
stderr line naming the input, wrote nothing and left the inputs as they were.
usage on its own: cases_camera_conventions.py VOXSTREAM_BINARY SCRATCH_DIR
"""
import json
import os
import sys

PVCC_HEAD = '<?xml version="1.0"?>\n<PVCameraConfiguration description="ParaView camera configuration" version="1.0">\n' \
            '<Proxy group="views" type="RenderView" id="1" servers="21">\n'
PVCC_TAIL = "</Proxy>\n</PVCameraConfiguration>\n"


def _property(name, *values, count=None):
    elements = "".join(f'<Element index="{i}" value="{v}"/>' for i, v in enumerate(values))
    return f'<Property name="{name}" id="1.{name}" number_of_elements="{len(values) if count is None else count}">{elements}</Property>\n'


def _camera(position=(0, 0, 10), focal=(0, 0, 0), up=(0, 1, 0), extra=""):
    return PVCC_HEAD + _property("CameraPosition", *position) + _property("CameraFocalPoint", *focal) + \
        _property("CameraViewUp", *up) + extra + PVCC_TAIL


def _camera_files():
    """(description, file contents as bytes, what the error must say besides the file name)."""
    laughs = '<?xml version="1.0"?>\n<!DOCTYPE lolz [<!ENTITY lol "lol">' + "".join(
        f'<!ENTITY lol{i} "{("&lol" + str(i - 1) + ";") * 10 if i else "&lol;" * 10}">' for i in range(9)) + \
        ']>\n<PVCameraConfiguration>&lol8;</PVCameraConfiguration>\n'
    deep = PVCC_HEAD + "<a>" * 100000 + "</a>" * 100000 + PVCC_TAIL
    return [
        ("an empty camera file", b"", "XML error"),
        ("a camera file cut inside its XML", _camera().encode()[:200], "XML error"),
        ("binary bytes as a camera file", bytes(range(256)) * 4, "not a ParaView camera file"),
        ("a camera file of another root element", b"<Proxy/>", "not <PVCameraConfiguration>"),
        ("a camera file without CameraViewUp", (PVCC_HEAD + _property("CameraPosition", 0, 0, 1) +
                                                _property("CameraFocalPoint", 0, 0, 0) + PVCC_TAIL).encode(), "no CameraViewUp"),
        ("a CameraPosition of 2 elements", _camera(position=(0, 0)).encode(), 'CameraPosition must have number_of_elements="3"'),
        ("a CameraPosition claiming 3 elements, giving 2", (PVCC_HEAD + _property("CameraPosition", 0, 0, count=3) +
                                                            _property("CameraFocalPoint", 0, 0, 0) +
                                                            _property("CameraViewUp", 0, 1, 0) + PVCC_TAIL).encode(),
         "CameraPosition[2] is missing"),
        ("a CameraPosition given twice", _camera(extra=_property("CameraPosition", 1, 2, 3)).encode(), "CameraPosition is given twice"),
        ("an Element index past the property", _camera().replace('index="2"', 'index="7"', 1).encode(), "index must be 0..2"),
        ("an Element index of -1", _camera().replace('index="0"', 'index="-1"', 1).encode(), "index must be 0..2"),
        ("a value of nan", _camera(position=("nan", 0, 10)).encode(), "CameraPosition[0]: value \"nan\" is not a finite number"),
        ("a value of 1e999", _camera(focal=(0, "1e999", 0)).encode(), "is not a finite number"),
        ("a value of 12abc", _camera(up=(0, "12abc", 0)).encode(), "is not a finite number"),
        ("a CameraViewAngle of 0", _camera(extra=_property("CameraViewAngle", 0)).encode(), "CameraViewAngle must be in (0, 180)"),
        ("a CameraParallelScale of -1", _camera(extra=_property("CameraParallelScale", -1)).encode(),
         "CameraParallelScale must be a positive number"),
        ("a CameraParallelProjection of 2", _camera(extra=_property("CameraParallelProjection", 2)).encode(),
         "CameraParallelProjection must be 0 or 1"),
        ("a camera at its focal point", _camera(position=(1, 2, 3), focal=(1, 2, 3)).encode(), "is the focal point"),
        ("a view-up along the view direction", _camera(up=(0, 0, 5)).encode(), "CameraViewUp 0,0,5 is parallel to the view direction"),
        ("a zero view-up", _camera(up=(0, 0, 0)).encode(), "the view-up must not be zero"),
        ("a DOCTYPE of nested entities (billion laughs)", laughs.encode(), "DOCTYPE"),
        ("XML nested 100000 deep", deep.encode(), "no CameraPosition property"),
        ("a camera file of 2 MiB", (PVCC_HEAD + " " * (2 << 20) + PVCC_TAIL).encode(), "larger than 1 MiB"),
    ]


def _presets():
    """(description, preset JSON text, NAME or None, what the error must say besides the file name)."""
    five = [{"Name": f"p{i}", "RGBPoints": [0, 0, 0, 0, 1, 1, 1, 1]} for i in range(5)]
    return [
        ("a collection of several without a name", json.dumps(five), None, "holds 5 presets, pick one with"),
        ("a name the collection lacks", json.dumps(five), "p9", "no preset named \"p9\" among its 5 presets"),
        ("an empty collection", "[]", None, "the preset list is empty"),
        ("a collection of numbers", "[1, 2, 3]", None, "item 0 of the preset list is not a JSON object"),
        ("a collection with a number among presets", json.dumps(five[:2] + [7]), "p1", "item 2 of the preset list is not"),
        ("IndexedColors of 4 numbers", json.dumps({"Name": "i", "IndexedColors": [1, 0, 0, 1]}), None, "IndexedColors"),
        ("IndexedColors past [0, 1]", json.dumps({"Name": "i", "IndexedColors": [2, 0, 0]}), None, "IndexedColors"),
        ("Annotations of odd length", json.dumps({"Name": "i", "IndexedColors": [1, 0, 0], "Annotations": [0, "a", 1]}), None,
         "Annotations"),
        ("an Annotation that is no number", json.dumps({"Name": "i", "IndexedColors": [1, 0, 0], "Annotations": ["x", "a"]}), None,
         "Annotations[0] is not a finite number"),
        ("an indexed preset without Annotations over 10^6 labels", json.dumps({"Name": "i", "IndexedColors": [1, 0, 0]}), None,
         "indexed without Annotations"),
        ("a Step preset with unsorted points", json.dumps({"Name": "s", "ColorSpace": "Step",
                                                           "RGBPoints": [1, 0, 0, 0, 0, 1, 1, 1]}), None, "not sorted"),
        ("an unknown ColorSpace", json.dumps({"Name": "c", "ColorSpace": "Spiral", "RGBPoints": [0, 0, 0, 0]}), None, "Spiral"),
        ("JSON nested 100000 deep", "[" * 100000 + "]" * 100000, None, "item 0 of the preset list is not a JSON object"),
    ]


def run(h):
    """Every check of this module: [(description, problems)]."""
    results = []
    vol = h.scratch("cc_vol.raw")
    h.make_ok("make", "sphere", "-o", vol, "--dims", "12,10,8", "--dtype", "u8")
    small = ["--width", 8, "--height", 8]

    def refused(label, args, names, keep):
        before = {k: h.digest(k) for k in keep}
        out = os.path.join(h.OUT, "cc.png")
        p = h.vox("render", vol, "-o", out, *small, *args)
        problems = h.one_line_error(p, names)
        problems += [f"{k} changed" for k in keep if h.digest(k) != before[k]]
        problems += [f"left {os.listdir(h.OUT)}" for _ in [0] if os.listdir(h.OUT)]
        for f in os.listdir(h.OUT):
            os.remove(os.path.join(h.OUT, f))
        results.append((label, problems))

    for k, (label, data, says) in enumerate(_camera_files()):
        f = h.scratch(f"cc_camera{k}.pvcc")
        with open(f, "wb") as out:
            out.write(data)
        refused(f"render --camera: {label}", ["--camera", f], [f, says], [f, vol])
    fifo = h.scratch("cc_camera.fifo")
    os.mkfifo(fifo)
    refused("render --camera FIFO (refused, not waited on)", ["--camera", fifo], [fifo], [vol])
    refused("render --camera FOLDER", ["--camera", h.SCRATCH], [h.SCRATCH], [vol])

    for k, (label, text, name, says) in enumerate(_presets()):
        f = h.scratch(f"cc_preset{k}.json")
        with open(f, "w") as out:
            out.write(text)
        spec = f if name is None else f"{f}:{name}"
        extra = ["--tf-range", "0,1000000"] if "10^6" in label else []
        refused(f"render --tf: {label}", ["--tf", spec, *extra], [f, says], [f, vol])
    plain = h.scratch("cc_plain.json")
    with open(plain, "w") as out:
        out.write('{"Name": "one", "RGBPoints": [0, 0, 0, 0, 1, 1, 1, 1]}')
    refused("render --tf FILE:NAME naming another preset", ["--tf", f"{plain}:other"], [plain, "not \"other\""], [plain, vol])
    one = h.scratch("cc_one.json")
    with open(one, "w") as out:
        out.write('{"RGBPoints": [5, 0, 0, 0]}')
    refused("render --tf-range preset on a preset of one point", ["--tf", one, "--tf-range", "preset"], [one, "no range of its own"],
            [one, vol])

    # Camera options that make no camera, and values past any coordinate.
    good = h.scratch("cc_good.pvcc")
    with open(good, "w") as out:
        out.write(_camera())
    for label, args, names in (
            ("--view-up along the view direction", ["--view", "+z", "--view-up", "0,0,-3"], ["--view-up 0,0,-3", "parallel"]),
            ("--position at --focal-point", ["--position", "4,4,4", "--focal-point", "4,4,4"], ["--position 4,4,4", "focal point"]),
            ("--view-up 0,0,0", ["--view-up", "0,0,0"], ["--view-up 0,0,0"]),
            ("--view-up of nan", ["--view-up", "nan,1,0"], ["--view-up"]),
            ("--position of 1e308 (past the coordinates)", ["--position", "1e308,0,0"], ["--position"]),
            ("--view-angle 0", ["--view-angle", "0"], ["--view-angle"]),
            ("--view-angle 1e400", ["--view-angle", "1e400"], ["--view-angle"]),
            ("--roll inf", ["--roll", "inf"], ["--roll"]),
            ("--view +w", ["--view", "+w"], ["--view"]),
            ("--camera with --view", ["--camera", good, "--view", "+x"], ["--camera and --view"])):
        refused(f"render {label}", args, names, [vol])
    return results


if __name__ == "__main__":
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    import test_hostile

    test_hostile.run_standalone(run)
