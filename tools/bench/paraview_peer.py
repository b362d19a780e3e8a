"""ParaView's side of the comparisons with voxstream (tools/bench/paraview_compare.py and
tests/cli/test_paraview.py): runs under ParaView's pvpython and answers a list of tasks with
what ParaView 5.11 itself computes or renders for the same settings.

    xvfb-run -a -s "-screen 0 1280x1024x24" pvpython tools/bench/paraview_peer.py JOB.json OUT.json

JOB.json is {"tasks": [TASK, ...]}; OUT.json gets {"results": [RESULT, ...]} in the same order.
Run it with HOME set to a scratch folder: importing a preset file (ImportPresets) records it
in ParaView's settings there.

Tasks ("kind"):
  camera   the camera after the same set-up as voxstream's --view/--camera/--position/
           --focal-point/--view-up/--view-angle/--azimuth/--elevation/--roll/--dolly/--zoom on
           a grid {"grid": {"dims", "spacing", "origin"}}: position, focal_point, view_up,
           view_angle, parallel_scale
  unit     the volume representation's default ScalarOpacityUnitDistance on a grid
  presets  every preset ParaView has, written as one JSON list to "out"
  colors   a preset applied to a lookup table over "range" (rescaled, as ApplyPreset(name,
           True)), its colors at "values" (MapValue: categorical presets look values up by
           annotation; "annotate" gives the annotations for presets without)
  export   a preset applied over "range", with opacity "opacity_points", exported under "name"
           to "out" as ParaView's "Export" writes a transfer function
  save_camera  the camera set up as for "camera", saved to "out" as ParaView's "Save Camera"
  render   a raw volume {"volume": {"file", "dims", "dtype", "spacing", "origin"}} volume-
           rendered with a preset ("preset_file", "preset"; "tf_range": [lo, hi], "preset" or
           null for the data range), "opacity_unit" (null: ParaView's default), a camera as
           above, "width", "height", black background, saved as PNG to "out"

Camera set-up, as voxstream's stages/camera.hpp says: the starting camera (a camera file read
by vtkSMCameraConfigurationReader, or a toolbar direction then ResetCamera, which fits at 30
degrees whatever the view angle was), then CameraViewAngle, CameraPosition/FocalPoint/ViewUp,
then Azimuth, Elevation, Roll, Dolly, Zoom.
"""
import json
import sys

import numpy as np
from paraview import servermanager as sm
from paraview import simple
from paraview.vtk.util import numpy_support
from vtkmodules.vtkCommonDataModel import vtkImageData

DTYPES = {"u8": np.uint8, "i8": np.int8, "u16": np.uint16, "i16": np.int16, "u32": np.uint32, "i32": np.int32,
          "f32": np.float32, "f64": np.float64}
VIEWS = {"+x": "PositiveX", "-x": "NegativeX", "+y": "PositiveY", "-y": "NegativeY", "+z": "PositiveZ",
         "-z": "NegativeZ"}


def image_source(grid, values=None):
    """A TrivialProducer of vtkImageData with the grid's dims/spacing/origin and point scalars "v"."""
    dims = [int(d) for d in grid["dims"]]
    img = vtkImageData()
    img.SetDimensions(*dims)
    img.SetSpacing(*grid.get("spacing", [1, 1, 1]))
    img.SetOrigin(*grid.get("origin", [0, 0, 0]))
    if values is None:
        values = np.zeros(int(np.prod(dims)), np.float32)
    array = numpy_support.numpy_to_vtk(np.ascontiguousarray(values).ravel(), deep=True)
    array.SetName("v")
    img.GetPointData().SetScalars(array)
    src = simple.TrivialProducer()
    src.GetClientSideObject().SetOutput(img)
    src.UpdatePipeline()
    return src


def new_view(width=200, height=150):
    view = simple.CreateView("RenderView")
    view.ViewSize = [width, height]
    view.OrientationAxesVisibility = 0
    view.Background = [0, 0, 0]
    if hasattr(view, "UseColorPaletteForBackground"):
        view.UseColorPaletteForBackground = 0
    return view


def set_up_camera(view, task):
    """The camera as voxstream sets it up (stages/camera.hpp)."""
    simple.Render(view)  # the first render resets the camera: do it before setting anything
    cam = view.GetActiveCamera()
    if task.get("parallel"):
        view.CameraParallelProjection = 1
    if task.get("camera_file"):
        reader = sm.vtkSMCameraConfigurationReader()
        reader.SetRenderViewProxy(view.SMProxy)
        if not reader.ReadConfiguration(task["camera_file"]):
            raise SystemExit(f"paraview_peer: cannot read {task['camera_file']}")
    else:
        getattr(view, "ResetActiveCameraTo" + VIEWS[task.get("view") or "-z"])()
        view.ResetCamera(False)  # (at 30 degrees: ParaView's reset restores its view angle)
    if task.get("view_angle") is not None:
        view.CameraViewAngle = task["view_angle"]
    if task.get("position") is not None:
        cam.SetPosition(*task["position"])
    if task.get("focal_point") is not None:
        cam.SetFocalPoint(*task["focal_point"])
    if task.get("view_up") is not None:
        cam.SetViewUp(*task["view_up"])
    cam.Azimuth(task.get("azimuth", 0))
    cam.Elevation(task.get("elevation", 0))
    cam.Roll(task.get("roll", 0))
    cam.Dolly(task.get("dolly", 1))
    cam.Zoom(task.get("zoom", 1))
    cam.OrthogonalizeViewUp()
    return cam


def camera_task(task):
    view = new_view()
    src = image_source(task["grid"])
    simple.Show(src, view)  # an outline: the bounds ResetCamera fits
    cam = set_up_camera(view, task)
    out = {"position": list(cam.GetPosition()), "focal_point": list(cam.GetFocalPoint()),
           "view_up": list(cam.GetViewUp()), "view_angle": cam.GetViewAngle(),
           "parallel_scale": cam.GetParallelScale()}
    simple.Delete(view)
    simple.Delete(src)
    return out


def unit_task(task):
    view = new_view()
    src = image_source(task["grid"])
    rep = simple.Show(src, view)
    rep.Representation = "Volume"
    out = {"unit": rep.ScalarOpacityUnitDistance}
    simple.Delete(view)
    simple.Delete(src)
    return out


def presets_task(task):
    presets = sm.vtkSMTransferFunctionPresets.GetInstance()
    every = [json.loads(presets.GetPresetAsString(i)) for i in range(presets.GetNumberOfPresets())]
    with open(task["out"], "w") as f:
        json.dump(every, f, indent=1)
    return {"count": len(every)}


def apply_preset(lut, task):
    if task.get("preset_file"):
        simple.ImportPresets(task["preset_file"])
    if not lut.ApplyPreset(task["preset"], task.get("tf_range") != "preset"):
        raise SystemExit(f"paraview_peer: no preset {task['preset']!r}")


COLOR_TASKS = [0]


def colors_task(task):
    COLOR_TASKS[0] += 1  # a lookup table of its own (ParaView keeps one per array name)
    lut = simple.GetColorTransferFunction(f"colors{COLOR_TASKS[0]}")
    lo, hi = task["range"]
    lut.RescaleTransferFunction(lo, hi)
    apply_preset(lut, task)
    lut.Discretize = 0  # the continuous function, as the volume mapper samples it (not 256 bins)
    if task.get("annotate"):
        lut.Annotations = [x for v in task["annotate"] for x in (repr(float(v)), repr(float(v)))]
    ctf = lut.GetClientSideObject()
    ctf.Build()
    values = numpy_support.numpy_to_vtk(np.asarray(task["values"], np.float64), deep=True)
    rgba = numpy_support.vtk_to_numpy(ctf.MapScalars(values, 1, -1))  # VTK_COLOR_MODE_MAP_SCALARS
    colors = (rgba[:, :3] / 255.0).tolist()
    # (A categorical table with no annotation in use maps every value to its NaN color: ParaView
    # shows only the annotations active in the data for some presets, ShowIndexedColorActiveValues.)
    return {"colors": colors, "categorical": bool(lut.InterpretValuesAsCategories),
            "annotated": ctf.GetNumberOfAnnotatedValues()}


def export_task(task):
    COLOR_TASKS[0] += 1
    lut = simple.GetColorTransferFunction(f"colors{COLOR_TASKS[0]}")
    pwf = simple.GetOpacityTransferFunction(f"colors{COLOR_TASKS[0]}")
    lut.RescaleTransferFunction(*task["range"])
    lut.ApplyPreset(task["preset"], True)
    pwf.Points = task["opacity_points"]
    if not sm.vtkSMTransferFunctionProxy.ExportTransferFunction(lut.SMProxy, pwf.SMProxy, task["name"], task["out"]):
        raise SystemExit(f"paraview_peer: cannot export to {task['out']}")
    return {}


def save_camera_task(task):
    view = new_view()
    src = image_source(task["grid"])
    simple.Show(src, view)
    set_up_camera(view, task)
    writer = sm.vtkSMCameraConfigurationWriter()
    writer.SetRenderViewProxy(view.SMProxy)
    writer.SetFileName(task["out"])
    if not writer.WriteConfiguration():
        raise SystemExit(f"paraview_peer: cannot write {task['out']}")
    simple.Delete(view)
    simple.Delete(src)
    return {}


def render_task(task):
    vol = task["volume"]
    dims = [int(d) for d in vol["dims"]]
    values = np.fromfile(vol["file"], DTYPES[vol["dtype"]]).astype(np.float64)
    view = new_view(task["width"], task["height"])
    src = image_source({"dims": dims, "spacing": vol.get("spacing", [1, 1, 1]), "origin": vol.get("origin", [0, 0, 0])},
                       values)
    rep = simple.Show(src, view)
    rep.Representation = "Volume"
    simple.ColorBy(rep, ("POINTS", "v"))
    lut = simple.GetColorTransferFunction("v")
    pwf = simple.GetOpacityTransferFunction("v")
    lo, hi = float(values.min()), float(values.max())
    if isinstance(task.get("tf_range"), list):
        lo, hi = task["tf_range"]
    lut.RescaleTransferFunction(lo, hi)
    pwf.RescaleTransferFunction(lo, hi)
    if task.get("preset"):
        apply_preset(lut, task)
        # As the preset dialog does for a preset with opacities: the opacity function too.
        with open(task["preset_file"]) as f:
            listed = json.load(f)
        chosen = next(p for p in (listed if isinstance(listed, list) else [listed]) if p.get("Name") == task["preset"])
        if "Points" in chosen:
            pwf.ApplyPreset(task["preset"], task.get("tf_range") != "preset")
    if task.get("opacity_unit") is not None:
        rep.ScalarOpacityUnitDistance = task["opacity_unit"]
    rep.Shade = 0
    set_up_camera(view, task)
    simple.Render(view)
    simple.SaveScreenshot(task["out"], view, ImageResolution=[task["width"], task["height"]])
    out = {"unit": rep.ScalarOpacityUnitDistance, "range": [lo, hi]}
    simple.Delete(view)
    simple.Delete(src)
    return out


def main():
    with open(sys.argv[1]) as f:
        job = json.load(f)
    kinds = {"camera": camera_task, "unit": unit_task, "presets": presets_task, "colors": colors_task,
             "export": export_task, "save_camera": save_camera_task, "render": render_task}
    results = [kinds[t["kind"]](t) for t in job["tasks"]]
    with open(sys.argv[2], "w") as f:
        json.dump({"results": results}, f, indent=1)


main()
